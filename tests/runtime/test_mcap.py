"""``deeperradar-run --mcap FILE`` / ``--foxglove``: a run recorded with Foxglove's schemas.

The recording is read back with the ``mcap`` reader and decoded with protobuf from the
schemas the file itself carries (not with the writer's classes): every frame of the boxes
file is there as a SceneUpdate with the same boxes, with its RA map, its camera image and
its stats, and the CAN configuration the link pushed is among the CAN frames.
"""

from __future__ import annotations

import json
import math
import socket
import struct
import subprocess
import sys
import uuid
import zlib
from collections import defaultdict
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np
import pytest
from export_fixture import IMAGE_SHAPE, write_fixture_export

from deeperradar.hwconfig import can_codec as cc
from deeperradar.hwconfig import load_profile
from deeperradar.hwconfig.emu.adc_sources import SimulatedSource, write_replay
from deeperradar.hwconfig.errors import ConfigError
from deeperradar.runtime.config import EmulateConfig, RuntimeConfig
from deeperradar.runtime.sensor_replay import SensorReplayWriter
from deeperradar.runtime.session import run
from deeperradar.runtime.sinks import read_boxes

pytest.importorskip("foxglove")
mcap_reader = pytest.importorskip("mcap.reader")
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory  # noqa: E402

MINI = load_profile("mini")
RX = (1, 6, 11)
ALL_TX = tuple(range(MINI.n_tx))
N_REPLAY = 3


def _replay(directory: Path) -> list[np.ndarray]:
    """A 3-frame replay with a camera sidecar; returns the images."""
    source = SimulatedSource(MINI, seed=5)
    write_replay(directory, MINI, [source.frame(i, RX, ALL_TX) for i in range(N_REPLAY)], rx=RX)
    rng = np.random.default_rng(1)
    images = [rng.integers(0, 256, IMAGE_SHAPE, dtype=np.uint8) for _ in range(N_REPLAY)]
    sidecar = SensorReplayWriter(directory)
    for image in images:
        sidecar.append({"image": image})
    sidecar.close()
    return images


def _read(path: Path) -> dict[str, list[tuple[int, Any]]]:
    """topic -> [(log_time, decoded message)], protobuf from the file's own schemas."""
    classes: dict[int, Any] = {}
    out: dict[str, list[tuple[int, Any]]] = defaultdict(list)
    with path.open("rb") as f:
        for schema, channel, message in mcap_reader.make_reader(f).iter_messages():
            if channel.message_encoding == "json":
                out[channel.topic].append((message.log_time, json.loads(message.data)))
                continue
            assert channel.message_encoding == "protobuf" and schema is not None
            if schema.id not in classes:
                pool = descriptor_pool.DescriptorPool()
                for fd in descriptor_pb2.FileDescriptorSet.FromString(schema.data).file:
                    pool.Add(fd)
                classes[schema.id] = message_factory.GetMessageClass(
                    pool.FindMessageTypeByName(schema.name)
                )
            decoded = classes[schema.id].FromString(message.data)
            out[channel.topic].append((message.log_time, decoded))
    return out


def _stamp_ns(ts: Any) -> int:
    return int(ts.seconds) * 1_000_000_000 + int(ts.nanos)


