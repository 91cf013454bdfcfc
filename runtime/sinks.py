"""Where the model's boxes go: JSON lines flushed per frame, and CAN object messages.

Both take a `Detections` (the frame's id and timing plus the boxes ``(K, 8)`` = score, x, y,
z, w, l, h, yaw from `runtime.runner`; ``(K, 10)``, then vx, vy over ground in m/s, from a
model with the velocity head: the manifest's columns). ``BoxesJsonl`` writes one line per
frame, each row the columns of the manifest::

    {"frame": 17, "t_ms": 1765731000123.456, "latency_ms": 41.2,
     "boxes": [[0.91, 23.1, -1.8, 0.8, 1.9, 4.5, 1.6, 0.02], ...]}

``frame`` is the radar's frame counter, ``t_ms`` the frame's sensor timestamp (ms since the
Unix epoch, radar clock), ``latency_ms`` the time from the frame's last datagram arriving
(ADC complete) to this line being written (taken just before the write and flush); rows
are in the model's order (descending score), only those with a score >= ``min_score``.
``CanObjectSink`` sends the same boxes as ``RADAR_OBJECT_HEADER`` + two ``RADAR_OBJECT``
pages per box, three with velocity (``hwconfig.can_objects``, from ``radar.dbc``).
"""

from __future__ import annotations

import json
import logging
import math
import time
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

import can
import numpy as np
import numpy.typing as npt

from deeperradar.hwconfig.can_codec import COUNTER_MODULO, RollingCounter
from deeperradar.hwconfig.can_objects import encode_objects
from deeperradar.hwconfig.errors import CanError, ConfigError

from .can_bus import TrafficLog
from .reassembly import AssembledFrame

log = logging.getLogger(__name__)

MAX_CAN_OBJECTS = 255  # RADAR_OBJECT_HEADER.N_OBJECTS is one byte


@dataclass(frozen=True)
class Detections:
    """The model's answer for one frame (the processor's result that box sinks take)."""

    frame_counter: int
    timestamp_ns: int  # sensor clock, from the frame header
    complete_ns: int  # receiver clock (time.time_ns) of the frame's last datagram
    boxes: npt.NDArray[np.float32]  # (K, 8): score, x, y, z, w, l, h, yaw (K, 10: vx, vy)
    infer_s: float  # the ONNX Runtime call alone

    def latency_s(self, now_ns: int | None = None) -> float:
        """ADC complete -> ``now_ns`` (default: now)."""
        return ((time.time_ns() if now_ns is None else now_ns) - self.complete_ns) / 1e9

    def above(self, min_score: float) -> npt.NDArray[np.float32]:
        """Rows with a score >= ``min_score`` (all rows for 0)."""
        return self.boxes[self.boxes[:, 0] >= min_score]  # (M, 8)


def _check_min_score(min_score: float) -> None:
    if not (math.isfinite(min_score) and 0.0 <= min_score <= 1.0):
        raise ConfigError(f"min_score must be in [0, 1], got {min_score}")


class BoxesJsonl:
    """``--boxes-out FILE``: one JSON line per frame, flushed as it is written.

    An existing file is refused (a run never overwrites an earlier one's boxes).
    """

    def __init__(self, path: str | Path, min_score: float = 0.0) -> None:
        _check_min_score(min_score)
        self.path = Path(path)
        self.min_score = min_score
        try:
            self._file: IO[str] = self.path.open("x", encoding="utf-8")
        except FileExistsError as err:
            raise ConfigError(f"{self.path} exists; write the boxes to a new file") from err
        except OSError as err:
            raise ConfigError(f"cannot write boxes to {self.path}: {err}") from err
        self.frames = 0

    def write(self, frame: AssembledFrame, result: object) -> None:
        if not isinstance(result, Detections):
            return
        rows = result.above(self.min_score)
        boxes = [[round(float(v), 5) for v in row] for row in rows]
        latency_ms = result.latency_s() * 1e3
        line = {
            "frame": result.frame_counter,
            "t_ms": result.timestamp_ns / 1e6,
            "latency_ms": round(latency_ms, 3),
            "boxes": boxes,
        }
        try:
            self._file.write(json.dumps(line, allow_nan=False) + "\n")
            self._file.flush()
        except (OSError, ValueError) as err:
            raise ConfigError(f"cannot write boxes to {self.path}: {err}") from err
        self.frames += 1

    def close(self, summary: Mapping[str, Any] | None = None) -> None:
        self._file.close()
        if self.frames == 0:
            # A run that wrote no frame (refused by the radar, stopped early) leaves no empty
            # file behind to block its rerun; the file was this run's own (opened "x").
            self.path.unlink(missing_ok=True)


