"""A batch of received datagrams in preallocated slots of one buffer, parsed with numpy.

The receive thread fills ``DatagramBatch`` slot by slot (``recv_into`` straight into slot
``i``, no bytes object per datagram) and hands the whole batch to
``Reassembler.push_batch``, which parses every packet header at once (``parse``) and
places the payloads that land in an open frame with one vectorised copy per frame.

Where the C library has ``recvmmsg`` (Linux), ``receive`` takes everything the socket holds
in one system call (through ctypes), with each datagram's source address; elsewhere the
receiver falls back to one ``recv_into`` per datagram (``HAVE_RECVMMSG`` False).

A slot is ``MAX_DATAGRAM + 1`` bytes, so a datagram larger than the format allows is seen
as oversized (truncated to one byte more than the maximum), as with a single buffer.
"""

from __future__ import annotations

import ctypes
import errno
import socket
import sys

import numpy as np
import numpy.typing as npt

from deeperradar.hwconfig.errors import ConfigError
from deeperradar.hwconfig.udp_packets import FRAME_MAGIC, MAX_DATAGRAM, PACKET_HEADER_NBYTES

SLOT_NBYTES = MAX_DATAGRAM + 1
_MAGIC = np.frombuffer(FRAME_MAGIC, dtype=np.uint8)
_SHIFTS = np.array([0, 8, 16, 24, 32, 40], dtype=np.int64)  # u48 byte count, little-endian


MSG_DONTWAIT = getattr(socket, "MSG_DONTWAIT", 0x40)
_SOCKADDR_NBYTES = 16  # struct sockaddr_in


class _IoVec(ctypes.Structure):
    _fields_ = [("iov_base", ctypes.c_void_p), ("iov_len", ctypes.c_size_t)]


class _MsgHdr(ctypes.Structure):
    _fields_ = [
        ("msg_name", ctypes.c_void_p),
        ("msg_namelen", ctypes.c_uint32),
        ("msg_iov", ctypes.POINTER(_IoVec)),
        ("msg_iovlen", ctypes.c_size_t),
        ("msg_control", ctypes.c_void_p),
        ("msg_controllen", ctypes.c_size_t),
        ("msg_flags", ctypes.c_int),
    ]


class _MMsgHdr(ctypes.Structure):
    _fields_ = [("msg_hdr", _MsgHdr), ("msg_len", ctypes.c_uint)]


def _libc_recvmmsg() -> object | None:
    if not sys.platform.startswith("linux"):
        return None
    try:
        fn = ctypes.CDLL(None, use_errno=True).recvmmsg
    except (OSError, AttributeError):
        return None
    fn.argtypes = [ctypes.c_int, ctypes.c_void_p, ctypes.c_uint, ctypes.c_int,
                   ctypes.c_void_p]  # fmt: skip
    fn.restype = ctypes.c_int
    return fn


_RECVMMSG = _libc_recvmmsg()
HAVE_RECVMMSG = _RECVMMSG is not None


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
        # recvmmsg's message headers: slot i's iovec and source address, made once
        self.names: npt.NDArray[np.uint8] = np.zeros((capacity, _SOCKADDR_NBYTES), np.uint8)
        self._iov = (_IoVec * capacity)()
        self._msgs = (_MMsgHdr * capacity)()
        base, names = self.slots.ctypes.data, self.names.ctypes.data
        for i in range(capacity):
            self._iov[i].iov_base = base + i * SLOT_NBYTES
            self._iov[i].iov_len = SLOT_NBYTES
            hdr = self._msgs[i].msg_hdr
            hdr.msg_name = names + i * _SOCKADDR_NBYTES
            hdr.msg_iov = ctypes.pointer(self._iov[i])
            hdr.msg_iovlen = 1
        fields = np.dtype({"names": ["namelen", "len"], "formats": ["<u4", "<u4"],
                           "offsets": [_MsgHdr.msg_namelen.offset, _MMsgHdr.msg_len.offset],
                           "itemsize": ctypes.sizeof(_MMsgHdr)})  # fmt: skip
        self._fields = np.frombuffer(memoryview(self._msgs).cast("B"), dtype=fields)

    def receive(self, fd: int) -> int:
        """``recvmmsg``: what the socket ``fd`` holds into the free slots, without blocking,
        in one system call; returns how many came (0: none). Their source addresses are
        ``names[i]`` (``sockaddr_in``). Only where ``HAVE_RECVMMSG``."""
        assert _RECVMMSG is not None
        start, free = self.n, self.capacity - self.n
        if free == 0:
            return 0
        self._fields["namelen"][start:] = _SOCKADDR_NBYTES
        first = ctypes.addressof(self._msgs) + start * ctypes.sizeof(_MMsgHdr)
        got = _RECVMMSG(fd, first, free,
                        MSG_DONTWAIT, None)  # type: ignore[operator]  # fmt: skip
        if got < 0:
            err = ctypes.get_errno()
            if err in (errno.EAGAIN, errno.EWOULDBLOCK, errno.EINTR):
                return 0
            raise OSError(err, f"recvmmsg: {errno.errorcode.get(err, err)}")
        self.lengths[start : start + got] = self._fields["len"][start : start + got]
        self.n += got
        return int(got)

    def drop(self, keep: npt.NDArray[np.bool_], start: int) -> None:
        """Keep only the datagrams ``start + i`` with ``keep[i]`` of those from ``start`` on
        (e.g. those of the right source), in order."""
        rows = start + np.flatnonzero(keep)
        k = len(rows)
        self.slots[start : start + k] = self.slots[rows]
        self.lengths[start : start + k] = self.lengths[rows]
        self.names[start : start + k] = self.names[rows]
        self.n = start + k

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
