"""``Reassembler.push_batch``: a batch of datagrams (``runtime.datagram_batch``) placed with
numpy, with the results and counts of ``push`` on each datagram in turn.

A run of datagrams that each fall inside exactly one open frame (and are not header
candidates) is placed a frame at a time: their slots, lengths and duplicates found with
array operations, the in-order payloads copied by one strided copy. The run ends where a
frame completes (later datagrams must see it done) or a datagram needs the one-by-one path
(an orphan, a datagram two candidates share, a header, a malformed one).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt

from deeperradar.hwconfig.udp_packets import MAX_DATAGRAM, MAX_PAYLOAD, PACKET_HEADER_NBYTES

from . import datagram_batch
from .frame_records import Ident, Partial, Result


class BatchPlacement:
    """The batch path of ``runtime.reassembly.Reassembler`` (a mixin of it)."""

    if TYPE_CHECKING:  # provided by Reassembler
        _open: dict[tuple[int, Ident], Partial]
        _high: int

        def push(self, datagram: memoryview, now_ns: int) -> list[Result]: ...
        def _count(self, kind: str, n: int = 1) -> None: ...
        def _complete(self, p: Partial, now_ns: int, out: list[Result]) -> None: ...

    def push_batch(
        self, slots: npt.NDArray[np.uint8], lengths: npt.NDArray[np.int64], now_ns: int
    ) -> list[Result]:
        """Feed datagrams ``slots[i, :lengths[i]]`` in order (``runtime.datagram_batch``): the
        results and counts of ``push`` on each in turn, but the datagrams that land in an
        open frame are placed a frame at a time with numpy, not one Python step each."""
        out: list[Result] = []
        offsets, special = datagram_batch.parse(slots, lengths)
        i, n = 0, len(lengths)
        for stop in [*np.flatnonzero(special).tolist(), n]:
            while i < stop:
                i += self._place_run(slots, offsets, lengths, i, stop, now_ns, out)
            if stop < n:  # a header candidate or a malformed datagram: the one-by-one path
                out += self.push(memoryview(slots[stop])[: int(lengths[stop])], now_ns)
                i = stop + 1
        return out

    def _place_run(
        self,
        slots: npt.NDArray[np.uint8],
        offsets: npt.NDArray[np.int64],
        lengths: npt.NDArray[np.int64],
        i: int,
        stop: int,
        now_ns: int,
        out: list[Result],
    ) -> int:
        """Place datagrams ``i..`` (well formed, no header) until one falls outside exactly
        one open frame or a frame completes; returns how many were consumed."""
        offs = offsets[i:stop]
        parts = list(self._open.values())
        target = np.full(len(offs), -1, dtype=np.int64)
        hits = np.zeros(len(offs), dtype=np.int64)
        for k, p in enumerate(parts):
            inside = (offs > p.start) & (offs < p.end)
            hits += inside
            target[inside] = k
        outside = np.flatnonzero(hits != 1)
        m = int(outside[0]) if len(outside) else len(offs)
        if m == 0:  # an orphan, or a datagram two candidates share: the one-by-one path
            out += self.push(memoryview(slots[i])[: int(lengths[i])], now_ns)
            return 1
        plan = []
        cut = m  # a frame that completes ends the run there: later datagrams see it done
        for k in np.unique(target[:m]).tolist():
            p = parts[k]
            idx = np.flatnonzero(target[:m] == k)
            off = offs[idx]
            slot, misaligned = np.divmod(off - p.start, MAX_PAYLOAD)
            size = lengths[i + idx] - PACKET_HEADER_NBYTES
            fit = (misaligned == 0) & (size == np.minimum(MAX_PAYLOAD, p.end - off))
            new = fit & ~p.seen[np.where(fit, slot, 0)]
            first = np.zeros(int(new.sum()), dtype=np.bool_)  # a repeat in the run: duplicate
            first[np.unique(slot[new], return_index=True)[1]] = True
            new[np.flatnonzero(new)[~first]] = False
            missing = len(p.seen) - p.n_packets
            done = np.cumsum(new)
            if len(done) and done[-1] >= missing:
                cut = min(cut, int(idx[np.searchsorted(done, missing)]) + 1)
            plan.append((p, idx, slot, fit, new, size))
        self._count("received", cut)
        for p, idx, slot, fit, new, size in plan:
            before = idx < cut
            self._count("malformed", int(np.count_nonzero(before & ~fit)))
            self._count("duplicate", int(np.count_nonzero(before & fit & ~new)))
            add = before & new
            if add.any():
                self._fill(p, slots, i + idx[add], slot[add], size[add], now_ns, out)
        return cut

    def _fill(
        self,
        p: Partial,
        slots: npt.NDArray[np.uint8],
        rows: npt.NDArray[np.int64],
        slot: npt.NDArray[np.int64],
        size: npt.NDArray[np.int64],
        now_ns: int,
        out: list[Result],
    ) -> None:
        """New datagrams ``slots[rows]`` into slots ``slot`` of ``p``: full ones by one copy."""
        p.seen[slot] = True
        p.nbytes += int(size.sum())
        p.n_packets += len(rows)
        p.last_ns = now_ns
        self._high = max(self._high, p.start + int((slot * MAX_PAYLOAD + size).max()))
        if p.buf is not None:
            flat = np.frombuffer(p.buf, dtype=np.uint8)
            full = size == MAX_PAYLOAD
            n_full = len(flat) // MAX_PAYLOAD
            grid = flat[: n_full * MAX_PAYLOAD].reshape(n_full, MAX_PAYLOAD)
            rows_f, slot_f = rows[full], slot[full]
            k = len(rows_f)
            body = slice(PACKET_HEADER_NBYTES, MAX_DATAGRAM)
            if k and rows_f[-1] - rows_f[0] == k - 1 and bool(np.all(np.diff(slot_f) == 1)):
                # in order (the usual case): one strided copy, no gather
                grid[slot_f[0] : slot_f[0] + k] = slots[rows_f[0] : rows_f[0] + k, body]
            else:
                grid[slot_f] = slots[rows_f, body]
            for r, s, n in zip(rows[~full], slot[~full], size[~full], strict=True):
                rel = int(s) * MAX_PAYLOAD  # the record's short last datagram
                flat[rel : rel + n] = slots[r, PACKET_HEADER_NBYTES : PACKET_HEADER_NBYTES + n]
        if p.nbytes == p.end - p.start:
            self._complete(p, now_ns, out)
