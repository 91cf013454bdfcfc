"""The runtime's consume loop: frame queue -> one processor -> sinks, with a stream watchdog.

The seam where computation plugs in::

    FrameQueue --AssembledFrame--> processor(frame) -> result --> sink.write(frame, result)
                                                                  ...for every sink

The *processor* is the per-frame computation (bring-up: ``runtime.bringup.RaMaps``, the RA
map; with a model: the ONNX runner's boxes). *Sinks* take the frame and that result and
put it somewhere (``BringupWriter``: npz + PNG; ``RecordSink``: a replay directory;
``runtime.sinks``: boxes as JSON lines and CAN objects; ``runtime.mcap_sink``: an MCAP
recording); ``close(summary)`` is called once at the end of a run with the run's
summary, on every exit path.

``consume`` counts deliveries (latency = sensor timestamp to dequeue), calls the radar
link's ``check()`` regularly so a rebooted radar is re-configured while the stream runs,
feeds ``StreamWatchdog`` and stops after a frame count, a duration or ``stop()``.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any, Protocol

from deeperradar.hwconfig.channels import ChannelConfig
from deeperradar.hwconfig.emu.adc_sources import ReplayWriter
from deeperradar.hwconfig.errors import ConfigError, StreamError
from deeperradar.hwconfig.profile import Profile

from .frame_queue import FrameQueue
from .reassembly import AssembledFrame
from .stats import DropReason, LinkStats

log = logging.getLogger(__name__)

Processor = Callable[[AssembledFrame], object]


class Sink(Protocol):
    """Where a processed frame goes; ``close`` gets the run's summary (JSON-ready)."""

    def write(self, frame: AssembledFrame, result: object) -> None: ...

    def close(self, summary: Mapping[str, Any]) -> None: ...


class StreamWatchdog:
    """Notices a stream that stops delivering frames; pure (time and counts passed in).

    No delivered frame for ``stall_periods`` frame periods is a *stall*: an event when it
    begins and when it ends. A stall that ends needs no count of its own: the frames lost in
    it show as gaps in the frame counter (``missing``, ``incomplete``), and a radar that
    paused sent none. A stall still going on when the run ends leaves frames that nothing
    else can account for: the frame periods of the silence that no drop covers are counted
    as ``stalled`` (an estimate from the frame rate). A silence longer than ``budget_s``
    raises ``StreamError``.
    """

    def __init__(self, period_s: float, stall_periods: float, budget_s: float) -> None:
        if not (period_s > 0 and stall_periods > 0 and budget_s > 0):
            raise ConfigError(
                f"watchdog needs positive period, stall periods and budget, got "
                f"{period_s}, {stall_periods}, {budget_s}"
            )
        self.period_s = period_s
        self.limit_s = stall_periods * period_s
        self.budget_s = max(budget_s, self.limit_s)
        self.stalls = 0
        self._last_s: float | None = None
        self._delivered = 0
        self._accounted = 0  # delivered + dropped when the last frame was delivered
        self._stalled = False

    def start(self, now_s: float, accounted: int = 0) -> None:
        """The stream should flow from now on (the radar was started)."""
        self._last_s, self._accounted = now_s, accounted

    def observe(self, now_s: float, delivered: int, accounted: int) -> tuple[str | None, int]:
        """Feed the counters; returns (event text or None, frames to count as ``stalled``)."""
        if self._last_s is None:
            return None, 0
        if delivered != self._delivered:
            event = None
            if self._stalled:
                event = f"stream resumed after {now_s - self._last_s:.2f} s without a frame"
                self._stalled = False
            self._delivered, self._accounted, self._last_s = delivered, accounted, now_s
            return event, 0
        silence = now_s - self._last_s
        if self._stalled and silence > self.budget_s:
            raise StreamError(
                f"no frame delivered for {silence:.1f} s (stall budget {self.budget_s:g} s); "
                f"{accounted - self._accounted} frame(s) dropped in that time"
            )
        if not self._stalled and silence >= self.limit_s:
            self._stalled = True
            self.stalls += 1
            return (
                f"stream stalled: no frame for {silence:.2f} s "
                f"({silence / self.period_s:.0f} frame periods)"
            ), 0
        return None, 0

    def finish(self, now_s: float, accounted: int) -> int:
        """End of run: frames to count as ``stalled`` for a stall still going on."""
        if not self._stalled or self._last_s is None:
            return 0
        self._stalled = False
        periods = int((now_s - self._last_s) / self.period_s)
        return max(0, periods - (accounted - self._accounted))