def test_mcap_holds_every_frame_boxes_maps_camera_can_and_stats(tmp_path: Path) -> None:
    write_fixture_export(tmp_path / "export", MINI, RX, stack="R+C")
    images = _replay(tmp_path / "replay")
    mcap, boxes_out = tmp_path / "run.mcap", tmp_path / "boxes.jsonl"
    report = run(
        RuntimeConfig(
            export=tmp_path / "export",
            allow_unsigned=True,
            can_channel=uuid.uuid4().hex,
            udp_port=0,
            frames=5,
            boxes_out=boxes_out,
            emulate=EmulateConfig(replay=tmp_path / "replay"),
            mcap=mcap,
        )
    )
    assert report.error is None, report.error
    lines = read_boxes(boxes_out)
    topics = _read(mcap)
    assert len(lines) == report.stats.delivered >= 5

    # Boxes: one SceneUpdate per frame, at the frame's time, cubes = the JSON lines' boxes.
    updates = topics["/radar/boxes"]
    assert len(updates) == len(lines)
    for line, (log_time, update) in zip(lines, updates, strict=True):
        assert abs(log_time / 1e6 - line["t_ms"]) < 1e-3
        want = np.asarray(line["boxes"]).reshape(-1, 8)
        assert len(update.entities) == len(want) and len(update.deletions) == 1
        for entity, row in zip(update.entities, want, strict=True):
            assert entity.frame_id == "radar"
            assert abs(_stamp_ns(entity.timestamp) / 1e6 - line["t_ms"]) < 1e-3
            (cube,) = entity.cubes
            p, q, size = cube.pose.position, cube.pose.orientation, cube.size
            np.testing.assert_allclose([p.x, p.y, p.z], row[1:4], atol=1e-4)
            np.testing.assert_allclose([size.y, size.x, size.z], row[4:7], atol=1e-4)  # w, l, h
            np.testing.assert_allclose(2 * math.atan2(q.z, q.w), row[7], atol=1e-4)
            assert float(entity.metadata[0].value) == pytest.approx(row[0], abs=1e-4)

    # RA map and camera: one image per frame, the camera (PNG) byte-exact from the sidecar.
    ra = topics["/radar/ra_map"]
    assert len(ra) == len(lines)
    for _, img in ra:
        assert (img.encoding, img.width, img.height) == ("rgb8", 64, 128)  # (angles, ranges)
        assert len(img.data) == img.step * img.height
    camera = topics["/camera/image"]
    assert len(camera) == len(lines)
    for line, (_, img) in zip(lines, camera, strict=True):
        want = images[line["frame"] % N_REPLAY]
        assert img.format == "png" and img.frame_id == "camera"
        np.testing.assert_array_equal(_png_rgb(bytes(img.data)), want)
    # every topic's log times run forward; the transform tree comes with every frame
    for topic, messages in topics.items():
        times = [t for t, _ in messages]
        assert times == sorted(times), topic
    assert len(topics["/tf"]) == len(lines)
    (tf,) = topics["/tf"][0][1].transforms  # no calibration in this sidecar: vehicle -> radar
    assert (tf.parent_frame_id, tf.child_frame_id) == ("vehicle", "radar")
    meta = _metadata(mcap)["deeperradar"]
    manifest = json.loads((tmp_path / "export" / "manifest.json").read_text())
    assert meta["profile"] == "mini" and meta["rx"] == str(list(RX))
    assert meta["export_sha256"] == manifest["onnx"]["sha256"] and meta["stack"] == "R+C"

    # CAN: the configuration the link pushed; stats after each frame and the summary last.
    can_frames = [doc for _, doc in topics["/can/frames"]]
    pushed = [
        d["signals"]["RX_EN_MASK"]
        for d in can_frames
        if d["name"] == "RADAR_CFG_CHANNELS" and d["direction"] == "tx"
    ]
    assert pushed == [sum(1 << r for r in RX)]
    for d in can_frames:  # each frame decoded on the topic, as radar.dbc reads its bytes
        ours = cc.decode(d["id"], bytes.fromhex(d["data"]))
        assert (d["name"], d["counter"], d["signals"]) == (ours.name, ours.counter, ours.signals)
    assert any(d["choices"].get("STATE") for d in can_frames if d["name"] == "RADAR_STATUS")
    assert any(d["direction"] == "rx" for d in can_frames)  # acks and status from the radar
    stats = [doc for _, doc in topics["/runtime/stats"]]
    assert [s["frame"] for s in stats[:-1]] == [line["frame"] for line in lines]
    assert stats[-1]["summary"]["model"]["frames_inferred"] == len(lines)


def _png_rgb(data: bytes) -> np.ndarray:
    """An 8-bit RGB PNG with filter 0 on every row (what runtime.png writes) as (H, W, 3)."""
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    pos, idat, size = 8, b"", (0, 0)
    while pos < len(data):
        (n,) = struct.unpack(">I", data[pos : pos + 4])
        kind, body = data[pos + 4 : pos + 8], data[pos + 8 : pos + 8 + n]
        if kind == b"IHDR":
            size = struct.unpack(">II", body[:8])
            assert body[8:10] == bytes([8, 2])  # 8 bits, RGB
        elif kind == b"IDAT":
            idat += body
        pos += 12 + n
    w, h = size
    rows = np.frombuffer(zlib.decompress(idat), np.uint8).reshape(h, 1 + 3 * w)
    assert not rows[:, 0].any()
    return rows[:, 1:].reshape(h, w, 3)


