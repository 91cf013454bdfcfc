"""Frames from DCA1000-style datagrams, by byte count: pure, no sockets, no clocks of its own.

The stream format is ``hwconfig.udp_packets``: frame records (36-byte header + ADC) back to
back, each packetized on its own 1456-byte grid. The reassembler

- opens a frame when a datagram's payload is a valid frame header, and places every other
  datagram by its byte count into the open frame whose record spans it;
- ignores duplicates, keeps datagrams that arrive before their frame's header (reordering)
  as orphans until the header comes, and forgets anything that falls more than
  ``reorder_window_bytes`` behind the newest byte seen;
- knows a frame by its identity (frame counter, sender timestamp): a copy of a header at
  another byte count (a duplicated datagram whose count was damaged) opens a second
  *candidate* for the same frame; datagrams go to every candidate they fit, the first
  candidate that completes with a good payload CRC is the frame, the others vanish, and a
  frame that no candidate completes is dropped once;
- passes on a frame only when every byte arrived, the ADC bytes match the header's CRC-32
  (else ``corrupt``), with a MAC source set (SecOC on, ``hwconfig.adc_auth``) the record
  carries a MAC that verifies under the current session and a sender timestamp newer than
  every frame delivered so far (else ``unauthenticated``; a bad MAC is handled as a bad
  CRC: another candidate of the frame may still come), the
  header names this profile, its Rx mask equals the configured
  one with a length that matches the mask, and its Tx mask (the Tx that transmitted the
  frame) equals the configured Tx set (else ``wrong_tx``: a frame of another Tx set is
  decoded with the wrong DDM gap and the wrong virtual array, so it is never passed on);
  every other frame comes out as a ``FrameDrop`` with a reason (``runtime.stats.DropReason``);
- lets only bytes placed in a frame whose header it has seen advance its newest-byte mark,
  so a stray datagram with a byte count far ahead stays an orphan and harms nothing;
- infers frames whose header never arrived from gaps in the frame counter (``missing``),
  and resynchronises when a *newer* header (later sender timestamp than any seen) starts
  at a byte count already passed (sender restarted); an older header there is a stale
  copy and is ignored.

Time is passed in (``now_ns``, the receiver's ``time.time_ns()``), so everything here is
testable with scripted datagram sequences. ``push`` takes one datagram; ``push_batch``
(``runtime.batch_placement``) a batch of them with the same results, placed with numpy.
"""

from __future__ import annotations

from collections import OrderedDict
from collections.abc import Sequence

import numpy as np

from deeperradar.hwconfig.adc import frame_nbytes
from deeperradar.hwconfig.adc_auth import MAC_NBYTES, MacSource
from deeperradar.hwconfig.errors import FrameError
from deeperradar.hwconfig.geometry import validate_rx, validate_tx
from deeperradar.hwconfig.profile import Profile
from deeperradar.hwconfig.udp_packets import (
    FRAME_HEADER_NBYTES,
    MAX_PAYLOAD,
    SEQ_MOD,
    FrameHeader,
    adc_crc_ok,
    indices_to_mask,
    parse_frame_header,
    parse_packet,
)

from .batch_placement import BatchPlacement
from .frame_records import AssembledFrame, FrameDrop, Ident, Partial, Result
from .stats import DropReason, LinkStats

__all__ = ["AssembledFrame", "FrameDrop", "Reassembler", "Result"]

_MAX_TRACKED_GAP = 64  # larger counter gaps are reported at once, not held as pending
_RECENT = 256  # finished frames remembered, to recognise late copies of them
_MAX_OPEN = 8  # frame candidates at once (more: the oldest goes); bounds memory to 8 records
_ADDED, _DUPLICATE, _MISFIT = "added", "duplicate", "misfit"


