"""DCA1000-style packets and frame records: round trip, known-answer bytes, rejection."""

from __future__ import annotations

import dataclasses
import struct
import zlib

import numpy as np
import pytest

from deeperradar.hwconfig.adc_auth import AdcMacKey
from deeperradar.hwconfig.errors import FrameError
from deeperradar.hwconfig.udp_packets import (
    FLAG_MAC,
    FRAME_HEADER_NBYTES,
    MAC_NBYTES,
    MAX_DATAGRAM,
    MAX_PAYLOAD,
    FrameHeader,
    adc_crc_ok,
    frame_record,
    indices_to_mask,
    mask_to_indices,
    n_packets,
    pack_frame_header,
    packetize,
    parse_frame_header,
    parse_packet,
    record_mac_ok,
)


def test_packet_header_known_answer() -> None:
    # seq 0x01020304, byte count 0x0000_0A0B_0C0D_0E0F -> LE u32 + LE u48.
    (pkt,) = packetize(b"\xaa\xbb", first_seq=0x01020304, first_byte=0x0A0B0C0D0E0F)
    assert pkt == bytes.fromhex("040302010f0e0d0c0b0aaabb")


def test_packetize_round_trip_and_byte_counts() -> None:
    rng = np.random.default_rng(0)
    record = rng.integers(0, 256, size=3 * MAX_PAYLOAD + 17, dtype=np.uint8).tobytes()
    pkts = packetize(record, first_seq=7, first_byte=1000)
    assert len(pkts) == n_packets(len(record)) == 4
    assert all(len(p) <= MAX_DATAGRAM for p in pkts)
    joined = b""
    for i, p in enumerate(pkts):
        seq, off, payload = parse_packet(p)
        assert seq == 7 + i
        assert off == 1000 + len(joined)  # bytes sent before this payload
        joined += bytes(payload)
    assert joined == record
    assert len(parse_packet(pkts[-1])[2]) == 17


def test_sequence_and_byte_count_wrap() -> None:
    pkts = packetize(b"x" * (2 * MAX_PAYLOAD), first_seq=2**32 - 1, first_byte=2**48 - 10)
    assert parse_packet(pkts[0])[:2] == (2**32 - 1, 2**48 - 10)
    assert parse_packet(pkts[1])[:2] == (0, MAX_PAYLOAD - 10)


@pytest.mark.parametrize("n", [0, 5, 10, MAX_DATAGRAM + 1])
def test_parse_rejects_short_and_oversized(n: int) -> None:
    with pytest.raises(FrameError):
        parse_packet(b"\0" * n)


def test_packetize_rejects_bad_arguments() -> None:
    with pytest.raises(FrameError):
        packetize(b"", 0, 0)
    with pytest.raises(FrameError):
        packetize(b"x", -1, 0)
    with pytest.raises(FrameError):
        packetize(b"x", 0, 2**48)


def test_frame_header_known_answer_and_round_trip() -> None:
    h = FrameHeader(
        frame_counter=5,
        rx_mask=0b101,
        tx_mask=0xFFF,
        adc_nbytes=100,
        profile_id=2,
        timestamp_ns=123456789,
        adc_crc32=0xDEADBEEF,
    )
    raw = pack_frame_header(h)
    assert len(raw) == FRAME_HEADER_NBYTES == 36
    assert raw[:8] == b"DRF1\x02\x24\x02\x00"  # magic, version 2, 36-byte header, profile 2
    assert raw[8:20] == bytes.fromhex("050000000500ff0f64000000")
    assert raw[28:32] == bytes.fromhex("efbeadde")
    assert struct.unpack("<I", raw[32:])[0] == zlib.crc32(raw[:32])
    assert parse_frame_header(raw) == h
    assert h.rx == (0, 2) and h.record_nbytes == 136


def test_frame_record_seals_the_payload_crc() -> None:
    adc = b"123456789"  # CRC-32's published check value for this input is 0xCBF43926
    rec = frame_record(FrameHeader(1, 3, 1, len(adc), 2, 0), adc)
    h = parse_frame_header(rec)
    assert h is not None and h.adc_crc32 == 0xCBF43926 and rec[FRAME_HEADER_NBYTES:] == adc
    assert adc_crc_ok(h, adc) and not adc_crc_ok(h, b"123456788") and not adc_crc_ok(h, adc[:-1])


def test_frame_header_rejects_corruption() -> None:
    raw = bytearray(pack_frame_header(FrameHeader(1, 3, 1, 8, 2, 0)))
    raw[12] ^= 0x04  # flip an Rx mask bit: CRC must catch it
    assert parse_frame_header(raw) is None
    assert parse_frame_header(b"DRF1" + b"\0" * 10) is None
    assert parse_frame_header(b"\0" * 64) is None
    with pytest.raises(FrameError):
        pack_frame_header(FrameHeader(1, 1 << 16, 1, 8, 2, 0))
    with pytest.raises(FrameError):
        frame_record(FrameHeader(1, 3, 1, 8, 2, 0), b"123")


def test_masks() -> None:
    assert indices_to_mask([0, 2, 15]) == 0x8005
    assert mask_to_indices(0x8005) == (0, 2, 15)
    with pytest.raises(FrameError):
        indices_to_mask([16])


def test_mac_flag_round_trips_and_other_flag_bits_are_not_headers() -> None:
    key = AdcMacKey(bytes(range(16)))
    h = FrameHeader(7, 0b101, 0b11, 8, 1, 123)
    rec = frame_record(h, b"abcdefgh", key)
    parsed = parse_frame_header(rec)
    assert parsed is not None and parsed.flags == FLAG_MAC and parsed.authenticated
    assert parsed.record_nbytes == len(rec) == 36 + 8 + MAC_NBYTES and record_mac_ok(rec, key)
    plain = frame_record(h, b"abcdefgh")
    assert parse_frame_header(plain).flags == 0 and len(plain) == 44  # type: ignore[union-attr]
    with pytest.raises(FrameError, match="flags"):
        pack_frame_header(dataclasses.replace(h, flags=2))
    bad = bytearray(plain[:36])
    bad[7] = 0x02  # an unknown flag, header CRC recomputed: not a header of this version
    bad[32:36] = zlib.crc32(bytes(bad[:32])).to_bytes(4, "little")
    assert parse_frame_header(bytes(bad)) is None