def _metadata(path: Path) -> dict[str, dict[str, str]]:
    with path.open("rb") as f:
        return {m.name: dict(m.metadata) for m in mcap_reader.make_reader(f).iter_metadata()}


def test_the_recording_keeps_min_score_monotonic_times_tf_and_calibration(
    tmp_path: Path,
) -> None:
    """The sink alone: only boxes at or above --min-score; a frame whose radar clock went
    back (a reboot) still logs forward; the camera's calibration and its place in the tree."""
    from deeperradar.runtime.mcap_sink import FoxgloveSink
    from deeperradar.runtime.sensor_replay import SensorReplay
    from deeperradar.runtime.sinks import Detections

    camera = {"width": 4, "height": 2, "fx": 3.0, "fy": 3.5, "cx": 2.0, "cy": 1.0,
              "position_m": [0.5, 0.0, 0.45]}  # fmt: skip
    sidecar = SensorReplayWriter(tmp_path / "sensors", camera=camera)
    image = np.arange(24, dtype=np.uint8).reshape(2, 4, 3)
    sidecar.append({"image": image})
    sidecar.close()
    sink = FoxgloveSink(
        MINI, mcap=tmp_path / "r.mcap", sensors=SensorReplay(tmp_path / "sensors"),
        ra_map=False, min_score=0.5, metadata={"profile": "mini"},
    )  # fmt: skip
    boxes = np.array([[0.9, 10, 0, 0, 2, 4, 1.5, 0], [0.4, 20, 1, 0, 2, 4, 1.5, 0],
                      [0.6, 30, -1, 0, 2, 4, 1.5, 0]], np.float32)  # fmt: skip
    for counter, stamp in ((0, 2_000_000_000), (1, 1_000_000_000)):  # the clock goes back
        frame = SimpleNamespace(header=SimpleNamespace(timestamp_ns=stamp), frame_counter=counter)
        sink.write(frame, Detections(counter, stamp, stamp, boxes, 0.001))  # type: ignore[arg-type]
    sink.close({"frames": 2})
    topics = _read(tmp_path / "r.mcap")
    for _, update in topics["/radar/boxes"]:
        scores = [float(e.metadata[0].value) for e in update.entities]
        assert scores == pytest.approx([0.9, 0.6], abs=1e-4)  # 0.4 < --min-score is not drawn
    for topic, messages in topics.items():
        times = [t for t, _ in messages]
        assert times == sorted(times), topic
    assert [t for t, _ in topics["/radar/boxes"]] == [2_000_000_000, 2_000_000_000]
    _, calib = topics["/camera/calibration"][0]
    assert (calib.width, calib.height, calib.frame_id) == (4, 2, "camera")
    assert list(calib.K) == [3.0, 0.0, 2.0, 0.0, 3.5, 1.0, 0.0, 0.0, 1.0]
    tfs = {(t.parent_frame_id, t.child_frame_id): t for t in topics["/tf"][0][1].transforms}
    cam = tfs[("radar", "camera")]
    assert [cam.translation.x, cam.translation.y, cam.translation.z] == [0.5, 0.0, 0.45]
    q = cam.rotation  # the optical frame looks along the radar's x, its x to the radar's -y
    assert [q.x, q.y, q.z, q.w] == [-0.5, 0.5, -0.5, 0.5]
    np.testing.assert_array_equal(_png_rgb(bytes(topics["/camera/image"][0][1].data)), image)
    assert _metadata(tmp_path / "r.mcap") == {"deeperradar": {"profile": "mini"}}


def test_the_scene_carries_each_boxs_velocity(tmp_path: Path) -> None:
    """Boxes of a model with the velocity head: vx, vy (m/s) in each entity's metadata."""
    from deeperradar.runtime.mcap_sink import FoxgloveSink
    from deeperradar.runtime.sinks import Detections

    sink = FoxgloveSink(MINI, mcap=tmp_path / "v.mcap", ra_map=False)
    boxes = np.array([[0.9, 10, 0, 0, 2, 4, 1.5, 0, 12.345, -0.5],
                      [0.6, 30, -1, 0, 2, 4, 1.5, 0, -3.0, 0.25]], np.float32)  # fmt: skip
    frame = SimpleNamespace(header=SimpleNamespace(timestamp_ns=1_000), frame_counter=0)
    sink.write(frame, Detections(0, 1_000, 1_000, boxes, 0.001))  # type: ignore[arg-type]
    sink.close({"frames": 1})
    ((_, update),) = _read(tmp_path / "v.mcap")["/radar/boxes"]
    meta = [{kv.key: float(kv.value) for kv in e.metadata} for e in update.entities]
    # written with 3 decimals: half a millimetre per second
    assert [m["vx"] for m in meta] == pytest.approx(boxes[:, 8], abs=5e-4)
    assert [m["vy"] for m in meta] == pytest.approx(boxes[:, 9], abs=5e-4)
    assert [m["score"] for m in meta] == pytest.approx(boxes[:, 0], abs=1e-4)


