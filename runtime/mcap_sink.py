"""Runs you can look at: ``--mcap FILE`` and ``--foxglove [PORT]`` with Foxglove's schemas.

Needs the ``[viz]`` extra (foxglove-sdk); the lean vehicle runtime never imports this module
unless one of those flags is given. `FoxgloveSink` is a pipeline sink that publishes, on a
private foxglove ``Context`` that an MCAP writer and/or the live WebSocket server
(``runtime.foxglove_live``) listen to:

- ``/radar/boxes`` (``foxglove.SceneUpdate``): the frame's boxes scoring at least
  ``min_score`` (what ``--boxes-out`` writes) as cubes in frame ``radar`` (x forward, y left,
  z up), the score in each entity's metadata (and ``vx``, ``vy`` in m/s, over ground, for
  a model with the velocity head);
- ``/radar/ra_map`` (``foxglove.RawImage``, rgb8): the RA map (``runtime.dsp``), far range
  on top, +azimuth on the left;
- ``/camera/image`` (``foxglove.CompressedImage``, png): the camera frame the model saw
  (sidecar), and, when the sidecar carries the calibration, ``/camera/calibration``
  (``foxglove.CameraCalibration``) with each frame;
- ``/tf`` (``foxglove.FrameTransforms``): ``vehicle`` -> ``radar`` (the radar is the vehicle's
  reference) and ``radar`` -> ``camera`` (the camera's optical frame) from the calibration;
- ``/can/frames`` (JSON): every CAN frame the radar link sent or received (id, data, tx/rx)
  and what radar.dbc reads in it (message, counter, signals, enum names; or why it refused
  it: ``runtime.can_decode``), each once (a bus that hands our own frames back,
  udp_multicast, does not log them twice);
- ``/runtime/stats`` (JSON, ``deeperradar.LinkStats``): the link statistics after each
  frame, the run's summary at the end.

Frame messages carry the frame's sensor time (header timestamp, ns since the epoch) as
both their message time and log time, so a recording plays back on the radar's clock; CAN
frames carry the time they crossed the bus. Log times never go back on a topic (a radar
that reboots restarts its clock; the summary is logged after the last frame). The MCAP
file's ``deeperradar`` metadata names the profile, the Rx, the stack and the export's sha256.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections import deque
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import can
import foxglove
import numpy as np
import numpy.typing as npt
from foxglove.channels import (
    CameraCalibrationChannel,
    CompressedImageChannel,
    FrameTransformsChannel,
    RawImageChannel,
    SceneUpdateChannel,
)
from foxglove.messages import (
    CameraCalibration,
    Color,
    CompressedImage,
    CubePrimitive,
    FrameTransform,
    FrameTransforms,
    KeyValuePair,
    Pose,
    Quaternion,
    RawImage,
    SceneEntity,
    SceneEntityDeletion,
    SceneEntityDeletionType,
    SceneUpdate,
    Timestamp,
    Vector3,
)
from foxglove.websocket import WebSocketServer

from deeperradar.hwconfig.adc import to_complex
from deeperradar.hwconfig.errors import ConfigError
from deeperradar.hwconfig.profile import Profile

from .can_bus import TrafficLog
from .can_decode import decode_signals
from .dsp import range_azimuth
from .png import encode_png, ra_image
from .reassembly import AssembledFrame
from .sensor_replay import SensorReplay
from .sinks import Detections
from .stats import LinkStats

log = logging.getLogger(__name__)

BOXES_TOPIC = "/radar/boxes"
RA_TOPIC = "/radar/ra_map"
CAMERA_TOPIC = "/camera/image"
CALIBRATION_TOPIC = "/camera/calibration"
TF_TOPIC = "/tf"
CAN_TOPIC = "/can/frames"
STATS_TOPIC = "/runtime/stats"
RADAR_FRAME = "radar"
CAMERA_FRAME = "camera"
VEHICLE_FRAME = "vehicle"
# radar (x forward, y left, z up) -> camera optical frame (x right, y down, z forward)
OPTICAL_ROTATION = Quaternion(x=-0.5, y=0.5, z=-0.5, w=0.5)

_CAN_SCHEMA: dict[str, Any] = {
    "type": "object",
    "title": "deeperradar.CanFrame",
    "properties": {
        "t_ns": {"type": "integer"},
        "id": {"type": "integer"},
        "data": {"type": "string", "description": "payload bytes, hex"},
        "direction": {"type": "string", "enum": ["tx", "rx"]},
        "name": {"type": ["string", "null"], "description": "radar.dbc message; null: refused"},
        "counter": {"type": ["integer", "null"], "description": "rolling counter"},
        "signals": {
            "type": "object",
            "additionalProperties": {"type": "number"},
            "description": "physical signal values (runtime.can_decode)",
        },
        "choices": {
            "type": "object",
            "additionalProperties": {"type": "string"},
            "description": "enumerated signals by their DBC name",
        },
        "error": {"type": ["string", "null"], "description": "why radar.dbc refused the frame"},
    },
}
_MS = {"type": ["number", "null"], "description": "milliseconds"}
_COUNTS = {"type": "object", "additionalProperties": {"type": "integer"}}
_STATS_SCHEMA: dict[str, Any] = {
    "type": "object",
    "title": "deeperradar.LinkStats",
    "description": "runtime.stats.LinkStats.as_dict() after a frame, or the run's summary",
    "properties": {
        "frame": {"type": "integer", "description": "the radar's frame counter"},
        "frames_delivered": {"type": "integer"},
        "frames_processed": {"type": "integer"},
        "frames_dropped": {"type": "integer"},
        "drops": {**_COUNTS, "description": "dropped frames by reason"},
        "packets": {**_COUNTS, "description": "datagrams by kind"},
        "radar_to_dequeue_p50_ms": {**_MS, "description": "radar timestamp -> dequeued, p50"},
        "radar_to_dequeue_p99_ms": {**_MS, "description": "radar timestamp -> dequeued, p99"},
        "fps": {"type": ["number", "null"], "description": "delivered frames per second"},
        "elapsed_s": {"type": "number"},
        "events": {"type": "array", "items": {"type": "string"}},
        "can_rejected": {**_COUNTS, "description": "received CAN frames refused, by reason"},
        "summary": {"type": "object", "description": "the run's summary (last message)"},
    },
}


def _stamp(ns: int) -> Timestamp:
    return Timestamp(sec=ns // 1_000_000_000, nsec=ns % 1_000_000_000)


def _rgb(image: npt.NDArray[np.uint8], stamp_ns: int, frame_id: str) -> RawImage:
    h, w = image.shape[:2]
    data = np.ascontiguousarray(image, dtype=np.uint8).tobytes()
    return RawImage(
        timestamp=_stamp(stamp_ns), frame_id=frame_id, width=w, height=h, encoding="rgb8",
        step=3 * w, data=data,
    )  # fmt: skip


def scene_update(boxes: npt.NDArray[np.float32], stamp_ns: int) -> SceneUpdate:
    """One frame's boxes ``(K, 8)`` score, x, y, z, w, l, h, yaw as a SceneUpdate; boxes
    ``(K, 10)`` put their vx, vy (m/s) beside the score in each entity's metadata.

    The update first deletes every earlier entity, so a viewer shows only this frame's boxes.
    """
    stamp = _stamp(stamp_ns)
    entities = []
    rows = boxes.astype(np.float64)
    for k, (score, x, y, z, w, length, h, yaw) in enumerate(rows[:, :8]):
        red = float(min(max(score, 0.0), 1.0))
        cube = CubePrimitive(
            pose=Pose(
                position=Vector3(x=x, y=y, z=z),
                orientation=Quaternion(x=0.0, y=0.0, z=math.sin(yaw / 2), w=math.cos(yaw / 2)),
            ),
            size=Vector3(x=length, y=w, z=h),  # l along the heading, w across, h up
            color=Color(r=red, g=0.2, b=1.0 - red, a=0.6),
        )
        entities.append(
            SceneEntity(
                timestamp=stamp,
                frame_id=RADAR_FRAME,
                id=f"box{k}",
                cubes=[cube],
                metadata=[KeyValuePair(key="score", value=f"{score:.4f}")]
                + [
                    KeyValuePair(key=key, value=f"{rows[k, col]:.3f}")
                    for col, key in ((8, "vx"), (9, "vy"))
                    if rows.shape[1] > col
                ],
            )
        )
    deletion = SceneEntityDeletion(timestamp=stamp, type=SceneEntityDeletionType.All)
    return SceneUpdate(deletions=[deletion], entities=entities)


class _Monotonic:
    """Log times that never go back on one topic (the last one again rather than earlier)."""

    def __init__(self) -> None:
        self.last = 0

    def __call__(self, t_ns: int) -> int:
        self.last = max(self.last, int(t_ns))
        return self.last


class _CanTap(TrafficLog):
    """The radar link's traffic log seat: every CAN frame to ``/can/frames`` once (and on to
    the ``--can-log`` file when there is one)."""

    def __init__(
        self, channel: foxglove.Channel, inner: TrafficLog | None, own_echo: bool = False
    ) -> None:
        # No file of its own: TrafficLog's constructor (which opens one) is not called.
        self.path = Path("-") if inner is None else inner.path
        self.frames = 0
        self.own_echo = own_echo
        self._echoes: deque[tuple[int, bytes]] = deque(maxlen=256)  # sent, not yet back
        self._lock = threading.Lock()
        self._channel = channel
        self._inner = inner
        self._clock = _Monotonic()

    def sent(self, msg: can.Message) -> None:
        if self.own_echo:
            with self._lock:
                self._echoes.append((msg.arbitration_id, bytes(msg.data)))
        self._publish(msg, "tx")
        if self._inner is not None:
            self._inner.sent(msg)

    def received(self, msg: can.Message) -> None:
        if self._inner is not None:
            self._inner.received(msg)  # it drops our own echo by itself
        if self.own_echo:
            frame = (msg.arbitration_id, bytes(msg.data))
            with self._lock:
                if frame in self._echoes:
                    self._echoes.remove(frame)  # our own frame, back once: logged as sent
                    return
        self._publish(msg, "rx")

    def _publish(self, msg: can.Message, direction: str) -> None:
        t_ns = self._clock(int((msg.timestamp or time.time()) * 1e9))
        doc = {
            "t_ns": t_ns,
            "id": msg.arbitration_id,
            "data": bytes(msg.data).hex(),
            "direction": direction,
            **decode_signals(msg.arbitration_id, bytes(msg.data)),
        }
        self._channel.log(doc, log_time=t_ns)
        self.frames += 1

    def close(self) -> None:
        if self._inner is not None:
            self._inner.close()


class FoxgloveSink:
    """Sink: boxes, RA map, camera and stats of each frame onto Foxglove channels; an MCAP
    file (``mcap``) and/or a live WebSocket server (``live_port``) receive them."""

    def __init__(
        self,
        profile: Profile,
        *,
        mcap: Path | None = None,
        live_port: int | None = None,
        live_host: str = "127.0.0.1",
        sensors: SensorReplay | None = None,
        stats: LinkStats | None = None,
        ra_map: bool = True,
        min_score: float = 0.0,
        metadata: Mapping[str, str] | None = None,
    ) -> None:
        if mcap is None and live_port is None:
            raise ConfigError("FoxgloveSink needs an MCAP file or a live port")
        self.profile = profile
        self.sensors = sensors
        self.stats = stats
        self.ra_map = ra_map
        self.min_score = min_score
        self.frames = 0
        self._clocks: dict[str, _Monotonic] = {}
        self.context = foxglove.Context()
        self._writer: foxglove.mcap.MCAPWriter | None = None
        self._server: WebSocketServer | None = None
        if mcap is not None:
            if mcap.exists():
                raise ConfigError(f"--mcap {mcap} exists; record the run into a new file")
            try:
                self._writer = foxglove.open_mcap(mcap, context=self.context)
            except (OSError, RuntimeError, ValueError) as err:
                raise ConfigError(f"cannot write --mcap {mcap}: {err}") from err
            if metadata:
                self._writer.write_metadata("deeperradar", dict(metadata))
        self.mcap = mcap
        self._boxes = SceneUpdateChannel(BOXES_TOPIC, context=self.context)
        self._ra = RawImageChannel(RA_TOPIC, context=self.context)
        self._camera = CompressedImageChannel(CAMERA_TOPIC, context=self.context)
        self._calibration = CameraCalibrationChannel(CALIBRATION_TOPIC, context=self.context)
        self._tf = FrameTransformsChannel(TF_TOPIC, context=self.context)
        self._can = foxglove.Channel(CAN_TOPIC, schema=_CAN_SCHEMA, context=self.context)
        self._stats = foxglove.Channel(STATS_TOPIC, schema=_STATS_SCHEMA, context=self.context)
        if live_port is not None:
            from .foxglove_live import start_live

            try:
                self._server = start_live(self.context, live_port, live_host)
            except ConfigError:
                self._close_writer()
                raise

    @property
    def live_port(self) -> int | None:
        """The port the live server listens on (the one picked when 0 was asked)."""
        return None if self._server is None else self._server.port

    def can_tap(self, inner: TrafficLog | None, own_echo: bool = False) -> TrafficLog:
        """A traffic log for the radar link that also publishes every CAN frame once
        (``own_echo``: the bus hands our own frames back, as TrafficLog's)."""
        return _CanTap(self._can, inner, own_echo)

    def _at(self, topic: str, t_ns: int) -> int:
        return self._clocks.setdefault(topic, _Monotonic())(t_ns)

    def write(self, frame: AssembledFrame, result: object) -> None:
        stamp = frame.header.timestamp_ns  # the frame time: sensor clock, ns since the epoch
        self._tf.log(self._transforms(stamp), log_time=self._at(TF_TOPIC, stamp))
        if isinstance(result, Detections):
            update = scene_update(result.above(self.min_score), stamp)
            self._boxes.log(update, log_time=self._at(BOXES_TOPIC, stamp))
        if self.ra_map:
            adc = to_complex(frame.iq(self.profile))  # (n_chirp, n_sample, n_r)
            ra = range_azimuth(adc, self.profile, list(frame.rx), tx=frame.tx)  # (A, R)
            image = _rgb(ra_image(ra, min_px=1), stamp, RADAR_FRAME)
            self._ra.log(image, log_time=self._at(RA_TOPIC, stamp))
        if self.sensors is not None and self.sensors.has("image"):
            rgb = np.asarray(self.sensors.for_frame(frame.frame_counter)["image"], np.uint8)
            png = CompressedImage(
                timestamp=_stamp(stamp), frame_id=CAMERA_FRAME, data=encode_png(rgb), format="png"
            )
            self._camera.log(png, log_time=self._at(CAMERA_TOPIC, stamp))
            calibration = self._calibration_msg(stamp)
            if calibration is not None:
                self._calibration.log(calibration, log_time=self._at(CALIBRATION_TOPIC, stamp))
        if self.stats is not None:
            doc = {"frame": frame.frame_counter, **self.stats.as_dict()}
            self._stats.log(doc, log_time=self._at(STATS_TOPIC, stamp))
        self.frames += 1

    def _camera_info(self) -> dict[str, Any] | None:
        return None if self.sensors is None else self.sensors.camera

    def _transforms(self, stamp_ns: int) -> FrameTransforms:
        """vehicle -> radar (identity: the radar frame is the reference) and, with a
        calibration, radar -> camera (its optical frame, at its mounting position)."""
        t = _stamp(stamp_ns)
        identity = Quaternion(x=0.0, y=0.0, z=0.0, w=1.0)
        tfs = [
            FrameTransform(
                timestamp=t, parent_frame_id=VEHICLE_FRAME, child_frame_id=RADAR_FRAME,
                translation=Vector3(x=0.0, y=0.0, z=0.0), rotation=identity,
            )
        ]  # fmt: skip
        cam = self._camera_info()
        if cam is not None:
            x, y, z = cam["position_m"]
            tfs.append(
                FrameTransform(
                    timestamp=t, parent_frame_id=RADAR_FRAME, child_frame_id=CAMERA_FRAME,
                    translation=Vector3(x=x, y=y, z=z), rotation=OPTICAL_ROTATION,
                )
            )  # fmt: skip
        return FrameTransforms(transforms=tfs)

    def _calibration_msg(self, stamp_ns: int) -> CameraCalibration | None:
        cam = self._camera_info()
        if cam is None:
            return None
        fx, fy, cx, cy = (float(cam[k]) for k in ("fx", "fy", "cx", "cy"))
        return CameraCalibration(
            timestamp=_stamp(stamp_ns), frame_id=CAMERA_FRAME, width=int(cam["width"]),
            height=int(cam["height"]), distortion_model="plumb_bob", D=[0.0] * 5,
            K=[fx, 0.0, cx, 0.0, fy, cy, 0.0, 0.0, 1.0],
            R=[1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
            P=[fx, 0.0, cx, 0.0, 0.0, fy, cy, 0.0, 0.0, 0.0, 1.0, 0.0],
        )  # fmt: skip

    def close(self, summary: Mapping[str, Any]) -> None:
        """Log the run's summary, then finish the MCAP file and stop the live server."""
        at = self._at(STATS_TOPIC, time.time_ns())
        self._stats.log({"summary": dict(summary)}, log_time=at)
        if self._server is not None:
            self._server.stop()
        self._close_writer()

    def _close_writer(self) -> None:
        if self._writer is not None:
            try:
                self._writer.close()
            except (OSError, RuntimeError) as err:
                raise ConfigError(f"cannot finish --mcap {self.mcap}: {err}") from err
            self._writer = None
