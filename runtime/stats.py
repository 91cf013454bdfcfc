"""Frame accounting for the runtime: every frame delivered, or dropped with a reason.

``LinkStats`` is shared by the receive thread and the consumer (thread-safe). It counts
frames by outcome, datagrams by kind, and keeps a bounded window of per-frame latencies
for p50/p99; ``as_dict()`` is the JSON form and ``table()`` the printable one.
"""

from __future__ import annotations

import threading
import time
from collections import deque
from enum import StrEnum
from typing import Any

import numpy as np


class DropReason(StrEnum):
    """Why a frame never reached the consumer."""

    INCOMPLETE = "incomplete"  # some of its bytes never arrived (header seen)
    MISSING = "missing"  # not one datagram of its header arrived (frame counter gap)
    WRONG_RX = "wrong_rx"  # Rx mask other than configured, or length disagrees with the mask
    WRONG_TX = "wrong_tx"  # header's Tx mask (the Tx that transmitted) other than configured
    WRONG_PROFILE = "wrong_profile"  # header names another profile
    QUEUE_OVERFLOW = "queue_overflow"  # consumer too slow: the oldest queued frame went
    NOT_CONFIGURED = "not_configured"  # arrived before the configuration was verified
    STREAM_RESET = "stream_reset"  # sender restarted its byte count mid-frame
    UNCONSUMED = "unconsumed"  # complete, but still queued when the run ended
    CORRUPT = "corrupt"  # every byte arrived, but the payload fails the header's CRC
    STALLED = "stalled"  # frame periods of a stall still going on at exit (estimated)
    UNAUTHENTICATED = "unauthenticated"  # ADC MAC configured: the frame's is missing or bad


# foreign_source: a datagram from another address than the configured radar's (never parsed)
PACKET_KINDS = ("received", "duplicate", "late", "orphan_dropped", "malformed", "foreign_source")


class LinkStats:
    """Thread-safe counters for one receive session (frames, datagrams, fps, and the time from
    the radar's frame timestamp to the frame's dequeue: the link's share, not "latency",
    which in this project means ADC complete -> boxes written, ``runtime.sinks``)."""

    def __init__(self, latency_window: int = 100_000) -> None:
        self._lock = threading.Lock()
        self.delivered = 0
        self.processed = 0
        self.drops: dict[DropReason, int] = {r: 0 for r in DropReason}
        self.packets: dict[str, int] = {k: 0 for k in PACKET_KINDS}
        self._latency_s: deque[float] = deque(maxlen=latency_window)
        self._first_ns: int | None = None
        self._last_ns: int | None = None
        self.started_ns = time.monotonic_ns()
        self.events: list[str] = []
        self.can_rejected: dict[str, int] = {}  # received CAN frames the radar link dropped

    # ----------------------------------------------------------------- record
    def record_delivered(self, latency_s: float | None = None, now_ns: int | None = None) -> None:
        """A complete, correct frame handed to the consumer (``latency_s``: radar clock to now)."""
        t = time.monotonic_ns() if now_ns is None else now_ns
        with self._lock:
            self.delivered += 1
            if latency_s is not None:
                self._latency_s.append(latency_s)
            if self._first_ns is None:
                self._first_ns = t
            self._last_ns = t

    def record_processed(self) -> None:
        """The consumer finished a delivered frame (e.g. RA map written)."""
        with self._lock:
            self.processed += 1

    def record_drop(self, reason: DropReason, count: int = 1) -> None:
        with self._lock:
            self.drops[reason] += count

    def record_packets(self, kind: str, count: int = 1) -> None:
        if kind not in self.packets:
            raise ValueError(f"unknown packet kind {kind!r}; expected one of {PACKET_KINDS}")
        with self._lock:
            self.packets[kind] += count

    def record_can_rejected(self, reason: str) -> None:
        """A CAN frame from the radar rejected by the link (bad CRC, stale counter, DLC...)."""
        with self._lock:
            self.can_rejected[reason] = self.can_rejected.get(reason, 0) + 1

    def record_event(self, text: str) -> None:
        """A link event worth reporting (re-push, stream restart)."""
        with self._lock:
            self.events.append(text)

    # ----------------------------------------------------------------- read
    @property
    def dropped(self) -> int:
        with self._lock:
            return sum(self.drops.values())

    @property
    def accounted(self) -> int:
        """Frames seen in any way: delivered + dropped."""
        with self._lock:
            return self.delivered + sum(self.drops.values())

    def radar_to_dequeue_percentiles(self) -> tuple[float | None, float | None]:
        """(p50, p99) radar timestamp -> dequeue in seconds over the window; None if no samples."""
        with self._lock:
            lat = np.fromiter(self._latency_s, dtype=np.float64)
        if lat.size == 0:
            return None, None
        p50, p99 = np.percentile(lat, [50.0, 99.0])
        return float(p50), float(p99)

    def fps(self) -> float | None:
        """Delivered frames per second between the first and the last delivery."""
        with self._lock:
            if self._first_ns is None or self._last_ns is None or self.delivered < 2:
                return None
            span = (self._last_ns - self._first_ns) / 1e9
            return (self.delivered - 1) / span if span > 0 else None

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready snapshot."""
        p50, p99 = self.radar_to_dequeue_percentiles()
        fps = self.fps()
        with self._lock:
            return {
                "frames_delivered": self.delivered,
                "frames_processed": self.processed,
                "frames_dropped": sum(self.drops.values()),
                "drops": {str(r): n for r, n in self.drops.items()},
                "packets": dict(self.packets),
                "radar_to_dequeue_p50_ms": None if p50 is None else p50 * 1e3,
                "radar_to_dequeue_p99_ms": None if p99 is None else p99 * 1e3,
                "fps": fps,
                "elapsed_s": (time.monotonic_ns() - self.started_ns) / 1e9,
                "events": list(self.events),
                "can_rejected": dict(self.can_rejected),
            }

    def table(self) -> str:
        """Human-readable summary (what ``deeperradar-run`` prints on exit)."""
        d = self.as_dict()

        def fmt(v: float | None, unit: str) -> str:
            return "-" if v is None else f"{v:.2f} {unit}"

        rows = [
            ("frames delivered", str(d["frames_delivered"])),
            ("frames processed", str(d["frames_processed"])),
            ("frames dropped", str(d["frames_dropped"])),
        ]
        rows += [(f"  dropped: {r}", str(n)) for r, n in d["drops"].items() if n]
        rows += [
            (f"datagrams {k}", str(n)) for k, n in d["packets"].items() if n or k == "received"
        ]
        rows += [
            ("radar -> dequeued p50", fmt(d["radar_to_dequeue_p50_ms"], "ms")),
            ("radar -> dequeued p99", fmt(d["radar_to_dequeue_p99_ms"], "ms")),
            ("frame rate", fmt(d["fps"], "fps")),
            ("elapsed", fmt(d["elapsed_s"], "s")),
        ]
        rows += [(f"CAN frames rejected: {r}", str(n)) for r, n in d["can_rejected"].items()]
        rows += [("event", e) for e in d["events"]]
        width = max(len(k) for k, _ in rows)
        return "\n".join(f"{k:<{width}}  {v}" for k, v in rows)
