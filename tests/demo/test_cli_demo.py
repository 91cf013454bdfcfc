"""``deeperradar-demo``: the main job in one command, driven as a user runs it.

Fast tests: the streaming stage with the emulated radar as its own process (CAN over
``udp_multicast`` with SecOC, ADC over UDP, camera from the sidecar) on a known-answer
export, a reused run directory, and the bad inputs (one line on stderr, exit 2, nothing
lost). The slow test runs the whole demo, reduced: train, export, stream, summary, picture.
"""

from __future__ import annotations

import contextlib
import io
import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "runtime"))
from export_fixture import IMAGE_SHAPE, expected_boxes, write_fixture_export  # noqa: E402

from deeperradar.demo import cli as cli_demo  # noqa: E402
from deeperradar.demo import run_dir  # noqa: E402
from deeperradar.demo import stages as demo  # noqa: E402
from deeperradar.demo import stream as demo_stream  # noqa: E402
from deeperradar.export.signing import SigningConfig, sign_bundle  # noqa: E402
from deeperradar.hwconfig import can_codec as cc  # noqa: E402
from deeperradar.hwconfig import load_profile  # noqa: E402
from deeperradar.hwconfig.adc import unpack_frame  # noqa: E402
from deeperradar.hwconfig.emu.adc_sources import ReplaySource, SimulatedSource, write_replay  # noqa: E402
from deeperradar.hwconfig.errors import DataError  # noqa: E402
from deeperradar.runtime.can_bus import read_log  # noqa: E402
from deeperradar.runtime.sensor_replay import SENSOR_INDEX, SensorReplayWriter  # noqa: E402
from deeperradar.runtime.sinks import read_boxes  # noqa: E402
from deeperradar.training.config import TrainConfig  # noqa: E402

MINI = load_profile("mini")
RX = (0, 4, 9, 13)
ALL_RX = tuple(range(MINI.n_rx))
ALL_TX = tuple(range(MINI.n_tx))
N_REPLAY = 3
DEMO = [sys.executable, "-m", "deeperradar.demo.cli"]


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        port: int = s.getsockname()[1]
        return port


def _demo_process(*args: str, timeout: float = 120) -> subprocess.CompletedProcess[str]:
    """The demo as its own process, exactly as a user starts it."""
    return subprocess.run([*DEMO, *args], capture_output=True, text=True, timeout=timeout)


def _demo(*args: str) -> subprocess.CompletedProcess[str]:
    """``deeperradar-demo``'s ``main`` in this process (torch is imported once for all the
    tests; the emulated radar is still its own process)."""
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            code = cli_demo.main(list(args))
        except SystemExit as exit_:  # argparse
            code = int(exit_.code or 0)
    return subprocess.CompletedProcess(list(args), code, out.getvalue(), err.getvalue())


def _one_line_error(out: subprocess.CompletedProcess[str], *needles: str) -> str:
    assert out.returncode == 2, (out.stdout, out.stderr)
    assert "Traceback" not in out.stderr
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1, out.stderr
    for needle in needles:
        assert needle in lines[0], lines[0]
    return lines[0]


def _replay(directory: Path, camera: bool = True) -> tuple[SimulatedSource, list[np.ndarray]]:
    """A radar replay of all 16 Rx, its camera sidecar and ground truth, as the demo writes."""
    source = SimulatedSource(MINI, seed=3)
    write_replay(directory, MINI, [source.frame(i, ALL_RX, ALL_TX) for i in range(N_REPLAY)])
    images = [np.full(IMAGE_SHAPE, 30 * (i + 1), np.uint8) for i in range(N_REPLAY)]
    if camera:
        sidecar = SensorReplayWriter(directory)
        for image in images:
            sidecar.append({"image": image})
        sidecar.close()
    truth = np.array([[20.0, 1.0, 0.8, 1.9, 4.5, 1.5, 0.0]], np.float32)
    np.savez(directory / run_dir.TRUTH_FILE, boxes=truth, counts=np.array([1, 0, 0]))
    return source, images


def _wire(adc: bytes, n_r: int) -> np.ndarray:
    iq = unpack_frame(adc, MINI, n_r)  # (C, N, R, 2)
    return np.ascontiguousarray(iq.transpose(0, 2, 1, 3))  # the graph's radar input layout