def test_mcap_refuses_an_existing_file(tmp_path: Path) -> None:
    existing = tmp_path / "run.mcap"
    existing.write_bytes(b"keep me")
    report = run(RuntimeConfig(can_channel=uuid.uuid4().hex, udp_port=0, frames=1, mcap=existing))
    assert isinstance(report.error, ConfigError) and "exists" in str(report.error)
    assert existing.read_bytes() == b"keep me"


def test_foxglove_live_busy_port_is_a_clear_error(tmp_path: Path) -> None:
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        port = busy.getsockname()[1]
        out = subprocess.run(
            [sys.executable, "-m", "deeperradar.runtime.cli", "--emulate", "--can-channel",
             uuid.uuid4().hex, "--udp-port", "0", "--frames", "1", "--foxglove", str(port)],
            capture_output=True, text=True, timeout=60,
        )  # fmt: skip
    assert out.returncode == 2
    err = out.stderr.strip().splitlines()
    assert len(err) == 1 and f"cannot serve Foxglove on 127.0.0.1:{port}" in err[0], out.stderr
    assert "Traceback" not in out.stderr


def test_foxglove_live_serves_a_run(tmp_path: Path) -> None:
    lines: list[str] = []
    report = run(
        RuntimeConfig(
            can_channel=uuid.uuid4().hex,
            udp_port=0,
            frames=3,
            foxglove_port=0,
            emulate=EmulateConfig(),
        ),
        announce=lines.append,
    )
    assert report.error is None, report.error
    (live,) = [ln for ln in lines if ln.startswith("foxglove: live on ws://127.0.0.1:")]
    assert int(live.rsplit(":", 1)[1]) > 0


def test_lean_runtime_does_not_import_foxglove() -> None:
    code = (
        "import sys; import deeperradar.runtime.cli, deeperradar.runtime.session; "
        "assert 'foxglove' not in sys.modules and 'mcap' not in sys.modules, 'imported'"
    )
    subprocess.run([sys.executable, "-c", code], check=True, timeout=60)


def test_the_shipped_layout_names_topics_the_recording_has() -> None:
    from deeperradar.runtime import mcap_sink

    layout = json.loads((Path(__file__).resolve().parents[2] / "docs" / "foxglove_layout.json")
                        .read_text())  # fmt: skip
    published = {
        mcap_sink.BOXES_TOPIC, mcap_sink.RA_TOPIC, mcap_sink.CAMERA_TOPIC, mcap_sink.TF_TOPIC,
        mcap_sink.CALIBRATION_TOPIC, mcap_sink.CAN_TOPIC, mcap_sink.STATS_TOPIC,
    }  # fmt: skip
    text = json.dumps(layout["configById"])
    named = {t for t in published if f'"{t}' in text}
    assert named == published  # every topic has a panel
    for panel in layout["configById"].values():
        for topic in panel.get("topics", {}):
            assert topic in published
        image = panel.get("imageMode", {})
        for key in ("imageTopic", "calibrationTopic"):
            assert image.get(key, mcap_sink.CAMERA_TOPIC) in published
    stats_fields = set(mcap_sink._STATS_SCHEMA["properties"])
    for path in layout["configById"]["Plot!fps"]["paths"]:
        assert path["value"].split(".", 1)[1] in stats_fields


def test_the_stats_schema_describes_every_field_the_stats_have() -> None:
    from deeperradar.runtime import mcap_sink
    from deeperradar.runtime.stats import LinkStats

    fields = {"frame", *LinkStats().as_dict()}
    assert fields <= set(mcap_sink._STATS_SCHEMA["properties"])
