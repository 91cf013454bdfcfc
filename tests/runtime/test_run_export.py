"""``deeperradar-run DIR``: an export directory run against the emulated radar, end to end.

The models here are the ``export_fixture`` graphs (known answers, real ONNX Runtime
sessions); the run with a real ``deeperradar-export`` model is in ``test_no_torch``.
"""

from __future__ import annotations

import subprocess
import sys
import uuid
from pathlib import Path

import numpy as np
import pytest
from emulated_radar import emulated_radar
from export_fixture import IMAGE_SHAPE, expected_boxes, write_fixture_export

from deeperradar.hwconfig import can_codec as cc
from deeperradar.hwconfig import load_profile
from deeperradar.hwconfig.adc import unpack_frame
from deeperradar.hwconfig.can_objects import decode_objects
from deeperradar.hwconfig.emu.adc_sources import SimulatedSource, write_replay
from deeperradar.hwconfig.emu.adc_stream import StreamFaults
from deeperradar.runtime.can_bus import read_log
from deeperradar.runtime.config import EmulateConfig, RuntimeConfig
from deeperradar.runtime.sensor_replay import SensorReplayWriter
from deeperradar.runtime.session import run
from deeperradar.runtime.sinks import read_boxes
from deeperradar.runtime.stats import DropReason

MINI = load_profile("mini")
RX = (0, 3, 7, 12)
ALL_TX = tuple(range(MINI.n_tx))


def wire(adc: bytes, n_r: int) -> np.ndarray:
    """Wire bytes as the graph's radar input (chirp, rx, sample, I/Q), via hwconfig.adc."""
    iq = unpack_frame(adc, MINI, n_r)  # (C, N, R, 2)
    return np.ascontiguousarray(iq.transpose(0, 2, 1, 3))


def _objects_by_frame(log: Path) -> dict[int, tuple[np.ndarray, np.ndarray]]:
    """The CAN object lists in a CAN log, by frame id."""
    ids = (cc.frame_id("RADAR_OBJECT_HEADER"), cc.frame_id("RADAR_OBJECT"))
    frames = [(m.arbitration_id, bytes(m.data)) for m in read_log(log) if m.arbitration_id in ids]
    heads = [i for i, (fid, _) in enumerate(frames) if fid == ids[0]] + [len(frames)]
    out = {}
    for a, b in zip(heads[:-1], heads[1:], strict=True):
        frame_id, boxes, scores = decode_objects(frames[a:b])
        out[frame_id] = (boxes, scores)
    return out


def test_export_runs_end_to_end(tmp_path: Path) -> None:
    manifest = write_fixture_export(tmp_path / "export", MINI, RX)
    boxes_out, can_log = tmp_path / "boxes.jsonl", tmp_path / "can.asc"
    config = RuntimeConfig(
        export=tmp_path / "export",
        allow_unsigned=True,
        can_channel=uuid.uuid4().hex,
        udp_port=0,
        frames=6,
        boxes_out=boxes_out,
        can_objects=True,
        min_score=0.3,
        can_log=can_log,
        emulate=EmulateConfig(seed=0),
    )
    report = run(config)
    assert report.error is None, report.error
    model = report.summary["model"]
    assert model["frames_inferred"] == report.stats.delivered >= 6
    assert model["frames_refused"] == {} and report.stats.dropped == 0
    assert 0 < model["infer_cpu_p50_ms"] <= model["infer_p99_ms"] + 1.0

    # Known answer per frame: the graph's radar sum over exactly the emulator's ADC bytes.
    lines = read_boxes(boxes_out)
    assert len(lines) == report.stats.delivered
    source = SimulatedSource(MINI, seed=0)
    for line in lines:
        want = expected_boxes(wire(source.frame(line["frame"], RX, ALL_TX), len(RX)))
        want = want[want[:, 0] >= 0.3]
        np.testing.assert_allclose(np.asarray(line["boxes"]).reshape(-1, 8), want, atol=2e-5)
        assert 0 < line["latency_ms"] < 5_000

    # The CAN log: exactly the manifest's Rx pushed, and each frame's boxes as objects.
    messages = read_log(can_log)
    pushed = [
        cc.decode(m.arbitration_id, bytes(m.data)).int("RX_EN_MASK")
        for m in messages
        if m.arbitration_id == cc.frame_id("RADAR_CFG_CHANNELS") and not m.is_rx
    ]
    assert pushed == [manifest.channels.rx_mask] == [sum(1 << r for r in RX)]
    objects = _objects_by_frame(can_log)
    for line in lines:
        boxes, scores = objects[line["frame"]]
        want = np.asarray(line["boxes"]).reshape(-1, 8)
        np.testing.assert_allclose(scores, np.clip(want[:, 0], 0, 1), atol=0.006)
        np.testing.assert_allclose(boxes[:, :3], want[:, 1:4], atol=0.011)


