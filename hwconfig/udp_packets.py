"""DCA1000-style UDP packets and the frame records they carry: pure pack/parse functions.

Packet (one UDP datagram), little-endian::

    u32 sequence      -- counts datagrams, +1 per packet, wraps at 2**32
    u48 byte count    -- bytes of the stream sent *before* this packet's payload
    payload           -- 1..1456 bytes of the stream

The stream is a sequence of *frame records* sent back to back, so a record's start offset
is the sum of the sizes of every earlier record. Each record is one radar frame::

    FRAME HEADER (36 bytes, little-endian)
      0  4s  magic          b"DRF1"
      4  u8  version        2
      5  u8  header_nbytes  36
      6  u8  profile_id     the profile the radar runs (Profile.profile_id)
      7  u8  flags          bit 0 FLAG_MAC: a 16-byte MAC trailer follows the ADC; others 0
      8  u32 frame_counter  +1 per frame the radar emits (wraps at 2**32)
     12  u16 rx_mask        bit i = profile Rx i is in the frame (ascending order)
     14  u16 tx_mask        bit t = profile Tx t transmitted
     16  u32 adc_nbytes     ADC bytes that follow = adc.frame_nbytes(profile, popcount(rx_mask))
     20  u64 timestamp_ns   sender wall clock (time.time_ns) when the frame left the radar
     28  u32 adc_crc32      zlib CRC-32 of the ADC bytes that follow the header
     32  u32 crc32          zlib CRC-32 of bytes 0..31 (the header itself)
    ADC                     adc_nbytes in the one wire layout of ``hwconfig.adc``
    MAC (16 bytes)          only with FLAG_MAC: the record's tag under the SecOC session
                            (``hwconfig.adc_auth``: Poly1305 over header || ADC)

With SecOC on, the radar sets FLAG_MAC on every frame and a host that holds the session key
delivers only frames whose MAC verifies (``unauthenticated`` drops otherwise, a frame
without the flag included); the record, and so its packet grid, is 16 bytes longer. A
header with FLAG_MAC clear is byte for byte the header before the flag existed.

The header is how a receiver finds frame boundaries and each frame's Rx set without
knowing the sender's state: the record is packetized on its own 1456-byte grid starting
at its first byte, so a record always starts at a packet's payload start, and that
packet's payload begins with the magic and a valid CRC. The receiver checks ``rx_mask``
and ``tx_mask`` against the configuration it pushed and ``adc_nbytes`` against the Rx mask; a
frame with the wrong Rx, or transmitted by other Tx (which changes its DDM code, not its
length: every Rx hears all enabled Tx at once), is dropped with a reason, never passed on.
Once every byte of a record has arrived, ``adc_crc32`` is checked (``adc_crc_ok``): a
flipped bit in the samples, or a datagram placed at the wrong byte count, makes the frame
``corrupt``, so a delivered frame is byte-exact or not delivered at all. (Version 1
headers, 32 bytes without ``adc_crc32``, are not frame starts for this version.)
"""

from __future__ import annotations

import dataclasses
import struct
import zlib
from collections.abc import Iterator
from dataclasses import dataclass

from .adc_auth import MAC_NBYTES, AdcMacKey
from .errors import FrameError

DEFAULT_UDP_PORT = 4098  # the DCA1000's data port: where the radar sends ADC by default
PACKET_HEADER = struct.Struct("<IIH")  # seq, byte count low 32, byte count high 16
PACKET_HEADER_NBYTES = PACKET_HEADER.size  # 10
MAX_PAYLOAD = 1456
MAX_DATAGRAM = PACKET_HEADER_NBYTES + MAX_PAYLOAD
SEQ_MOD = 1 << 32
BYTE_COUNT_MOD = 1 << 48

FRAME_MAGIC = b"DRF1"
FRAME_VERSION = 2
_FRAME_HEADER = struct.Struct("<4sBBBBIHHIQII")
FRAME_HEADER_NBYTES = _FRAME_HEADER.size  # 36
_CRC_SPAN = FRAME_HEADER_NBYTES - 4  # the header CRC covers everything before itself
FLAG_MAC = 0x01  # header flags: a MAC trailer follows the ADC bytes