def test_stream_from_the_radar_process_known_answers(tmp_path: Path) -> None:
    """The emulated radar in its own process: configured over udp_multicast CAN with SecOC,
    ADC of exactly the export's Rx over UDP, camera from the sidecar by frame counter."""
    write_fixture_export(tmp_path / "export", MINI, RX, stack="R+C")
    _, images = _replay(tmp_path / "replay")
    stream = tmp_path / "stream"
    stream.mkdir()
    report, lines = demo.stream_export(
        "mini", tmp_path / "export", tmp_path / "replay", stream, frames=4,
        udp_port=_free_udp_port(), trust_key=None,  # a fixture export: run unsigned
    )  # fmt: skip
    assert report.error is None, report.error
    assert any("udp_multicast:239.74.164." in ln and "verified" in ln for ln in lines), lines
    boxes = read_boxes(stream / "boxes.jsonl")
    assert len(boxes) == report.stats.delivered >= 4
    recording = ReplaySource(tmp_path / "replay", MINI)
    for line in boxes:
        i = line["frame"] % N_REPLAY  # the radar loops the replay, sending only the export's Rx
        want = expected_boxes(_wire(recording.frame(i, RX, ALL_TX), len(RX)), images[i])
        np.testing.assert_allclose(np.asarray(line["boxes"]), want, atol=2e-5)
    # The configuration that crossed the process boundary: the export's Rx, authenticated.
    sent = [m for m in read_log(stream / "can.asc") if not m.is_rx]
    pushed = [
        cc.decode(m.arbitration_id, bytes(m.data)).int("RX_EN_MASK")
        for m in sent
        if m.arbitration_id == cc.frame_id("RADAR_CFG_CHANNELS")
    ]
    assert pushed == [sum(1 << r for r in RX)]
    assert any(m.arbitration_id == cc.frame_id("RADAR_AUTH") for m in sent)
    assert json.loads((stream / "stats.json").read_text())["frames_delivered"] >= 4
    if demo_stream._has_foxglove():  # udp_multicast hands our frames back: recorded once, as sent
        from mcap.reader import make_reader

        with (stream / "run.mcap").open("rb") as f:
            docs = [
                json.loads(m.data)
                for _, ch, m in make_reader(f).iter_messages(topics=["/can/frames"])
            ]
        tx = [(d["id"], d["data"]) for d in docs if d["direction"] == "tx"]
        assert tx == [(m.arbitration_id, bytes(m.data).hex()) for m in sent]
        rx = {(d["id"], d["data"]) for d in docs if d["direction"] == "rx"}
        assert not rx & set(tx)  # no host frame logged a second time, as received


def test_stream_without_the_camera_is_refused_before_the_radar_starts(tmp_path: Path) -> None:
    write_fixture_export(tmp_path / "export", MINI, RX, stack="R+C")
    _replay(tmp_path / "replay", camera=False)
    stream = tmp_path / "stream"
    stream.mkdir()
    report, _ = demo.stream_export(
        "mini", tmp_path / "export", tmp_path / "replay", stream, frames=2,
        udp_port=_free_udp_port(), trust_key=None,  # a fixture export: run unsigned
    )  # fmt: skip
    assert isinstance(report.error, DataError)
    assert "no camera/LiDAR sidecar" in str(report.error)
    assert report.stats.delivered == 0
    assert not (stream / "can.asc").exists()  # refused before the bus was opened


def _finished_run(directory: Path, profile: str = "mini") -> None:
    """A demo run directory whose training and export stages are done: the export is the
    known-answer fixture (a test of reuse and streaming, not of training)."""
    cfg = TrainConfig(profile=profile)
    directory.mkdir()
    doc = run_dir.run_doc(cfg, load_profile(profile))
    (directory / run_dir.DEMO_FILE).write_text(json.dumps(doc))
    (directory / "train").mkdir()
    (directory / "train" / "checkpoint.pt").write_bytes(b"(fixture: training is not run)")
    (directory / "train" / "metrics.json").write_text("{}")
    export = directory / "export"
    write_fixture_export(export, MINI, RX, stack="R+C")
    # signed with the run's own demo key, as the demo's export stage signs: the demo runs
    # only a bundle signed by that key
    files = {n: (export / n).read_bytes() for n in ("model.onnx", "manifest.json", "channels.json")}
    signer = SigningConfig(key=run_dir.signing_key(directory)).open()
    (export / "signature.json").write_bytes(sign_bundle(signer, files, "mini"))
    _replay(directory / "replay")


