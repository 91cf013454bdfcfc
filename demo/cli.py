"""``deeperradar-demo``: the main job in one command, on ``mini``, with no network and no GPU.

    deeperradar-demo [--out DIR | --reuse DIR] [--train [--steps N] ...] [--frames N] ...

Takes the shipped R+C detector (``demo.pretrained``: a converged run of the training recipe,
its n_R chosen on validation; ``--train`` trains a new one with a learned budget, minutes),
exports it at its n_R, starts the emulated radar as its own process, pushes and verifies the CAN
configuration, streams frames through the runtime and prints a summary: learned n_R and
Rx, AP of the exported model on the test split, boxes per frame, latency p50/p99, frames
dropped by reason; it writes a picture of one frame with its detections and the ground
truth. ``--reuse DIR`` picks up the finished stages of an earlier run, so a second call only
streams. The stages are ``demo.stages``; this module parses flags and prints. Bad input
is one line on stderr and exit status 2, never a traceback.
"""

from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path
from typing import Any

from deeperradar.hwconfig.cli_common import OneLineParser, add_version_flag, guarded, interrupted
from deeperradar.hwconfig.errors import DeeperRadarError
from deeperradar.hwconfig.profile import DEFAULT_PROFILE
from deeperradar.hwconfig.udp_packets import DEFAULT_UDP_PORT

PROG = "deeperradar-demo"
DEFAULT_OUT = Path("demo-run")
# Training defaults of --train (the shipped model is a longer run: demo.pretrained.TRAIN_ARGS);
# None in the parser so that --reuse and the shipped model can tell a flag was given.
TRAIN_DEFAULTS: dict[str, Any] = {
    "profile": DEFAULT_PROFILE,
    # steps, n_train and lam: the candidate the demo's validation sweep chose by its declared
    # rule (training/experiments/demo_defaults.py; docs/results/demo_defaults/results.json,
    # "choice"; tests/demo/test_demo_defaults.py checks these are that candidate).
    "steps": 1000,
    "n_train": 640,
    "n_test": 60,
    "batch_size": 8,
    "width": 16,
    "seed": 0,
    # The budget weight: with the paper's 5e-4 the budget grows to 15-16 Rx on this loss scale.
    "lam": 0.05,
}


def build_parser() -> argparse.ArgumentParser:
    ap = OneLineParser(prog=PROG, description=__doc__.splitlines()[0])
    where = ap.add_mutually_exclusive_group()
    where.add_argument("--out", type=Path, help=f"new run directory (default {DEFAULT_OUT})")
    where.add_argument("--reuse", type=Path, metavar="DIR", help="reuse a finished or cut run")
    train = ap.add_argument_group(
        "training (a new run only; any of these implies --train)",
    )
    train.add_argument(
        "--train",
        action="store_true",
        help="train a new model instead of taking the shipped one: minutes",
    )
    d = TRAIN_DEFAULTS
    train.add_argument("--profile", help=f"radar profile name or TOML path ({d['profile']})")
    train.add_argument("--steps", type=int, help=f"training steps ({d['steps']})")
    train.add_argument("--n-train", type=int, help=f"simulated training frames ({d['n_train']})")
    train.add_argument("--n-test", type=int, help=f"simulated test frames ({d['n_test']})")
    train.add_argument("--batch-size", type=int, help=f"frames per step ({d['batch_size']})")
    train.add_argument("--width", type=int, help=f"detector feature width ({d['width']})")
    train.add_argument("--seed", type=int, help=f"training seed ({d['seed']})")
    train.add_argument("--lam", type=float, help=f"budget weight lambda ({d['lam']})")
    stream = ap.add_argument_group("streaming")
    stream.add_argument("--frames", type=int, default=50, help="frames to stream (50)")
    stream.add_argument(
        "--replay-frames", type=int, default=25, help="test frames the radar replays (25)"
    )
    stream.add_argument(
        "--udp-port",
        type=int,
        default=DEFAULT_UDP_PORT,
        help=f"port the runtime receives ADC on ({DEFAULT_UDP_PORT})",
    )
    stream.add_argument(
        "--min-score", type=float, default=0.3, help="boxes scoring at least this (0.3)"
    )
    ap.add_argument("--threads", type=int, help="torch threads (default: all cores)")
    ap.add_argument("--quiet", action="store_true", help="no progress lines")
    return add_version_flag(ap)