def consume(
    queue: FrameQueue[AssembledFrame],
    stats: LinkStats,
    process: Processor | None = None,
    sinks: Sequence[Sink] = (),
    *,
    check: Callable[[], object | None] | None = None,
    check_every_s: float = 0.05,
    max_frames: int | None = None,
    duration_s: float | None = None,
    stop: Callable[[], bool] | None = None,
    watchdog: StreamWatchdog | None = None,
) -> int:
    """Take frames off ``queue`` until ``max_frames`` delivered, ``duration_s`` passed or
    ``stop()`` says so; returns the frames delivered. ``check()`` (the radar link's) runs
    every ``check_every_s``; what it returns, when not None, is logged as a link event.
    ``StreamError`` from the watchdog, and any error of the processor or a sink, ends it."""
    t_start = time.monotonic()
    t_end = None if duration_s is None else t_start + duration_s
    next_check = t_start
    delivered = 0
    if watchdog is not None:
        watchdog.start(t_start, stats.accounted)
    try:
        while True:
            now = time.monotonic()
            if (max_frames is not None and delivered >= max_frames) or (
                t_end is not None and now >= t_end
            ):
                break
            if stop is not None and stop():
                break
            if check is not None and now >= next_check:
                event = check()
                next_check = time.monotonic() + check_every_s
                if event is not None:
                    log.warning("radar link event: %s", event)
                    stats.record_event(str(event))
            if watchdog is not None:
                _watch(watchdog, stats, now)
            wait = check_every_s if t_end is None else max(0.0, min(check_every_s, t_end - now))
            frame = queue.get(timeout=wait)
            if frame is None:
                continue
            stats.record_delivered((time.time_ns() - frame.header.timestamp_ns) / 1e9)
            delivered += 1
            if watchdog is not None:
                _watch(watchdog, stats, time.monotonic())
            result = None if process is None else process(frame)
            for sink in sinks:
                sink.write(frame, result)
            stats.record_processed()
    finally:
        if watchdog is not None:
            stalled = watchdog.finish(time.monotonic(), stats.accounted)
            if stalled:
                stats.record_drop(DropReason.STALLED, stalled)
    return delivered


def _watch(watchdog: StreamWatchdog, stats: LinkStats, now: float) -> None:
    event, stalled = watchdog.observe(now, stats.delivered, stats.accounted)
    if stalled:
        stats.record_drop(DropReason.STALLED, stalled)
    if event is not None:
        log.warning("%s", event)
        stats.record_event(event)


def drain_unconsumed(queue: FrameQueue[AssembledFrame], stats: LinkStats) -> int:
    """Count frames still queued at exit as dropped (``unconsumed``); returns how many."""
    left = queue.drain()
    if left:
        stats.record_drop(DropReason.UNCONSUMED, len(left))
    return len(left)


class RecordSink:
    """``--record``: delivered frames into a replay directory, radar time relative to the first."""

    def __init__(self, directory: Path, profile: Profile, config: ChannelConfig) -> None:
        self.writer = ReplayWriter(directory, profile, config.rx, config.tx)
        self._t0_ns: int | None = None

    def write(self, frame: AssembledFrame, result: object) -> None:
        stamp_ns = frame.header.timestamp_ns
        if self._t0_ns is None:
            self._t0_ns = stamp_ns
        self.writer.append(frame.adc_bytes, (stamp_ns - self._t0_ns) / 1e9)

    def close(self, summary: Mapping[str, Any]) -> None:
        self.writer.close()
