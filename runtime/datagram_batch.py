"""A batch of received datagrams in preallocated slots of one buffer, parsed with numpy.

The receive thread fills ``DatagramBatch`` slot by slot (``recv_into`` straight into slot
``i``, no bytes object per datagram) and hands the whole batch to
``Reassembler.push_batch``, which parses every packet header at once (``parse``) and
places the payloads that land in an open frame with one vectorised copy per frame.

A slot is ``MAX_DATAGRAM + 1`` bytes, so a datagram larger than the format allows is seen
as oversized (truncated to one byte more than the maximum), as with a single buffer.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from deeperradar.hwconfig.errors import ConfigError
from deeperradar.hwconfig.udp_packets import FRAME_MAGIC, MAX_DATAGRAM, PACKET_HEADER_NBYTES

SLOT_NBYTES = MAX_DATAGRAM + 1
_MAGIC = np.frombuffer(FRAME_MAGIC, dtype=np.uint8)
_SHIFTS = np.array([0, 8, 16, 24, 32, 40], dtype=np.int64)  # u48 byte count, little-endian


class DatagramBatch:
    """Up to ``capacity`` datagrams: ``slots[i, :lengths[i]]`` is datagram ``i`` of ``n``."""

    def __init__(self, capacity: int = 256) -> None:
        if capacity < 1:
            raise ConfigError(f"a datagram batch holds at least 1 datagram, got {capacity}")
        self.capacity = capacity
        self.slots: npt.NDArray[np.uint8] = np.zeros((capacity, SLOT_NBYTES), dtype=np.uint8)
        self.lengths: npt.NDArray[np.int64] = np.zeros(capacity, dtype=np.int64)
        self.n = 0
        # One writable view per slot, made once: recv_into(self.views[i]) per datagram.
        self.views = [memoryview(self.slots[i]) for i in range(capacity)]

    def append(self, datagram: bytes | bytearray | memoryview) -> None:
        """Copy one datagram into the next slot (tests, replays; the receiver uses views)."""
        if self.n >= self.capacity:
            raise ConfigError(f"datagram batch is full ({self.capacity})")
        k = min(len(datagram), SLOT_NBYTES)
        self.views[self.n][:k] = memoryview(datagram)[:k]
        self.lengths[self.n] = len(datagram)
        self.n += 1

    def clear(self) -> None:
        self.n = 0


def parse(
    slots: npt.NDArray[np.uint8], lengths: npt.NDArray[np.int64]
) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.bool_]]:
    """Byte offsets of ``len(lengths)`` datagrams, and which need the one-by-one path: a
    length outside the format (malformed) or a payload that starts with the frame magic (a
    header candidate, rare: one per frame)."""
    n = len(lengths)
    head = slots[:n, 4:PACKET_HEADER_NBYTES].astype(np.int64)  # u48 byte count
    offsets: npt.NDArray[np.int64] = np.bitwise_or.reduce(head << _SHIFTS, axis=1)
    well_formed = (lengths > PACKET_HEADER_NBYTES) & (lengths <= MAX_DATAGRAM)
    p0 = PACKET_HEADER_NBYTES
    magic = np.all(slots[:n, p0 : p0 + len(_MAGIC)] == _MAGIC, axis=1)
    special: npt.NDArray[np.bool_] = ~well_formed | magic
    return offsets, special