def test_wrong_rx_frames_dropped_with_a_reason(tmp_path: Path) -> None:
    """The radar sends two frames with another Rx set: dropped (wrong_rx), never inferred."""
    write_fixture_export(tmp_path / "export", MINI, RX)
    with emulated_radar(faults=StreamFaults(wrong_rx_frames=frozenset({2, 4}))) as radar:
        report = run(
            RuntimeConfig(
                export=tmp_path / "export",
                allow_unsigned=True,
                can_channel=radar.channel,
                udp_port=radar.port,
                frames=6,
                boxes_out=tmp_path / "boxes.jsonl",
            )
        )
    assert report.error is None, report.error
    assert report.stats.drops[DropReason.WRONG_RX] == 2
    frames = [line["frame"] for line in read_boxes(tmp_path / "boxes.jsonl")]
    assert 2 not in frames and 4 not in frames and len(frames) == report.stats.delivered


def test_fusion_stack_reads_the_camera_sidecar_by_frame_counter(tmp_path: Path) -> None:
    """R+C from a replay: the emulator streams the ADC, the runtime reads the images."""
    rx, n = (1, 6, 11), 3
    write_fixture_export(tmp_path / "export", MINI, rx, stack="R+C")
    replay = tmp_path / "replay"
    source = SimulatedSource(MINI, seed=4)
    write_replay(replay, MINI, [source.frame(i, rx, ALL_TX) for i in range(n)], rx=rx)
    images = [np.full(IMAGE_SHAPE, 40 * (i + 1), np.uint8) for i in range(n)]
    sidecar = SensorReplayWriter(replay)
    for image in images:
        sidecar.append({"image": image})
    sidecar.close()
    report = run(
        RuntimeConfig(
            export=tmp_path / "export",
            allow_unsigned=True,
            can_channel=uuid.uuid4().hex,
            udp_port=0,
            frames=5,
            boxes_out=tmp_path / "boxes.jsonl",
            emulate=EmulateConfig(replay=replay),
        )
    )
    assert report.error is None, report.error
    lines = read_boxes(tmp_path / "boxes.jsonl")
    assert len(lines) >= 5
    for line in lines:
        i = line["frame"] % n  # the emulator loops the replay
        want = expected_boxes(wire(source.frame(i, rx, ALL_TX), len(rx)), images[i])
        np.testing.assert_allclose(np.asarray(line["boxes"]), want, atol=2e-5)


def test_fusion_stack_without_a_sidecar_refused_before_the_radar_starts(tmp_path: Path) -> None:
    write_fixture_export(tmp_path / "export", MINI, RX, stack="R+C")
    log = tmp_path / "can.asc"
    report = run(
        RuntimeConfig(
            export=tmp_path / "export",
            allow_unsigned=True,
            can_channel=uuid.uuid4().hex,
            udp_port=0,
            frames=1,
            can_log=log,
            emulate=EmulateConfig(),
        )
    )
    assert report.error is not None and "--sensors" in str(report.error)
    assert not log.exists()  # nothing was pushed


def _cli(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "deeperradar.runtime.cli", *args],
        capture_output=True,
        text=True,
        timeout=60,
    )


