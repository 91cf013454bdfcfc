"""The main job in one command (``deeperradar-demo``): model, export, radar, stream, summary.

``run_demo(DemoConfig(...))`` fills one run directory, stage by stage; each stage leaves a
finished product that a later call with ``reuse`` picks up instead of redoing it::

    OUT/demo.json        what the run is (profile name + hash, the training configuration)
    OUT/train/           the model: the shipped checkpoint.pt + metrics.json (demo.pretrained),
                         or with --train deeperradar-train's run (and its frame cache)
    OUT/export/          deeperradar-export at the learned n_R: model.onnx, manifest.json,
                         channels.json
    OUT/replay/          the simulated test frames as the radar sees them: ADC of all 16 Rx
                         (hwconfig.emu.adc_sources replay), camera sidecar
                         (runtime.sensor_replay) and the ground truth (truth.npz)
    OUT/stream-<k>/      one streaming run: boxes.jsonl, stats.json, can.asc, run.mcap
                         (with the [viz] extra), frame.png, summary.json

Streaming (``demo.stream``): the emulated radar runs as its own process; the runtime
(``runtime.session.run``, exactly what ``deeperradar-run`` does) pushes and verifies the
export's channel configuration, starts the radar, feeds the camera from the sidecar and
writes the boxes. Each stage that runs says so in one line (``say``); the frame cache's
and the export's progress come as further lines (``progress_lines``).
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from deeperradar.hwconfig.adc import quantize, to_complex, unpack_frame
from deeperradar.hwconfig.emu.adc_sources import ReplaySource, write_replay
from deeperradar.hwconfig.errors import ConfigError
from deeperradar.hwconfig.profile import Profile, load_profile
from deeperradar.hwconfig.udp_packets import DEFAULT_UDP_PORT
from deeperradar.runtime import pictures
from deeperradar.runtime.dsp import range_azimuth
from deeperradar.runtime.manifest import Manifest
from deeperradar.runtime.png import encode_png, ra_image
from deeperradar.runtime.runner import read_manifest
from deeperradar.runtime.sensor_replay import SensorReplay, SensorReplayWriter
from deeperradar.runtime.session import RunReport
from deeperradar.runtime.sinks import read_boxes
from deeperradar.training.config import TrainConfig

from .pretrained import SHIPPED_AP_FRAMES, shipped_test_ap
from .run_dir import (
    DEMO_FILE,
    TRUTH_FILE,
    check_profile,
    exported,
    next_stream_dir,
    read_run,
    replayed,
    run_doc,
    signing_key,
    trained,
)
from .stream import check_udp_port, stream_export

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class DemoConfig:
    """One ``deeperradar-demo`` call: the run directory, what to train, what to stream."""

    out: Path
    train: TrainConfig
    reuse: bool = False  # pick up the finished stages of ``out``
    frames: int = 50  # frames streamed through the runtime (5 s at mini's 10 Hz)
    replay_frames: int = 25  # test frames in the replay (the emulator loops them)
    udp_port: int = DEFAULT_UDP_PORT
    min_score: float = 0.3  # boxes written, counted and drawn score at least this
    progress: bool = True
    shipped: bool = False  # the shipped checkpoint (demo.pretrained) instead of training

    def __post_init__(self) -> None:
        if self.frames < 1:
            raise ConfigError(f"--frames must be >= 1, got {self.frames}")
        if not 1 <= self.replay_frames:
            raise ConfigError(f"--replay-frames must be >= 1, got {self.replay_frames}")
        if not 1 <= self.udp_port < 65536:
            raise ConfigError(f"--udp-port must be in 1..65535, got {self.udp_port}")
        if not 0.0 <= self.min_score <= 1.0:
            raise ConfigError(f"--min-score must be in [0, 1], got {self.min_score}")
        if self.train.stack != "R+C":
            raise ConfigError(f"the demo trains the R+C stack, got {self.train.stack!r}")


# ------------------------------------------------------------------ the run directory
# ------------------------------------------------------------------ stages
def _train(config: DemoConfig, out: Path, profile: Profile) -> dict[str, Any]:
    from deeperradar.training.loop import CHECKPOINT, train
    from deeperradar.training.selection import frames_for

    run_dir = out / "train"
    metrics = run_dir / "metrics.json"
    if metrics.exists() and (run_dir / CHECKPOINT).exists():
        done: dict[str, Any] = json.loads(metrics.read_text())
        return done
    if config.shipped:
        from .pretrained import install_into

        return install_into(run_dir)
    resume = (run_dir / CHECKPOINT).exists()  # a run killed part-way continues
    workers = min(2, os.cpu_count() or 1)  # simulate the frame cache on the cores there are
    # Both splits' frame caches first, while this process has run no torch kernel: the cache
    # builder forks its workers, and a child forked after torch's OpenMP pool has started
    # hangs in its first parallel kernel (libgomp is not fork-safe). train() then reads them.
    for split in ("train", "test"):
        frames_for(config.train, profile, split, run_dir / "cache", workers)
    result = train(
        config.train, run_dir, resume=resume, progress=config.progress, workers=workers,
        profile=profile,
    )  # fmt: skip
    return result.metrics


def ap_frames(config: DemoConfig) -> int:
    """Test frames the export scores its graph on: a trained run's whole test split; for the
    shipped model the first ``SHIPPED_AP_FRAMES`` of its (its AP on the whole split, from its
    prediction dump, is in ``docs/results/recipe`` and in its metrics)."""
    n_test = config.train.data.n_test
    return min(n_test, SHIPPED_AP_FRAMES) if config.shipped else n_test


def design_text(config: TrainConfig) -> str:
    """How the model chose its receivers, in words for the stage lines and the summary."""
    mimo = config.model.mimo
    if mimo.mode == "budget":
        return "learned budget"
    if mimo.mode == "learned":
        return f"learned {mimo.n_active}-Rx subset"
    return f"{mimo.mode} layout"


def _export(config: DemoConfig, out: Path, profile: Profile) -> Path:
    export_dir = out / "export"
    if exported(out):
        return export_dir
    from deeperradar.export.exporter import ExportConfig, run_export

    # the exporter's own chatter (optional torchvision ops, IR pass notes) is not the demo's
    for noisy in ("torch.onnx", "onnx_ir", "onnxscript"):
        logging.getLogger(noisy).setLevel(logging.ERROR)
    run_export(
        ExportConfig(
            checkpoint=out / "train" / "checkpoint.pt",
            out=export_dir,
            ap_frames=ap_frames(config),
            force=export_dir.exists(),
            sign_key=signing_key(out),
        ),
        profile,
    )
    return export_dir


def _replay(config: DemoConfig, out: Path, profile: Profile) -> Path:
    """The first test frames as the radar and the camera deliver them, and their truth."""
    from deeperradar.training.selection import dataset_for

    replay = out / "replay"
    if replayed(out):
        return replay
    if replay.exists():  # a replay cut short: start it again
        for f in replay.iterdir():
            f.unlink()
    ds = dataset_for(config.train, profile, "test")
    n = min(config.replay_frames, len(ds))
    samples = [ds[i] for i in range(n)]
    write_replay(replay, profile, [quantize(s.adc, profile) for s in samples])  # all 16 Rx
    cam = config.train.model.camera
    fx, fy, cx, cy = cam.intrinsics
    calibration = {"width": cam.width, "height": cam.height, "fx": fx, "fy": fy, "cx": cx,
                   "cy": cy, "position_m": list(cam.position_m)}  # fmt: skip
    sidecar = SensorReplayWriter(replay, camera=calibration)  # Foxglove draws it in 3D
    for s in samples:
        sidecar.append({"image": s.image})  # the camera the R+C stack reads beside the radar
    sidecar.close()
    counts = np.array([len(s.boxes) for s in samples], np.int64)
    boxes = np.concatenate([np.asarray(s.boxes, np.float32).reshape(-1, 7) for s in samples])
    np.savez(replay / TRUTH_FILE, boxes=boxes, counts=counts)  # (sum M, 7), (n,)
    return replay


# ------------------------------------------------------------------ summary and picture
def _truth(replay: Path) -> list[np.ndarray]:
    with np.load(replay / TRUTH_FILE) as z:
        boxes, counts = z["boxes"], z["counts"]
    edges = np.concatenate([[0], np.cumsum(counts)])
    return [boxes[a:b] for a, b in zip(edges[:-1], edges[1:], strict=True)]


def frame_png(
    profile: Profile, replay: Path, rx: tuple[int, ...], line: dict[str, Any]
) -> tuple[bytes, int]:
    """The picture of one streamed frame (its boxes line): RA map from the replay's ADC of
    the exported Rx, detections, ground truth and camera; returns (PNG, replay index)."""
    source = ReplaySource(replay, profile)
    index = line["frame"] % len(source)
    all_tx = tuple(range(profile.n_tx))
    adc = to_complex(unpack_frame(source.frame(index, rx, all_tx), profile, len(rx)))
    ra = range_azimuth(adc, profile, list(rx))  # (A, R)
    truth = _truth(replay)[index]
    boxes = np.asarray(line["boxes"], np.float32).reshape(-1, 8)
    image = SensorReplay(replay).for_frame(line["frame"])["image"]
    if not pictures.available():
        return encode_png(ra_image(ra)), index
    title = f"frame {line['frame']} (test frame {index}), Rx {list(rx)}"
    png = pictures.frame_picture(ra, profile, boxes, truth, np.asarray(image), title)
    return png, index


def summarise(
    report: RunReport,
    manifest: Manifest,
    boxes: list[dict[str, Any]],
    min_score: float,
) -> dict[str, Any]:
    """The demo's summary as JSON: budget, AP, boxes per frame, latency, drops."""
    measured = manifest.exported_metrics
    latency = np.array([ln["latency_ms"] for ln in boxes], np.float64)
    model = report.summary.get("model") or {}
    drops = {k: v for k, v in report.summary["drops"].items() if v}
    return {
        "n_r": manifest.n_r,
        "rx": list(manifest.active_rx),
        "ap_onnx": measured.get("ap_onnx"),  # the shipped graph's, at its precision
        "ap_torch": measured.get("ap_torch"),
        "ap_frames": measured.get("ap_frames"),
        "frames_streamed": len(boxes),
        "boxes_per_frame": float(np.mean([len(ln["boxes"]) for ln in boxes])) if boxes else 0.0,
        "min_score": min_score,
        "latency_p50_ms": float(np.percentile(latency, 50)) if latency.size else None,
        "latency_p99_ms": float(np.percentile(latency, 99)) if latency.size else None,
        "ort_p50_ms": model.get("infer_p50_ms"),
        "ort_p99_ms": model.get("infer_p99_ms"),
        "frames_dropped": drops,
        "frames_refused": model.get("frames_refused", {}),
        "error": None if report.error is None else str(report.error),
    }