def test_reuse_streams_again_into_a_new_directory(tmp_path: Path) -> None:
    run = tmp_path / "run"
    _finished_run(run)
    (run / "stream-1").mkdir()  # an earlier streaming run is kept
    port = str(_free_udp_port())
    out = _demo("--reuse", str(run), "--frames", "3", "--udp-port", port, "--min-score", "0")
    assert out.returncode == 0, out.stderr
    assert "== deeperradar-demo summary" in out.stdout
    assert f"n_R = {len(RX)}, Rx {list(RX)}" in out.stdout
    # the stages it picks up are named once, never announced as if they ran
    assert f"reusing the finished training, export, replay of {run}" in out.stdout
    assert not any(f"[{k}/4]" in out.stdout for k in (1, 2, 3)), out.stdout
    lines = out.stdout.splitlines()
    configured = next(i for i, ln in enumerate(lines) if "configured mini" in ln)
    assert configured < lines.index(next(ln for ln in lines if ln.startswith("== ")))
    stream = run / "stream-2"
    summary = json.loads((stream / "summary.json").read_text())
    assert summary["frames_streamed"] == len(read_boxes(stream / "boxes.jsonl")) >= 3
    assert summary["boxes_per_frame"] == 6  # the fixture's K boxes, all scoring >= 0
    assert summary["took_s"]["train_s"] < 1 and summary["took_s"]["export_s"] < 1
    assert (stream / "frame.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_ctrl_c_while_streaming_is_130_with_an_interrupted_summary(tmp_path: Path) -> None:
    """Ctrl-C as a terminal sends it, to the demo's whole process group, while it streams:
    exit 130, the summary says it was interrupted, the radar process (a group of its own)
    was stopped, and nothing prints a traceback."""
    run = tmp_path / "run"
    _finished_run(run)
    port = str(_free_udp_port())
    proc = subprocess.Popen(
        [*DEMO, "--reuse", str(run), "--frames", "100000", "--udp-port", port],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,  # a process group of its own, as a shell's foreground job
    )
    try:
        assert proc.stdout is not None
        seen = []
        for line in proc.stdout:  # "configured" is printed when it happens, not at the end
            seen.append(line)
            if "configured mini" in line:
                break
        assert any("configured mini" in ln for ln in seen), (seen, proc.stderr)
        boxes = run / "stream-1" / "boxes.jsonl"
        deadline = time.monotonic() + 60
        while (not boxes.exists() or not boxes.read_text()) and time.monotonic() < deadline:
            time.sleep(0.05)
        os.killpg(proc.pid, signal.SIGINT)
        rest, err = proc.communicate(timeout=60)
    finally:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, signal.SIGKILL)
    out = "".join(seen) + rest
    assert proc.returncode == 130, (out, err)
    assert "Traceback" not in err and "Traceback" not in out, err
    assert err.strip().splitlines()[-1].startswith("deeperradar-demo: interrupted"), err
    assert "== deeperradar-demo summary" in out and "interrupted        Ctrl-C after" in out
    summary = json.loads((run / "stream-1" / "summary.json").read_text())
    assert summary["interrupted"] is True and summary["frames_streamed"] >= 1
    stats = json.loads((run / "stream-1" / "stats.json").read_text())
    assert stats["stopped_by"] == "signal 2" and "radar stopped" in stats["events"]


def test_unknown_flag_value_is_one_line() -> None:
    _one_line_error(_demo_process("--frames", "many"), "--frames", "invalid int value")
    _one_line_error(_demo("--no-such-flag"), "unrecognized arguments")