@dataclass(frozen=True)
class FrameHeader:
    """The per-frame header at the start of every frame record in the stream."""

    frame_counter: int
    rx_mask: int
    tx_mask: int
    adc_nbytes: int
    profile_id: int
    timestamp_ns: int
    adc_crc32: int = 0  # CRC-32 of the ADC bytes; frame_record() fills it in
    flags: int = 0  # FLAG_MAC when a MAC trailer follows; frame_record() sets it with a key

    @property
    def rx(self) -> tuple[int, ...]:
        """Profile Rx indices in the frame, ascending (the order of the ADC layout)."""
        return mask_to_indices(self.rx_mask)

    @property
    def tx(self) -> tuple[int, ...]:
        return mask_to_indices(self.tx_mask)

    @property
    def authenticated(self) -> bool:
        """Whether the record carries a MAC trailer (``FLAG_MAC``)."""
        return bool(self.flags & FLAG_MAC)

    @property
    def record_nbytes(self) -> int:
        """Bytes of the whole record in the stream: header + ADC (+ the MAC trailer)."""
        return FRAME_HEADER_NBYTES + self.adc_nbytes + (MAC_NBYTES if self.authenticated else 0)


def indices_to_mask(indices: tuple[int, ...] | list[int]) -> int:
    """Bit mask with bit i set for every index i (indices in 0..15)."""
    mask = 0
    for i in indices:
        if not 0 <= i < 16:
            raise FrameError(f"channel index must be in 0..15, got {i}")
        mask |= 1 << i
    return mask


def mask_to_indices(mask: int) -> tuple[int, ...]:
    """Ascending indices of the set bits of a 16-bit mask."""
    return tuple(i for i in range(16) if mask >> i & 1)


def pack_frame_header(header: FrameHeader) -> bytes:
    """Serialise a frame header (36 bytes) with its CRC-32 (``adc_crc32`` as given; use
    ``frame_record`` to compute it from the ADC bytes)."""
    if header.flags not in (0, FLAG_MAC):
        raise FrameError(f"frame header flags must be 0 or {FLAG_MAC}, got {header.flags}")
    for name, value, bits in (
        ("frame_counter", header.frame_counter, 32),
        ("rx_mask", header.rx_mask, 16),
        ("tx_mask", header.tx_mask, 16),
        ("adc_nbytes", header.adc_nbytes, 32),
        ("profile_id", header.profile_id, 8),
        ("timestamp_ns", header.timestamp_ns, 64),
        ("adc_crc32", header.adc_crc32, 32),
    ):
        if not 0 <= value < 1 << bits:
            raise FrameError(f"frame header {name} must fit in {bits} bits, got {value}")
    head = _FRAME_HEADER.pack(
        FRAME_MAGIC,
        FRAME_VERSION,
        FRAME_HEADER_NBYTES,
        header.profile_id,
        header.flags,
        header.frame_counter,
        header.rx_mask,
        header.tx_mask,
        header.adc_nbytes,
        header.timestamp_ns,
        header.adc_crc32,
        0,
    )
    return head[:_CRC_SPAN] + struct.pack("<I", zlib.crc32(head[:_CRC_SPAN]))


def parse_frame_header(buf: bytes | bytearray | memoryview) -> FrameHeader | None:
    """Parse a frame header at the start of ``buf``; None when it is not one (magic or CRC).

    Payload bytes that merely resemble a header fail the CRC-32, so a packet in the middle
    of a frame is never mistaken for a frame start.
    """
    if len(buf) < FRAME_HEADER_NBYTES or bytes(buf[:4]) != FRAME_MAGIC:
        return None
    (_, version, hdr_len, pid, flags, counter, rx_mask, tx_mask, adc_nbytes, ts, adc_crc, crc) = (
        _FRAME_HEADER.unpack_from(buf)
    )
    if version != FRAME_VERSION or hdr_len != FRAME_HEADER_NBYTES or flags & ~FLAG_MAC:
        return None
    if zlib.crc32(buf[:_CRC_SPAN]) != crc:
        return None
    return FrameHeader(counter, rx_mask, tx_mask, adc_nbytes, pid, ts, adc_crc, flags)