@dataclass
class DemoResult:
    config: DemoConfig
    out: Path
    stream: Path
    summary: dict[str, Any]
    announced: list[str]
    interrupted: bool = False  # Ctrl-C ended the stream (the radar was stopped)


# Loggers whose INFO lines are the demo's progress: the frame cache build, the export.
PROGRESS_LOGGERS = ("deeperradar.training.frames", "deeperradar.export.exporter")


@contextlib.contextmanager
def progress_lines(say: Callable[[str], None], enabled: bool = True) -> Iterator[None]:
    """The frame cache's and the export's progress (their INFO log lines) as demo lines."""
    if not enabled:
        yield
        return

    class _Say(logging.Handler):
        def emit(self, record: logging.LogRecord) -> None:
            say(f"      {record.getMessage()}")

    handler = _Say(logging.INFO)
    saved = []
    for name in PROGRESS_LOGGERS:
        logger = logging.getLogger(name)
        saved.append((logger, logger.level, logger.propagate))
        logger.setLevel(logging.INFO)
        logger.propagate = False  # once, as a demo line, not again on stderr
        logger.addHandler(handler)
    try:
        yield
    finally:
        for logger, level, propagate in saved:
            logger.removeHandler(handler)
            logger.setLevel(level)
            logger.propagate = propagate