def _train_config(args: argparse.Namespace) -> Any:
    from deeperradar.training.config import DataConfig, TrainConfig
    from deeperradar.training.data.camera import CameraConfig
    from deeperradar.training.detector import DetectorConfig
    from deeperradar.training.mimo import MimoConfig
    from deeperradar.training.model import ModelConfig

    v = {k: d if getattr(args, k) is None else getattr(args, k) for k, d in TRAIN_DEFAULTS.items()}
    camera = CameraConfig()
    model = ModelConfig(
        detector=DetectorConfig(
            stack="R+C", width=v["width"], image_size=(camera.height, camera.width)
        ),
        mimo=MimoConfig(mode="budget", lam=v["lam"]),
        camera=camera,
    )
    data = DataConfig(n_train=v["n_train"], n_test=v["n_test"])
    return TrainConfig(
        profile=v["profile"],
        model=model,
        data=data,
        steps=v["steps"],
        batch_size=v["batch_size"],
        seed=v["seed"],
        checkpoint_every=max(1, v["steps"] // 4),
    )


def _fmt_ap(ap: dict[str, Any] | None) -> str:
    if not ap:
        return "-"

    def pct(key: str) -> str:
        value = ap.get(key)
        return "n/a" if value is None else f"{value:.1f}"

    return (
        f"AP3D {pct('ap3d')} (0-50 m {pct('ap3d_0_50')}, 50-100 m {pct('ap3d_50_100')}), "
        f"BEV AP {pct('apbev')}"
    )


def print_summary(summary: dict[str, Any], config: Any, out: Path, stream: Path) -> None:
    t = summary["took_s"]
    drops = summary["frames_dropped"]
    refused = summary["frames_refused"]

    def ms(key: str) -> str:
        value = summary.get(key)
        return "-" if value is None else f"{value:.1f} ms"

    rows = [
        (
            "receivers",
            f"n_R = {summary['n_r']}, Rx {summary['rx']} ({summary.get('design', 'learned')})",
        ),
        (
            "exported model",
            f"{_fmt_ap(summary['ap_onnx'])} on {summary['ap_frames']} test frames, % "
            f"(PyTorch: {_fmt_ap(summary['ap_torch'])})",
        ),
        (
            "boxes per frame",
            f"{summary['boxes_per_frame']:.2f} (score >= {summary['min_score']:g}) over "
            f"{summary['frames_streamed']} frames",
        ),
        (
            "latency",
            f"p50 {ms('latency_p50_ms')}, p99 {ms('latency_p99_ms')} (ADC complete -> boxes "
            "written)",
        ),
        ("ONNX Runtime", f"p50 {ms('ort_p50_ms')}, p99 {ms('ort_p99_ms')} (the model call alone)"),
        (
            "frames dropped",
            ", ".join(f"{k} {n}" for k, n in drops.items()) or "none",
        ),
        ("frames refused", ", ".join(f"{k} {n}" for k, n in refused.items()) or "none"),
        ("CAN configuration", summary.get("configured") or "-"),
        (
            "took",
            f"train {t['train_s']:.0f} s, export {t['export_s']:.0f} s, replay "
            f"{t['replay_s']:.0f} s, stream {t['stream_s']:.0f} s",
        ),
        ("export", str(out / "export")),
        ("boxes", str(stream / "boxes.jsonl")),
    ]
    if summary.get("interrupted"):
        rows.insert(
            0, ("interrupted", f"Ctrl-C after {summary['frames_streamed']} frames; radar stopped")
        )
    test = summary.get("ap_test_split")
    if test:  # the shipped model: its AP on its whole test split (docs/results/recipe)
        rows.insert(
            2, ("test split", f"{_fmt_ap(test)} on {test['n_frames']} test frames, % (its run)")
        )
    if "picture" in summary:
        rows.append(("picture", summary["picture"]["path"]))
    if (stream / "run.mcap").exists():
        rows.append(("recording", f"{stream / 'run.mcap'} (open it in Foxglove)"))
    d = config.train.data
    model = " (the shipped model)" if summary.get("model") == "shipped" else ""
    print(
        f"== {PROG} summary: {config.train.profile}, R+C, {config.train.steps} steps on "
        f"{d.n_train} frames{model}"
    )
    for name, value in rows:
        print(f"{name:<18} {value}")


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(
        level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s", stream=sys.stderr
    )
    return guarded(PROG, lambda: _demo(args), interrupt_note="continue with --reuse")


def _demo(args: argparse.Namespace) -> int:
    # --profile with --reuse is a check (the run must be of that profile), not a change
    given = [
        f"--{k.replace('_', '-')}"
        for k in TRAIN_DEFAULTS
        if k != "profile" and getattr(args, k) is not None
    ]
    if args.train:
        given.insert(0, "--train")
    if args.reuse is not None and given:
        raise DeeperRadarError(
            f"{', '.join(given)} set(s) up a new run; --reuse {args.reuse} keeps that run's "
            "own training (drop the flag, or start a new run with --out)"
        )
    shipped = args.reuse is None and not given and args.profile in (None, DEFAULT_PROFILE)
    if args.threads is not None:
        if args.threads < 1:
            raise DeeperRadarError(f"--threads must be >= 1, got {args.threads}")
        import torch

        torch.set_num_threads(args.threads)
    from .stages import DemoConfig, run_demo

    if shipped:
        from .pretrained import shipped_config

        train_cfg = shipped_config()
    else:
        train_cfg = _train_config(args)
    out = args.reuse if args.reuse is not None else (args.out or DEFAULT_OUT)
    config = DemoConfig(
        out=out,
        train=train_cfg,
        reuse=args.reuse is not None,
        frames=args.frames,
        replay_frames=args.replay_frames,
        udp_port=args.udp_port,
        min_score=args.min_score,
        progress=not args.quiet,
        shipped=shipped,
    )
    result = run_demo(config, say=lambda line: print(line, flush=True))
    print_summary(result.summary, result.config, result.out, result.stream)
    if result.interrupted:
        return interrupted(PROG, f"the stream was stopped; stream again with --reuse {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