@pytest.mark.parametrize("fault", ["tampered_onnx", "other_profile", "edited_manifest"])
def test_bad_export_refused_before_anything_is_pushed(tmp_path: Path, fault: str) -> None:
    export = tmp_path / "export"
    write_fixture_export(export, MINI, RX)
    extra: list[str] = []
    if fault == "tampered_onnx":
        raw = bytearray((export / "model.onnx").read_bytes())
        raw[len(raw) // 2] ^= 0xFF
        (export / "model.onnx").write_bytes(bytes(raw))
        expect = "was changed or replaced after export"
    elif fault == "other_profile":
        extra = ["--profile", "radial"]
        expect = "the export is for profile 'mini', the radar runs 'radial'"
    else:
        text = (export / "manifest.json").read_text()
        (export / "manifest.json").write_text(text.replace('"n_r": 4', '"n_r": 5'))
        expect = "disagree with its channels"
    log = tmp_path / "can.asc"
    proc = _cli(
        str(export), "--allow-unsigned", *extra, "--emulate", "--udp-port", "0", "--frames", "1",
        "--can-channel", uuid.uuid4().hex, "--can-log", str(log),
        "--boxes-out", str(tmp_path / "b.jsonl"),
    )  # fmt: skip
    assert proc.returncode == 2
    assert proc.stderr.count("\n") == 1 and proc.stderr.startswith("deeperradar-run: error: ")
    assert expect in proc.stderr and "Traceback" not in proc.stderr
    assert not log.exists() and not (tmp_path / "b.jsonl").exists()


def test_model_flags_need_an_export(tmp_path: Path) -> None:
    proc = _cli("--boxes-out", str(tmp_path / "b.jsonl"), "--emulate", "--frames", "1")
    assert proc.returncode == 2
    assert "--boxes-out need an export directory" in proc.stderr


@pytest.fixture(scope="module")
def real_export(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from export_fixture import make_real_export

    return make_real_export(tmp_path_factory.mktemp("real"), "mini", "R", n_r=3)


@pytest.mark.slow
def test_real_export_end_to_end(real_export: Path, tmp_path: Path) -> None:
    """deeperradar-export's output run by deeperradar-run: its Rx pushed, each JSON line what
    an independent ONNX Runtime session gives on the emulator's frame, the same boxes on CAN."""
    import onnxruntime as ort

    from deeperradar.runtime.manifest import Manifest

    manifest = Manifest.from_json((real_export / "manifest.json").read_text())
    boxes_out, can_log = tmp_path / "boxes.jsonl", tmp_path / "can.asc"
    proc = _cli(
        str(real_export), "--allow-unsigned", "--emulate", "--udp-port", "0", "--frames", "5",
        "--can-channel", uuid.uuid4().hex, "--can-log", str(can_log), "--can-objects",
        "--boxes-out", str(boxes_out),
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert f"model R n_r={manifest.n_r}" in proc.stdout

    rx, k = manifest.active_rx, manifest.top_k
    session = ort.InferenceSession(str(real_export / "model.onnx"))
    source = SimulatedSource(MINI, seed=0)
    lines = read_boxes(boxes_out)
    assert len(lines) >= 5
    for line in lines:
        feed = wire(source.frame(line["frame"], rx, ALL_TX), len(rx))
        (want,) = session.run(["boxes"], {"radar_adc": feed})
        got = np.asarray(line["boxes"]).reshape(-1, 8)
        assert got.shape == (k, 8)
        np.testing.assert_allclose(got, want, atol=2e-5)

    messages = read_log(can_log)
    pushed = [
        cc.decode(m.arbitration_id, bytes(m.data)).int("RX_EN_MASK")
        for m in messages
        if m.arbitration_id == cc.frame_id("RADAR_CFG_CHANNELS") and not m.is_rx
    ]
    assert pushed == [manifest.channels.rx_mask]
    objects = _objects_by_frame(can_log)
    assert sorted(objects) == [line["frame"] for line in lines]