def _start(config: DemoConfig, profile: Profile) -> DemoConfig:
    """The run directory: an earlier run read back (``reuse``) or a new one created."""
    out = config.out
    if config.reuse:
        stored, doc = read_run(out)
        check_profile(out, doc, profile)
        return replace(config, train=stored, shipped=doc.get("model") == "shipped")
    if out.exists() and any(out.iterdir()):
        raise ConfigError(
            f"--out {out} is not empty; continue that run with --reuse {out}, or give a new "
            "directory"
        )
    try:
        out.mkdir(parents=True, exist_ok=True)
        doc = run_doc(config.train, profile, config.shipped)
        (out / DEMO_FILE).write_text(json.dumps(doc, indent=1) + "\n")
    except OSError as err:
        raise ConfigError(f"cannot create the run directory {out}: {err}") from err
    return config


def _stage_lines(config: DemoConfig, profile: Profile) -> dict[str, str]:
    """What each stage announces when it runs (a stage picked up from ``out`` says nothing)."""
    out, t = config.out, config.train
    d = t.data
    what = f"{t.stack} on {profile.name}, {t.steps} steps on {d.n_train} frames, {design_text(t)}"
    train = (
        f"[1/4] the shipped model ({what}; `--train` trains a new one) -> {out / 'train'}"
        if config.shipped
        else f"[1/4] training {what} ({d.n_test} test frames) -> {out / 'train'}"
    )
    return {
        "training": train,
        "export": f"[2/4] exporting at the chosen n_R -> {out / 'export'}",
        "replay": f"[3/4] writing {config.replay_frames} simulated test frames (radar, camera) "
        f"-> {out / 'replay'}",
    }


