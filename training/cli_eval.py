"""``deeperradar-eval``: 3D AP@0.5 (and BEV AP) of a checkpoint on a split, as JSON.

Evaluates the deploy-time model (the design module's hard mask) on the frames the checkpoint's
own data config describes; ``--dump-preds`` writes one JSON line per frame with predictions,
ground truth in the radar frame and its ignore flags, so anyone can recompute the AP under
either protocol (``training.eval.preds.ap_from_dump``); a model with the velocity head adds
its velocity metrics (``training.eval.velocity``) to the JSON and the velocities to the dump
(``velocity_from_dump``). Cars that no sensor could observe
(``Sample.ignore``) are scored as KITTI's DontCare by default; ``--ignored miss`` is the
earlier protocol, where every car counts. RADIal's recordings carry no flags (all False).

A checkpoint with a Tx design (``--tx-mode`` other than ``all``) deploys to a radar that
transmits only its kept Tx, so by default it is evaluated on frames simulated with only those
Tx (decoded as the runtime decodes them); ``--tx-frames all`` evaluates it on frames of every
Tx instead (the training data, its hard Tx mask applied). RADIal's recordings had every Tx
transmitting: a Tx-design checkpoint on RADIal needs ``--tx-frames all``.
``--condition NAME`` evaluates on the frames of that condition (``training.data.conditions``,
or ``mixed``: each in turn) instead of the run's own, e.g. a model trained in clear weather
on fog.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
from collections.abc import Iterator
from dataclasses import replace
from pathlib import Path
from typing import Any

from deeperradar.hwconfig.cli_common import OneLineParser, add_version_flag, fail, guarded
from deeperradar.hwconfig.errors import DeeperRadarError

from .choices import DATA_CONDITIONS
from .eval.ap import IGNORE_MODES, PRED_DIM, PROTOCOLS
from .eval.preds import FramePredictions, write_predictions
from .provenance import provenance

PROG = "deeperradar-eval"


def build_parser() -> argparse.ArgumentParser:
    ap = OneLineParser(prog=PROG, description=__doc__.splitlines()[0])
    ap.add_argument("checkpoint", type=Path)
    ap.add_argument("--split", default="test", choices=("train", "val", "test"))
    ap.add_argument("--n-frames", type=int, default=None, help="default: the run's split size")
    ap.add_argument("--protocol", default="coco", choices=PROTOCOLS)
    ap.add_argument(
        "--ignored",
        default="dontcare",
        choices=IGNORE_MODES,
        help="unobservable cars: dontcare (neither hit nor miss; default) or miss (old protocol)",
    )
    ap.add_argument("--out", type=Path, required=True, help="metrics JSON")
    ap.add_argument("--dump-preds", type=Path, default=None, help="predictions JSONL")
    ap.add_argument("--cache-dir", type=Path, default=None, help="frame cache directory")
    ap.add_argument("--profile", default=None, help="refuse a checkpoint of another profile")
    ap.add_argument(
        "--condition",
        choices=DATA_CONDITIONS,
        default=argparse.SUPPRESS,  # the checkpoint's data config owns the default
        help="evaluate on the frames of this condition (default: the run's own)",
    )
    ap.add_argument(
        "--tx-frames",
        default="kept",
        choices=("kept", "all"),
        help="a checkpoint with a Tx design: evaluate on frames where only its kept Tx "
        "transmit (kept; default, what its radar delivers) or where every Tx does (all); "
        "a checkpoint without one always sees every Tx",
    )
    return add_version_flag(ap)


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=logging.WARNING)
    return guarded(PROG, lambda: _evaluate(args))


def _evaluate(args: argparse.Namespace) -> int:
    from .checkpoint import load_checkpoint  # torch: after the flags, so --help is instant
    from .eval.rescore import dataset_spec
    from .predict import evaluate_model
    from .splits import load_split, read_test_outside_experiment

    try:
        ck = load_checkpoint(args.checkpoint, profile=args.profile)
        cfg = ck.config
        if args.n_frames is not None:
            if args.n_frames < 1:
                raise DeeperRadarError(f"--n-frames must be >= 1, got {args.n_frames}")
            key = {"train": "n_train", "val": "n_val", "test": "n_test"}[args.split]
            cfg = replace(cfg, data=replace(cfg.data, **{key: args.n_frames}))
        if hasattr(args, "condition"):
            cfg = replace(cfg, data=replace(cfg.data, condition=args.condition))
        cache = args.cache_dir or args.checkpoint.parent / "cache"
        tx = ck.model.selected_tx() if uses_tx_subset(ck.model, args.tx_frames) else None
        if tx is not None and cfg.data.source != "synthetic":
            raise DeeperRadarError(
                f"the checkpoint runs Tx {tx}, and {cfg.data.source} recordings had every Tx "
                "transmitting: pass --tx-frames all to evaluate it on them"
            )
        run = args.checkpoint.parent.name
        if args.split == "test":  # the test split is sealed: one logged read, by request
            log_path = args.checkpoint.parent / "access.jsonl"
            why = "deeperradar-eval --split test"
            if hasattr(args, "condition"):  # the log says which condition's frames were read
                why += f" --condition {args.condition}"
            frames = read_test_outside_experiment(cfg, ck.profile, cache, run, log_path, why, tx=tx)
        else:
            frames = load_split(cfg, ck.profile, args.split, "report", cache, run, tx=tx)
        metrics, preds = evaluate_model(
            ck.model, frames, protocol=args.protocol, ignored=args.ignored
        )
        spec = dataset_spec(cfg, args.split)
        metrics.update(
            checkpoint=str(args.checkpoint),
            split=args.split,
            step=ck.step,
            tx=frames.meta.get("tx"),  # the Tx the frames' radar ran (None: all)
            dataset=None if spec is None else spec.to_json(),  # what rescoring regenerates
            provenance=provenance(),  # the code, versions, CPU and threads that scored it
        )
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(metrics, indent=1))
        if args.dump_preds is not None:
            write_predictions(args.dump_preds, _dump_frames(preds, frames))
    except OSError as err:
        return fail(PROG, err)
    keys = ("ap3d", "ap3d_0_50", "ap3d_50_100", "apbev", "ignored", "n_ignored")
    summary = {k: metrics[k] for k in keys}
    if "velocity" in metrics:
        summary["velocity"] = {k: metrics["velocity"][k] for k in VELOCITY_SUMMARY}
    print(json.dumps(summary))
    return 0


VELOCITY_SUMMARY = ("ap3d_vel", "err2d_median", "err2d_p90", "err_radial_median", "err_radial_p90")


def _dump_frames(preds: list[Any], frames: Any) -> Iterator[FramePredictions]:
    """The dump's lines: boxes (8 columns), with the velocities where the model has them."""
    from .predict import velocity_truth

    truth = velocity_truth(frames)
    for i, (p, g, ig) in enumerate(zip(preds, frames.boxes, frames.ignore, strict=True)):
        if p.shape[1] > PRED_DIM and truth is not None:
            yield FramePredictions(i, p[:, :PRED_DIM], g, ig, p[:, PRED_DIM:], truth[i])
        else:
            yield FramePredictions(i, p[:, :PRED_DIM], g, ig)


def uses_tx_subset(model: Any, tx_frames: str) -> bool:
    """Whether the evaluation frames transmit only the model's kept Tx (``--tx-frames``)."""
    return tx_frames == "kept" and model.mimo_tx is not None and model.frontend is not None


if __name__ == "__main__":
    sys.exit(main())
