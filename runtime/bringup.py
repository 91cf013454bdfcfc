"""Bring-up mode and the frame-consuming loop of ``deeperradar-run``.

Bring-up is what an integration engineer runs first on a new vehicle: no model, just the
radar link, with every received frame turned into a range-azimuth map by ``runtime.dsp``.
``BringupWriter`` writes, into one directory:

- ``ra_<seq>.npz`` per frame: ``ra`` float32 (n_angle, n_range) linear magnitude,
  ``frame_counter``, ``rx``, ``angles_rad``, ``range_m``, ``timestamp_ns`` (sensor clock);
- ``latest.png``: the newest map, log magnitude, range upwards, +azimuth on the left;
- ``bringup.json`` on close: profile, Rx, frames written, and the run's stats.

``consume`` is the loop between the frame queue and whatever processes a frame: it counts
deliveries (latency = sensor timestamp to dequeue), calls the radar link's ``check()``
regularly so a rebooted radar is re-configured while the stream runs, and stops after a
frame count or a duration.
"""

from __future__ import annotations

import json
import logging
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from deeperradar.hwconfig.adc import to_complex
from deeperradar.hwconfig.geometry import validate_rx
from deeperradar.hwconfig.profile import Profile

from .dsp import range_azimuth
from .frame_queue import FrameQueue
from .png import ra_image, write_png
from .reassembly import AssembledFrame
from .stats import DropReason, LinkStats

log = logging.getLogger(__name__)


class BringupWriter:
    """Computes and writes one RA map per frame, plus a PNG of the latest."""

    def __init__(
        self,
        out_dir: str | Path,
        profile: Profile,
        rx: tuple[int, ...] | list[int],
        method: str = "gap",
        png_every_s: float = 0.0,
    ) -> None:
        self.out_dir = Path(out_dir)
        self.out_dir.mkdir(parents=True, exist_ok=True)
        self.profile = profile
        self.rx = tuple(validate_rx(profile, rx))
        self.method = method
        self.png_every_s = png_every_s
        self.written = 0
        self.dsp_s: list[float] = []
        self._last_png = -float("inf")

    def write(self, frame: AssembledFrame) -> Path:
        """RA map of ``frame`` to ``ra_<seq>.npz`` (and ``latest.png``); returns the npz path."""
        t0 = time.perf_counter()
        adc = to_complex(frame.iq(self.profile))  # (n_chirp, n_sample, n_rx_active)
        ra = range_azimuth(adc, self.profile, list(frame.rx), method=self.method)
        self.dsp_s.append(time.perf_counter() - t0)
        path = self.out_dir / f"ra_{self.written:06d}.npz"
        np.savez(
            path,
            ra=ra,
            frame_counter=np.int64(frame.frame_counter),
            rx=np.asarray(frame.rx, np.int64),
            angles_rad=self.profile.angles,
            range_m=self.profile.range_bins,
            timestamp_ns=np.int64(frame.header.timestamp_ns),
        )
        now = time.monotonic()
        if now - self._last_png >= self.png_every_s:
            write_png(self.out_dir / "latest.png", ra_image(ra))
            self._last_png = now
        self.written += 1
        return path

    def close(self, stats: LinkStats | None = None, extra: dict[str, Any] | None = None) -> Path:
        """Write ``bringup.json`` and return its path."""
        summary: dict[str, Any] = {
            "profile": self.profile.name,
            "profile_hash": self.profile.hash,
            "rx": list(self.rx),
            "method": self.method,
            "frames_written": self.written,
            "dsp_ms_mean": float(np.mean(self.dsp_s)) * 1e3 if self.dsp_s else None,
        }
        if stats is not None:
            summary["stats"] = stats.as_dict()
        summary.update(extra or {})
        path = self.out_dir / "bringup.json"
        path.write_text(json.dumps(summary, indent=1) + "\n")
        return path


def consume(
    queue: FrameQueue[AssembledFrame],
    stats: LinkStats,
    process: Callable[[AssembledFrame], object] | None = None,
    *,
    check: Callable[[], object | None] | None = None,
    check_every_s: float = 0.05,
    max_frames: int | None = None,
    duration_s: float | None = None,
    stop: Callable[[], bool] | None = None,
) -> int:
    """Take frames off ``queue`` until ``max_frames`` delivered, ``duration_s`` passed or
    ``stop()`` says so; returns the frames delivered. ``check()`` (the radar link's) runs
    every ``check_every_s``; what it returns, when not None, is logged as a link event."""
    t_end = None if duration_s is None else time.monotonic() + duration_s
    next_check = time.monotonic()
    delivered = 0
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
        wait = check_every_s if t_end is None else max(0.0, min(check_every_s, t_end - now))
        frame = queue.get(timeout=wait)
        if frame is None:
            continue
        stats.record_delivered((time.time_ns() - frame.header.timestamp_ns) / 1e9)
        delivered += 1
        if process is not None:
            process(frame)
        stats.record_processed()
    return delivered


def drain_unconsumed(queue: FrameQueue[AssembledFrame], stats: LinkStats) -> int:
    """Count frames still queued at exit as dropped (``unconsumed``); returns how many."""
    left = queue.drain()
    if left:
        stats.record_drop(DropReason.UNCONSUMED, len(left))
    return len(left)