def run_demo(config: DemoConfig, say: Callable[[str], None] = lambda _s: None) -> DemoResult:
    """Every stage of the demo (module docstring); ``say`` gets one line per stage run.

    The profile is loaded here, once, and handed down as the object to every stage."""
    profile = load_profile(config.train.profile)
    check_udp_port(config.udp_port)  # before minutes of training, not after
    config = _start(config, profile)
    out = config.out
    done = {"training": trained(out), "export": exported(out), "replay": replayed(out)}
    reused = [stage for stage, finished in done.items() if finished]
    if reused:
        say(f"reusing the finished {', '.join(reused)} of {out}")
    lines = _stage_lines(config, profile)
    took: dict[str, float] = {}
    results: dict[str, Any] = {}
    stages: list[tuple[str, str, Callable[[], Any]]] = [
        ("training", "train_s", lambda: _train(config, out, profile)),
        ("export", "export_s", lambda: _export(config, out, profile)),
        ("replay", "replay_s", lambda: _replay(config, out, profile)),
    ]
    with progress_lines(say, config.progress):
        for stage, key, body in stages:
            t0 = time.perf_counter()
            if not done[stage]:
                say(lines[stage])
            results[stage] = body()
            took[key] = time.perf_counter() - t0
    export, replay = out / "export", out / "replay"
    manifest = read_manifest(export)

    t0 = time.perf_counter()
    stream = next_stream_dir(out)
    say(
        f"[4/4] streaming {config.frames} frames: emulated radar process -> CAN (udp_multicast, "
        f"SecOC) + ADC (udp 127.0.0.1:{config.udp_port}) -> runtime -> {stream}"
    )
    report, announced = stream_export(
        config.train.profile, export, replay, stream, config.frames, config.udp_port,
        config.min_score, announce=lambda line: say(f"      {line}"),
        trust_key=out / "keys" / "demo-signing.pub", loaded=profile,
    )  # fmt: skip
    took["stream_s"] = time.perf_counter() - t0
    if report.error is not None and not report.interrupted:
        raise report.error
    boxes = read_boxes(stream / "boxes.jsonl")
    summary = summarise(report, manifest, boxes, config.min_score)
    summary["took_s"] = took
    summary["model"] = "shipped" if config.shipped else "trained"
    summary["design"] = design_text(config.train)
    if config.shipped:  # its AP on the whole test split, from the run it was taken from
        summary["ap_test_split"] = shipped_test_ap(results["training"])  # its metrics
    summary["interrupted"] = report.interrupted
    summary["configured"] = next((e for e in report.summary["events"] if "configured" in e), None)
    if boxes:
        truth = _truth(replay)
        best = max(boxes, key=lambda ln: (len(truth[ln["frame"] % len(truth)]), -ln["frame"]))
        png, index = frame_png(profile, replay, manifest.active_rx, best)
        pictures.write_picture(stream / "frame.png", png)
        summary["picture"] = {"path": str(stream / "frame.png"), "frame": best["frame"]}
    (stream / "summary.json").write_text(json.dumps(summary, indent=1) + "\n")
    return DemoResult(config, out, stream, summary, announced, report.interrupted)