def test_lean_install_says_what_to_install(tmp_path: Path) -> None:
    """Without torch (the vehicle install) the demo names the extra, in one line."""
    code = (
        "import sys; sys.modules['torch'] = None; "
        "from deeperradar.demo.cli import main; "
        f"sys.exit(main(['--out', {str(tmp_path / 'run')!r}]))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    _one_line_error(out, "needs the [train] extra", "pip install 'deeperradar[train]'")


def test_reuse_of_something_else_is_one_line(tmp_path: Path) -> None:
    _one_line_error(_demo("--reuse", str(tmp_path / "nothing")), "no such directory")
    _one_line_error(_demo("--reuse", str(tmp_path)), "is not a deeperradar-demo run")


def test_run_directory_of_another_profile_is_refused(tmp_path: Path) -> None:
    run = tmp_path / "run"
    run.mkdir()
    doc = run_dir.run_doc(TrainConfig(profile="radial"), load_profile("radial"))
    (run / run_dir.DEMO_FILE).write_text(json.dumps(doc))
    _one_line_error(_demo("--reuse", str(run)), "is a run of profile 'radial', not 'mini'")
    doc["profile"], doc["profile_hash"] = "mini", "0" * 16  # mini, but not today's mini
    (run / run_dir.DEMO_FILE).write_text(json.dumps(doc))
    _one_line_error(_demo("--reuse", str(run)), "the profile changed")
    assert sorted(p.name for p in run.iterdir()) == [run_dir.DEMO_FILE]  # nothing written


def test_training_flags_with_reuse_and_a_used_out_are_refused(tmp_path: Path) -> None:
    run = tmp_path / "run"
    _finished_run(run)
    _one_line_error(_demo("--reuse", str(run), "--steps", "9"), "--steps", "keeps that run's")
    _one_line_error(_demo("--out", str(run)), "is not empty", f"--reuse {run}")


def test_busy_udp_port_is_refused_before_training(tmp_path: Path) -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as busy:
        busy.bind(("127.0.0.1", 0))
        port = busy.getsockname()[1]
        out = _demo("--out", str(tmp_path / "new"), "--udp-port", str(port))
    _one_line_error(out, f"UDP port {port} is busy", "--udp-port")
    assert not (tmp_path / "new").exists()  # refused before anything was written


def test_missing_camera_stream_for_an_r_c_export_is_one_line(tmp_path: Path) -> None:
    run = tmp_path / "run"
    _finished_run(run)
    (run / "replay" / SENSOR_INDEX).unlink()
    out = _demo("--reuse", str(run), "--frames", "2", "--udp-port", str(_free_udp_port()))
    _one_line_error(out, "no camera/LiDAR sidecar", "sensors.json missing")


@pytest.mark.slow
def test_demo_end_to_end_reduced(tmp_path: Path) -> None:
    """The whole main job, reduced: train, export at the learned n_R, stream, summary, picture;
    then --reuse streams again without training or exporting."""
    run = tmp_path / "demo"
    port = str(_free_udp_port())
    args = ["--steps", "4", "--n-train", "16", "--n-test", "8", "--replay-frames", "4"]
    out = _demo_process("--out", str(run), *args, "--frames", "6", "--udp-port", port, timeout=900)
    assert out.returncode == 0, out.stderr[-3000:]
    assert "Traceback" not in out.stderr
    # what a user watches in a log (not a terminal): plain lines, no carriage returns
    assert "\r" not in out.stdout and "\r" not in out.stderr
    assert "[1/4] training R+C on mini, 4 steps on 16 frames" in out.stdout
    assert "frame cache: 16/16 frames simulated (100%)" in out.stdout
    assert "frame cache built: " in out.stdout and " MB)" in out.stdout
    assert "export: simulating 8 held-out test frames" in out.stdout
    assert "train R+C: 4/4 step (100%)" in out.stderr

    manifest = json.loads((run / "export" / "manifest.json").read_text())
    assert {p.name for p in (run / "export").iterdir()} >= {
        "model.onnx", "manifest.json", "channels.json", "signature.json"
    }  # fmt: skip
    metrics = json.loads((run / "train" / "metrics.json").read_text())
    assert manifest["n_r"] == metrics["mimo"]["n_r"]  # exported at the learned budget
    rx = manifest["channels"]["rx"]
    text = out.stdout
    for row in ("receivers", "exported model", "boxes per frame", "latency", "frames dropped"):
        assert row in text, text
    assert f"n_R = {manifest['n_r']}, Rx {rx} (learned budget)" in text

    stream = run / "stream-1"
    summary = json.loads((stream / "summary.json").read_text())
    boxes = read_boxes(stream / "boxes.jsonl")
    assert summary["frames_streamed"] == len(boxes) >= 6
    assert summary["ap_onnx"] == manifest["exported_metrics"]["ap_onnx"]
    assert summary["ap_frames"] == 8
    for line in boxes:
        assert all(b[0] >= 0.3 for b in line["boxes"]) and line["latency_ms"] > 0
    assert summary["latency_p50_ms"] <= summary["latency_p99_ms"]
    png = (stream / "frame.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 20_000
    if demo_stream._has_foxglove():  # the [viz] extra records the run too
        assert (stream / "run.mcap").stat().st_size > 0

    again = _demo_process("--reuse", str(run), "--frames", "3", "--udp-port", port, timeout=300)
    assert again.returncode == 0, again.stderr[-3000:]
    took = json.loads((run / "stream-2" / "summary.json").read_text())["took_s"]
    assert took["train_s"] < 5 and took["export_s"] < 5