def iter_packets(
    record: bytes | bytearray | memoryview, first_seq: int, first_byte: int
) -> Iterator[tuple[bytes, memoryview]]:
    """Yield ``(packet header, payload view)`` for one record, zero-copy (for ``sendmsg``)."""
    if not 0 <= first_byte < BYTE_COUNT_MOD:
        raise FrameError(f"first_byte must be in 0..2**48-1, got {first_byte}")
    if not 0 <= first_seq < SEQ_MOD:
        raise FrameError(f"first_seq must be in 0..2**32-1, got {first_seq}")
    view = memoryview(record).cast("B")
    if len(view) == 0:
        raise FrameError("cannot packetize an empty record")
    for i, start in enumerate(range(0, len(view), MAX_PAYLOAD)):
        count = (first_byte + start) % BYTE_COUNT_MOD
        seq = (first_seq + i) % SEQ_MOD
        yield (
            PACKET_HEADER.pack(seq, count & 0xFFFFFFFF, count >> 32),
            view[start : start + MAX_PAYLOAD],
        )


def packetize(
    record: bytes | bytearray | memoryview, first_seq: int, first_byte: int
) -> list[bytes]:
    """Split one frame record into datagrams: sequence ``first_seq...``, byte count from
    ``first_byte`` (bytes of the stream before this record)."""
    return [head + bytes(payload) for head, payload in iter_packets(record, first_seq, first_byte)]


def n_packets(record_nbytes: int) -> int:
    """Datagrams one record of ``record_nbytes`` takes."""
    return -(-record_nbytes // MAX_PAYLOAD)


def parse_packet(datagram: bytes | bytearray | memoryview) -> tuple[int, int, memoryview]:
    """Split a datagram into ``(sequence, byte offset, payload view)``; FrameError if malformed."""
    n = len(datagram)
    if n <= PACKET_HEADER_NBYTES:
        raise FrameError(
            f"datagram of {n} bytes is too short: need a {PACKET_HEADER_NBYTES}-byte header "
            "and at least 1 payload byte"
        )
    if n > MAX_DATAGRAM:
        raise FrameError(f"datagram of {n} bytes exceeds {MAX_DATAGRAM} (payload > {MAX_PAYLOAD})")
    seq, lo, hi = PACKET_HEADER.unpack_from(datagram)
    return seq, lo | hi << 32, memoryview(datagram)[PACKET_HEADER_NBYTES:]


def frame_record(
    header: FrameHeader, adc: bytes | bytearray | memoryview, mac_key: AdcMacKey | None = None
) -> bytes:
    """One frame record: header (with ``adc_crc32`` computed here) + ADC bytes, and with
    ``mac_key`` ``FLAG_MAC`` set and the MAC trailer; checks the header's length field."""
    if len(adc) != header.adc_nbytes:
        raise FrameError(f"header says {header.adc_nbytes} ADC bytes, got {len(adc)}")
    flags = FLAG_MAC if mac_key is not None else 0
    head = pack_frame_header(dataclasses.replace(header, adc_crc32=zlib.crc32(adc), flags=flags))
    tag = mac_key.tag(head, adc) if mac_key is not None else b""
    return head + bytes(adc) + tag


def record_mac_ok(record: bytes | bytearray | memoryview, mac_key: AdcMacKey) -> bool:
    """Whether a complete record (header, ADC, trailer) carries a valid MAC under ``mac_key``;
    False for a record without ``FLAG_MAC``."""
    view = memoryview(record)
    header = parse_frame_header(view)
    if header is None or not header.authenticated or len(view) != header.record_nbytes:
        return False
    adc_end = FRAME_HEADER_NBYTES + header.adc_nbytes
    return mac_key.verify(
        view[:FRAME_HEADER_NBYTES], view[FRAME_HEADER_NBYTES:adc_end], view[adc_end:]
    )


def adc_crc_ok(header: FrameHeader, adc: bytes | bytearray | memoryview) -> bool:
    """Whether ``adc`` (the bytes after the header) is what the sender's CRC describes."""
    return len(adc) == header.adc_nbytes and zlib.crc32(adc) == header.adc_crc32
