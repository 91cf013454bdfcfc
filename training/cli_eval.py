"""``deeperradar-eval``: 3D AP@0.5 (and BEV AP) of a checkpoint on a split, as JSON.

Evaluates the deploy-time model (the design module's hard mask) on the frames the checkpoint's
own data config describes; ``--dump-preds`` writes one JSON line per frame with predictions and
ground truth in the radar frame, so anyone can recompute the AP (``training.eval.preds``).
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
from dataclasses import replace
from pathlib import Path

from deeperradar.hwconfig.cli_common import add_version_flag, fail, guarded
from deeperradar.hwconfig.errors import DeeperRadarError

from .eval.ap import PROTOCOLS
from .eval.preds import FramePredictions, write_predictions

PROG = "deeperradar-eval"


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog=PROG, description=__doc__.splitlines()[0])
    ap.add_argument("checkpoint", type=Path)
    ap.add_argument("--split", default="test", choices=("train", "val", "test"))
    ap.add_argument("--n-frames", type=int, default=None, help="default: the run's split size")
    ap.add_argument("--protocol", default="coco", choices=PROTOCOLS)
    ap.add_argument("--out", type=Path, required=True, help="metrics JSON")
    ap.add_argument("--dump-preds", type=Path, default=None, help="predictions JSONL")
    ap.add_argument("--cache-dir", type=Path, default=None, help="frame cache directory")
    ap.add_argument("--profile", default=None, help="refuse a checkpoint of another profile")
    return add_version_flag(ap)


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=logging.WARNING)
    return guarded(PROG, lambda: _evaluate(args))


def _evaluate(args: argparse.Namespace) -> int:
    from .checkpoint import load_checkpoint  # torch: after the flags, so --help is instant
    from .predict import evaluate_model
    from .selection import frames_for

    try:
        ck = load_checkpoint(args.checkpoint, profile=args.profile)
        cfg = ck.config
        if args.n_frames is not None:
            if args.n_frames < 1:
                raise DeeperRadarError(f"--n-frames must be >= 1, got {args.n_frames}")
            key = {"train": "n_train", "val": "n_val", "test": "n_test"}[args.split]
            cfg = replace(cfg, data=replace(cfg.data, **{key: args.n_frames}))
        cache = args.cache_dir or args.checkpoint.parent / "cache"
        frames = frames_for(cfg, ck.profile, args.split, cache)
        metrics, preds = evaluate_model(ck.model, frames, protocol=args.protocol)
        metrics.update(checkpoint=str(args.checkpoint), split=args.split, step=ck.step)
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(metrics, indent=1))
        if args.dump_preds is not None:
            write_predictions(
                args.dump_preds,
                (
                    FramePredictions(i, p, g)
                    for i, (p, g) in enumerate(zip(preds, frames.boxes, strict=True))
                ),
            )
    except OSError as err:
        return fail(PROG, err)
    print(json.dumps({k: metrics[k] for k in ("ap3d", "ap3d_0_50", "ap3d_50_100", "apbev")}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