def read_boxes(path: str | Path) -> list[dict[str, Any]]:
    """Every line of a ``--boxes-out`` file, parsed (for tests and tools)."""
    with Path(path).open(encoding="utf-8") as f:
        return [json.loads(line) for line in f]


class CanObjectSink:
    """``--can-objects``: the boxes of each frame as CAN object messages on the bus.

    A box the DBC cannot carry (a centre or size outside its signal ranges) is left out of
    the CAN list and counted in ``unsendable``; the JSON lines still hold it.
    """

    def __init__(
        self,
        bus: can.BusABC,
        min_score: float = 0.0,
        traffic_log: TrafficLog | None = None,
        max_objects: int = MAX_CAN_OBJECTS,
    ) -> None:
        _check_min_score(min_score)
        if not 1 <= max_objects <= MAX_CAN_OBJECTS:
            raise ConfigError(f"max_objects must be in 1..{MAX_CAN_OBJECTS}, got {max_objects}")
        self.bus = bus
        self.min_score = min_score
        self.traffic_log = traffic_log
        self.max_objects = max_objects
        self._counter = 0  # next 4-bit rolling counter value
        self.frames_sent = 0
        self.messages_sent = 0
        self.unsendable = 0

    def encode(self, det: Detections) -> list[tuple[int, bytes]]:
        """CAN frames (id, data) for one frame's boxes; pure apart from the rolling counter."""
        rows = det.above(self.min_score)[: self.max_objects]  # (M, 8)
        try:
            frames = self._encode(det, rows)
        except CanError:  # rare: find the boxes that do not fit, send the others
            fits = np.asarray([_fits(row) for row in rows], dtype=bool)
            self.unsendable += int((~fits).sum())
            frames = self._encode(det, rows[fits])
        # The rolling counter moves only for frames actually built, so a refused list
        # leaves no gap that a receiver would read as lost frames.
        self._counter = (self._counter + len(frames)) % COUNTER_MODULO
        return frames

    def _encode(self, det: Detections, rows: npt.NDArray[np.float32]) -> list[tuple[int, bytes]]:
        counters = RollingCounter(self._counter)
        return encode_objects(
            det.frame_counter,
            rows[:, 1:8],
            rows[:, 0],
            counters,
            det.latency_s() * 1e3,
            velocity_of(rows),
        )

    def write(self, frame: AssembledFrame, result: object) -> None:
        if not isinstance(result, Detections):
            return
        for arbitration_id, data in self.encode(result):
            msg = can.Message(arbitration_id=arbitration_id, data=data, is_extended_id=False)
            try:
                self.bus.send(msg)
            except can.CanError as err:
                raise CanError(f"cannot send object frame 0x{arbitration_id:03X}: {err}") from err
            if self.traffic_log is not None:
                self.traffic_log.sent(msg)
            self.messages_sent += 1
        self.frames_sent += 1

    def close(self, summary: Mapping[str, Any] | None = None) -> None:
        if self.unsendable:
            log.warning("%d box(es) outside the DBC's ranges were not sent on CAN", self.unsendable)


def _fits(row: npt.NDArray[np.float32]) -> bool:
    """Whether one box row encodes within the DBC's signal ranges."""
    try:
        rows = row[None]  # (1, 8 or 10)
        encode_objects(0, rows[:, 1:8], rows[:, 0], RollingCounter(), 0.0, velocity_of(rows))
    except CanError:
        return False
    return True


def velocity_of(rows: npt.NDArray[np.float32]) -> npt.NDArray[np.float32] | None:
    """The (vx, vy) columns (M, 2) of box rows with velocity (10 columns), else None."""
    return rows[:, 8:10] if rows.shape[1] >= 10 else None
