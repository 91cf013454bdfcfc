"""Train the reconstruction task (paper Q1): design module + U-Net, one run per invocation.

``deeperradar-recon --mode learned --n-r 5 --steps 300 --out runs/recon``: builds (or
reuses) a cache of range-Doppler cubes and full-array RA maps (.npz), trains, and writes
``checkpoint.pt`` (plain dicts and tensors: ``torch.load(..., weights_only=True)``) and
``metrics.json``. This module only parses flags into a ``ReconTrainConfig``; the loop,
evaluation and checkpoints live in ``training.recon_loop``.
"""

from __future__ import annotations

import argparse
import json
import logging
from dataclasses import fields
from pathlib import Path

from deeperradar.hwconfig.cli_common import (
    OneLineParser,
    add_old_spelling,
    add_version_flag,
    guarded,
)

from .choices import MODES
from .recon_config import ReconTrainConfig

PROG = "deeperradar-recon"
DEFAULTS = {f.name: f.default for f in fields(ReconTrainConfig)}  # no instance: no torch


# --------------------------------------------------------------------------- CLI
def build_parser() -> argparse.ArgumentParser:
    ap = OneLineParser(prog=PROG, description=__doc__.split("\n")[0])
    add_version_flag(ap)
    d = DEFAULTS
    ap.add_argument("--profile", default=d["profile"])
    ap.add_argument("--mode", choices=MODES, default=d["mode"])
    n_r = ap.add_argument("--n-r", type=float, default=None, help="fixed n_R, or initial kappa")
    add_old_spelling(ap, "--n-rx", n_r)
    ap.add_argument("--layout", type=int, default=d["layout"], help="heuristic pool index 0..8")
    ap.add_argument("--lambda", dest="lam", type=float, default=d["lam"])
    ap.add_argument("--straight-through", action="store_true")
    for f in fields(ReconTrainConfig):
        flag = "--" + f.name.replace("_", "-")
        if f.name in {"profile", "mode", "n_r", "layout", "lam", "straight_through"}:
            continue
        ap.add_argument(flag, type=type(d[f.name]), default=d[f.name])
    ap.add_argument("--out", type=Path, default=Path("runs/recon"))
    ap.add_argument("--cache-dir", type=Path, default=None, help="default: --out")
    ap.add_argument("--quiet", action="store_true", help="no progress bar")
    return ap


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    return guarded(PROG, lambda: _train(args))


def _train(args: argparse.Namespace) -> int:
    values = {f.name: getattr(args, f.name) for f in fields(ReconTrainConfig)}
    if args.mode != "budget" and values["n_r"] is not None:
        values["n_r"] = int(values["n_r"])
    cfg = ReconTrainConfig(**values)
    from .recon_loop import train  # torch: after the flags (--help stays fast)

    metrics = train(cfg, args.out, args.cache_dir or args.out, progress=not args.quiet)
    print(json.dumps({k: v for k, v in metrics.items()}, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