class Reassembler(BatchPlacement):
    """Datagrams in, ``AssembledFrame`` / ``FrameDrop`` out (see the module doc)."""

    def __init__(
        self,
        profile: Profile,
        rx: Sequence[int] | None,
        *,
        tx: Sequence[int] | None = None,
        reorder_window_bytes: int = 256 * MAX_PAYLOAD,
        timeout_s: float | None = None,
        stats: LinkStats | None = None,
    ) -> None:
        if reorder_window_bytes < MAX_PAYLOAD:
            raise FrameError(f"reorder window must be >= {MAX_PAYLOAD} bytes")
        self.profile = profile
        self.window = reorder_window_bytes
        period = profile.frame_period_s
        self.timeout_ns = round(1e9 * (2.0 * period + 0.1 if timeout_s is None else timeout_s))
        self.stats = stats
        self._expected_mask: int | None = None
        self._expected_tx_mask = 0
        self._mac: MacSource | None = None
        self._newest_delivered_ts: int | None = None  # sender timestamp of the newest delivery
        self.set_expected(rx, tx)
        self._open: dict[tuple[int, Ident], Partial] = {}  # (start, ident) -> candidate
        self._orphans: dict[int, tuple[bytes, int]] = {}  # offset -> (payload, ns)
        self._pending: dict[int, tuple[int, int]] = {}  # missing counter -> (deadline, ns)
        self._fate: OrderedDict[Ident, str] = OrderedDict()  # finished frames: outcome
        # frames whose candidate failed the CRC (or MAC): reported when no other candidate can
        # come
        self._corrupt: dict[Ident, tuple[int, int, str, DropReason]] = {}  # (deadline, ns, ...)
        self._missing: OrderedDict[int, None] = OrderedDict()  # counters reported missing
        self._done: OrderedDict[int, int] = OrderedDict()  # start -> end of finished records
        self._last_counter: int | None = None
        self._newest_ts: int | None = None
        self._high = 0  # one past the newest stream byte placed in a frame
        self.packets: dict[str, int] = {
            k: 0 for k in ("received", "duplicate", "late", "orphan_dropped", "malformed")
        }

    # ----------------------------------------------------------------- config
    def set_expected(self, rx: Sequence[int] | None, tx: Sequence[int] | None = None) -> None:
        """The Rx set frames must carry and the Tx set that must have transmitted them (the
        verified configuration; ``tx`` None: all of the profile's Tx); ``rx`` None drops
        everything as not configured."""
        self._expected_mask = None if rx is None else indices_to_mask(validate_rx(self.profile, rx))
        self._expected_tx_mask = indices_to_mask(validate_tx(self.profile, tx))

    def set_mac_key(self, mac: MacSource | None) -> None:
        """From now on frames must carry a MAC that verifies under ``mac.current()`` (SecOC
        on, ``hwconfig.adc_auth``); None: no MAC is required (nor checked)."""
        self._mac = mac

    # ----------------------------------------------------------------- input
    def push(self, datagram: bytes | bytearray | memoryview, now_ns: int) -> list[Result]:
        """Feed one datagram; returns frames completed and drops decided by it."""
        try:
            _, off, payload = parse_packet(datagram)
        except FrameError:
            self._count("malformed")
            return []
        self._count("received")
        out: list[Result] = []
        header = parse_frame_header(payload)
        if header is not None:
            self._on_header(header, off, payload, now_ns, out)
        else:
            self._place(off, payload, now_ns, out)
        return out

    def expire(self, now_ns: int) -> list[Result]:
        """Give up on frames and orphans idle for longer than the timeout (call periodically)."""
        out: list[Result] = []
        self._evict(out, now_ns=now_ns)
        return out

    def flush(self) -> list[Result]:
        """End of stream: everything still open is dropped (incomplete / missing)."""
        out: list[Result] = []
        for p in list(self._open.values()):
            self._drop_partial(p, DropReason.INCOMPLETE, out)
        for counter in list(self._pending):
            del self._pending[counter]
            self._report_missing(counter, "header never arrived", out)
        for ident in list(self._corrupt):
            self._report_corrupt(ident, out)
        self._count("orphan_dropped", len(self._orphans))
        self._orphans.clear()
        return out

    @property
    def open_frames(self) -> int:
        return len(self._open)

    # ----------------------------------------------------------------- internals
    def _count(self, kind: str, n: int = 1) -> None:
        if n:
            self.packets[kind] += n
            if self.stats is not None:
                self.stats.record_packets(kind, n)

    def _in_done(self, off: int) -> bool:
        return any(s <= off < e for s, e in self._done.items())

    def _on_header(
        self, h: FrameHeader, off: int, payload: memoryview, now_ns: int, out: list[Result]
    ) -> None:
        ident = (h.frame_counter, h.timestamp_ns)
        if (off, ident) in self._open:
            self._count("duplicate")  # the same header datagram again
            return
        newer = self._newest_ts is None or h.timestamp_ns > self._newest_ts
        if off + self.window < self._high or self._in_done(off):
            if not newer:
                self._count("late")  # a stale copy of a header, where a record already was
                return
            # A newer frame where the stream has already been: the sender restarted.
            self._reset(out, f"byte count went back from {self._high} to {off}")
        if ident in self._fate or (not newer and h.frame_counter in self._missing):
            self._count("late")  # this frame is already delivered or given up
            return
        if newer:
            self._newest_ts = h.timestamp_ns
        if not any(p.ident == ident for p in self._open.values()):
            self._account_counter(h.frame_counter, off, now_ns, out)
        reason, detail = self._judge(h)
        n_slots = -(-h.record_nbytes // MAX_PAYLOAD)
        p = Partial(
            header=h,
            start=off,
            end=off + h.record_nbytes,
            buf=None if reason is not None else bytearray(h.record_nbytes),
            seen=np.zeros(n_slots, dtype=np.bool_),
            first_ns=now_ns,
            last_ns=now_ns,
        )
        if reason is not None:
            self._settle(ident, str(reason))
            out.append(FrameDrop(reason, h.frame_counter, detail))
        self._open[p.key] = p
        self._add(p, off, payload, now_ns, out)
        for o in [o for o in self._orphans if p.start < o < p.end]:
            data, _ = self._orphans[o]
            if self._add(p, o, memoryview(data), now_ns, out) == _ADDED:
                del self._orphans[o]
        while len(self._open) > _MAX_OPEN:
            self._drop_partial(self._least_needed(), DropReason.INCOMPLETE, out)
        self._evict(out)

    def _least_needed(self) -> Partial:
        """The candidate to give up first: the newest copy of a frame that has another
        candidate (a header copy), else the oldest candidate."""
        seen: dict[Ident, int] = {}
        for p in self._open.values():
            seen[p.ident] = seen.get(p.ident, 0) + 1
        copies = [p for p in self._open.values() if seen[p.ident] > 1]
        return copies[-1] if copies else next(iter(self._open.values()))

    def _judge(self, h: FrameHeader) -> tuple[DropReason | None, str]:
        if h.profile_id != self.profile.profile_id:
            return DropReason.WRONG_PROFILE, (
                f"frame is of profile id {h.profile_id}, expected {self.profile.profile_id}"
            )
        n_r = len(h.rx)
        if not 1 <= n_r <= self.profile.n_rx or h.rx[-1] >= self.profile.n_rx:
            return DropReason.WRONG_RX, f"rx mask {h.rx_mask:#06x} is not valid on this profile"
        if h.adc_nbytes != frame_nbytes(self.profile, n_r):
            return DropReason.WRONG_RX, (
                f"{h.adc_nbytes} ADC bytes do not match {n_r} Rx "
                f"({frame_nbytes(self.profile, n_r)} expected)"
            )
        if self._expected_mask is None:
            return DropReason.NOT_CONFIGURED, "no verified channel configuration yet"
        if self._mac is not None and not h.authenticated:
            return DropReason.UNAUTHENTICATED, "frame carries no MAC (SecOC is on)"
        if h.rx_mask != self._expected_mask:
            return DropReason.WRONG_RX, (
                f"frame carries Rx {list(h.rx)} (mask {h.rx_mask:#06x}), configured mask "
                f"{self._expected_mask:#06x}"
            )
        if h.tx_mask != self._expected_tx_mask:
            want = [t for t in range(16) if self._expected_tx_mask >> t & 1]
            return DropReason.WRONG_TX, (
                f"frame was transmitted by Tx {list(h.tx)} (mask {h.tx_mask:#05x}), configured "
                f"Tx {want} (mask {self._expected_tx_mask:#05x})"
            )
        return None, ""

    def _account_counter(self, c: int, off: int, now_ns: int, out: list[Result]) -> None:
        if self._pending.pop(c, None) is not None:
            return  # a header that came late (reordered) but within the window
        last = self._last_counter
        if last is not None:
            gap = (c - last - 1) % SEQ_MOD
            if gap >= SEQ_MOD // 2:
                return  # older than the newest header: reordered, nothing new is missing
            if gap > _MAX_TRACKED_GAP:
                out.append(
                    FrameDrop(DropReason.MISSING, None, f"frames {last + 1}..{c - 1} lost", gap)
                )
            else:
                for k in range(1, gap + 1):
                    self._pending[(last + k) % SEQ_MOD] = (off + self.window, now_ns)
        self._last_counter = c

    def _add(
        self, p: Partial, off: int, payload: memoryview, now_ns: int, out: list[Result]
    ) -> str:
        rel = off - p.start
        n = len(payload)
        slot, misaligned = divmod(rel, MAX_PAYLOAD)
        if misaligned or not 0 <= rel < p.end - p.start or n != min(MAX_PAYLOAD, p.end - off):
            return _MISFIT
        if p.seen[slot]:
            return _DUPLICATE
        p.seen[slot] = True
        if p.buf is not None:
            p.buf[rel : rel + n] = payload
        p.nbytes += n
        p.n_packets += 1
        p.last_ns = now_ns
        if slot:
            # Only payload placed in a frame whose header was seen moves the newest-byte
            # mark: a stray datagram (or a header copy) far ahead must not make the frames
            # being assembled look stale.
            self._high = max(self._high, off + n)
        if p.nbytes == p.end - p.start:
            self._complete(p, now_ns, out)
        return _ADDED

    def _complete(self, p: Partial, now_ns: int, out: list[Result]) -> None:
        del self._open[p.key]
        ident = p.ident
        if p.buf is None:  # condemned at its header (reported then): its bytes are done
            self._mark_done(p)
            return
        if ident in self._fate:
            return  # another candidate of this frame settled it
        refused = self._verdict(p.header, p.buf, p.n_packets)
        if refused is None:
            self._newest_delivered_ts = max(self._newest_delivered_ts or 0, p.header.timestamp_ns)
            self._settle(ident, "delivered")
            self._mark_done(p)
            for other in [q for q in self._open.values() if q.ident == ident]:
                del self._open[other.key]  # copies at wrong byte counts: nothing to report
            out.append(AssembledFrame(p.header, p.buf, p.start, p.first_ns, now_ns, p.n_packets))
            return
        # Not reported yet: the frame's true header may still come at another byte count
        # (this candidate was a copy of it), until the stream has moved on past the window.
        reason, why = refused
        self._corrupt[ident] = (p.end + self.window, now_ns, why, reason)

    def _verdict(
        self, h: FrameHeader, record: bytearray, n_packets: int
    ) -> tuple[DropReason, str] | None:
        """Why a complete record is refused (its CRC-32, then its MAC), None: deliver it."""
        view = memoryview(record)
        adc_end = FRAME_HEADER_NBYTES + h.adc_nbytes
        if not adc_crc_ok(h, view[FRAME_HEADER_NBYTES:adc_end]):
            return DropReason.CORRUPT, (
                f"every byte arrived but the ADC payload fails the header's CRC-32 "
                f"{h.adc_crc32:#010x} ({n_packets} datagrams)"
            )
        if self._mac is None:
            return None
        key = self._mac.current()
        if key is None:
            return DropReason.UNAUTHENTICATED, "no SecOC session yet to verify the frame's MAC"
        if len(view) != adc_end + MAC_NBYTES or not key.verify(
            view[:FRAME_HEADER_NBYTES], view[FRAME_HEADER_NBYTES:adc_end], view[adc_end:]
        ):
            return DropReason.UNAUTHENTICATED, "the frame's MAC does not verify (SecOC session)"
        newest = self._newest_delivered_ts
        if newest is not None and h.timestamp_ns <= newest:
            # a genuine frame of this session, sent before one already delivered: a replay
            return DropReason.UNAUTHENTICATED, "replayed: older than a frame already delivered"
        return None

    def _settle(self, ident: Ident, outcome: str) -> None:
        self._fate[ident] = outcome
        self._corrupt.pop(ident, None)
        while len(self._fate) > _RECENT:
            self._fate.popitem(last=False)

    def _mark_done(self, p: Partial) -> None:
        self._done[p.start] = p.end
        while len(self._done) > _RECENT:
            self._done.popitem(last=False)

    def _place(self, off: int, payload: memoryview, now_ns: int, out: list[Result]) -> None:
        candidates = [p for p in self._open.values() if p.start < off < p.end]
        results = [self._add(p, off, payload, now_ns, out) for p in candidates]
        if _ADDED in results:
            return
        if _DUPLICATE in results:
            self._count("duplicate")
            return
        if results:
            self._count("malformed")  # inside a frame, but off its datagram grid or cut short
            return
        if self._in_done(off) or off + self.window < self._high:
            self._count("late")
            return
        if off in self._orphans:
            self._count("duplicate")
            return
        self._orphans[off] = (bytes(payload), now_ns)
        cap = self.window // MAX_PAYLOAD
        if len(self._orphans) > cap:
            self._evict(out)
            excess = max(0, len(self._orphans) - cap)  # a flood of strays: the oldest go first
            for o in list(self._orphans)[:excess]:
                del self._orphans[o]
            self._count("orphan_dropped", excess)

    def _drop_partial(self, p: Partial, reason: DropReason, out: list[Result]) -> None:
        del self._open[p.key]
        ident = p.ident
        if p.buf is None or ident in self._fate:
            return  # condemned (reported at its header) or settled by another candidate
        if any(q.ident == ident for q in self._open.values()):
            return  # another candidate of this frame is still open
        if ident in self._corrupt:
            self._report_corrupt(ident, out)
            return
        self._settle(ident, str(reason))
        total = p.end - p.start
        out.append(
            FrameDrop(
                reason,
                p.header.frame_counter,
                f"{p.nbytes}/{total} bytes ({p.n_packets} of {len(p.seen)} datagrams)",
            )
        )

    def _report_corrupt(self, ident: Ident, out: list[Result]) -> None:
        _, _, detail, reason = self._corrupt[ident]
        self._settle(ident, str(reason))
        out.append(FrameDrop(reason, ident[0], detail))

    def _report_missing(self, counter: int, detail: str, out: list[Result]) -> None:
        self._missing[counter] = None
        while len(self._missing) > _RECENT:
            self._missing.popitem(last=False)
        out.append(FrameDrop(DropReason.MISSING, counter, detail))

    def _evict(self, out: list[Result], now_ns: int | None = None) -> None:
        horizon = self._high - self.window

        def stale(end: int, t_ns: int) -> bool:
            return end < horizon or (now_ns is not None and now_ns - t_ns > self.timeout_ns)

        for p in [p for p in self._open.values() if stale(p.end, p.last_ns)]:
            if p.key in self._open:
                self._drop_partial(p, DropReason.INCOMPLETE, out)
        old = [o for o, (data, t) in self._orphans.items() if stale(o + len(data), t)]
        for o in old:
            del self._orphans[o]
        self._count("orphan_dropped", len(old))
        for c in [c for c, (dl, t) in self._pending.items() if stale(dl, t)]:
            del self._pending[c]
            self._report_missing(c, "header never arrived", out)
        open_idents = {p.ident for p in self._open.values()}
        for ident in [i for i, (dl, t, *_) in self._corrupt.items() if stale(dl, t)]:
            if ident not in open_idents:
                self._report_corrupt(ident, out)

    def _reset(self, out: list[Result], why: str) -> None:
        for p in list(self._open.values()):
            if p.key in self._open:
                self._drop_partial(p, DropReason.STREAM_RESET, out)
        for c in list(self._pending):
            self._report_missing(c, "header never arrived (stream reset)", out)
        self._pending.clear()
        for ident in list(self._corrupt):
            self._report_corrupt(ident, out)
        self._count("orphan_dropped", len(self._orphans))
        self._orphans.clear()
        self._done.clear()
        self._missing.clear()
        self._last_counter = None
        self._high = 0
        if self.stats is not None:
            self.stats.record_event(f"stream resynchronised: {why}")
