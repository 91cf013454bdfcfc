"""Rescore an old prediction dump of simulated frames with the ignore flags regenerated.

    python -m deeperradar.training.eval.cli_rescore DUMP --out DUMP2 --spec SPEC.json [--split S]
    python -m deeperradar.training.eval.cli_rescore DUMP --out DUMP2 \\
        --profile mini --seed 0 --split test [--preset realistic] [--start 0]

``SPEC.json`` is any JSON that :func:`~deeperradar.training.eval.rescore.dataset_from_json`
reads (a spec, ``deeperradar-eval``'s metrics, a run record with its training config).
Writes ``DUMP2`` (the same frames with an ``"ignore"`` list per line; ``.gz`` compresses) and
prints the AP under both protocols (``dontcare`` and ``miss``) with the ignored cars per band.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from deeperradar.hwconfig.cli_common import OneLineParser, add_version_flag, guarded
from deeperradar.hwconfig.errors import ConfigError, DataError

from .ap import IGNORE_MODES, evaluate
from .preds import read_predictions, write_predictions
from .rescore import DumpDataset, attach_ignore, dataset_from_json

PROG = "deeperradar.training.eval.cli_rescore"
_KEYS = ("ap3d", "ap3d_0_50", "ap3d_50_100", "apbev", "apbev_0_50", "apbev_50_100")


def build_parser() -> argparse.ArgumentParser:
    ap = OneLineParser(prog=PROG, description=__doc__.splitlines()[0])
    ap.add_argument("dump", type=Path, help="prediction dump without ignore flags")
    ap.add_argument("--out", type=Path, required=True, help="the dump with the flags")
    ap.add_argument("--spec", type=Path, default=None, help="JSON naming the dataset")
    ap.add_argument("--profile", default=None)
    ap.add_argument("--seed", type=int, default=None, help="the data seed")
    ap.add_argument("--split", default=None, choices=("train", "val", "test"))
    ap.add_argument("--preset", default=None, help="scene preset (default realistic)")
    ap.add_argument("--start", type=int, default=None, help="dataset index of frame id 0")
    ap.add_argument("--radial-layouts", action="store_true", default=None)
    return add_version_flag(ap)


def _spec(args: argparse.Namespace) -> DumpDataset:
    fields: dict[str, object] = {}
    if args.spec is not None:
        try:
            obj = json.loads(args.spec.read_text(encoding="utf-8"))
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
            raise ConfigError(f"cannot read the dataset spec {args.spec}: {err}") from err
        fields = dataset_from_json(obj, split=args.split).to_json()
    flags = {
        "profile": args.profile,
        "seed": args.seed,
        "split": args.split,
        "preset": args.preset,
        "start": args.start,
        "radial_layouts": args.radial_layouts,
    }
    fields.update({k: v for k, v in flags.items() if v is not None})
    return dataset_from_json(fields)


def _rescore(args: argparse.Namespace) -> int:
    spec = _spec(args)
    frames = read_predictions(args.dump)
    if any(f.ignore is not None for f in frames):
        raise DataError(f"{args.dump} already carries ignore flags")
    flagged = attach_ignore(frames, spec)
    write_predictions(args.out, flagged)
    preds, gts = [f.pred for f in flagged], [f.gt for f in flagged]
    ignore = [np.asarray(f.ignore, dtype=bool) for f in flagged]  # attach_ignore set each
    report: dict[str, object] = {"dump": str(args.out), "n_frames": len(flagged)}
    report["dataset"] = spec.to_json()
    for mode in IGNORE_MODES:
        m = evaluate(preds, gts, ignore=ignore, ignored=mode)
        counts = {k: m[k] for k in m if k.startswith(("n_gt", "n_ignored"))}
        report[mode] = {**{k: m[k] for k in _KEYS}, **counts}
    print(json.dumps(report, indent=1))
    return 0


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return guarded(PROG, lambda: _rescore(args))


if __name__ == "__main__":
    sys.exit(main())
