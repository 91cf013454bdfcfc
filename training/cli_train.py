"""``deeperradar-train``: train the MIMO design module + fusion detector (one run).

Flags become a frozen :class:`~deeperradar.training.config.TrainConfig`; the run lives in
``--out`` (checkpoint.pt, metrics.jsonl, metrics.json) and continues after a kill with
``--resume``. Multi-process data parallel: ``torchrun --nproc-per-node 2 -m
deeperradar.training.cli_train ...`` (gloo on CPU, NCCL on GPUs).
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
from dataclasses import fields
from pathlib import Path
from typing import Any

from deeperradar.hwconfig.cli_common import (
    OneLineParser,
    add_old_spelling,
    add_version_flag,
    fail,
    interrupted,
)
from deeperradar.hwconfig.errors import DeeperRadarError
from deeperradar.hwconfig.profile import DEFAULT_PROFILE

from .choices import DATA_CONDITIONS, DATA_SOURCES, DEVICES, METHODS, MODES, STACKS
from .config import LR_SCHEDULES, DataConfig, TrainConfig

# The run's defaults from the dataclasses' fields: building a TrainConfig would import the
# model (torch), and --help must not.
DEFAULTS: dict[str, Any] = {f.name: f.default for f in fields(TrainConfig)}
DATA_DEFAULTS = DataConfig()


def build_parser() -> argparse.ArgumentParser:
    ap = OneLineParser(prog="deeperradar-train", description=__doc__.splitlines()[0])
    ap.add_argument("--profile", default=DEFAULT_PROFILE, help="radar profile name or TOML path")
    ap.add_argument("--stack", default="R+C", choices=STACKS)
    ap.add_argument("--mode", default="budget", choices=MODES, help="design module mode")
    n_r = ap.add_argument(
        "--n-r",
        type=int,
        default=None,
        help="fixed n_R (heuristic, learned); the initial budget in budget mode",
    )
    add_old_spelling(ap, "--n-rx", n_r)
    ap.add_argument("--layout", type=int, default=0, help="heuristic pool index 0..8")
    ap.add_argument("--lam", type=float, default=5e-4, help="lambda of the lambda * kappa term")
    ap.add_argument("--straight-through", action="store_true")
    ap.add_argument(
        "--tx-mode",
        default="all",
        choices=("all", *MODES),
        help="Tx design module mode (all: every Tx transmits, no Tx design)",
    )
    ap.add_argument(
        "--n-tx", type=int, default=None, help="fixed n_T (heuristic, learned); budget: initial"
    )
    ap.add_argument("--tx-layout", type=int, default=0, help="heuristic Tx pool index 0..8")
    ap.add_argument("--tx-lam", type=float, default=5e-4, help="lambda of the Tx budget term")
    ap.add_argument("--width", type=int, default=16, help="detector feature width")
    ap.add_argument(
        "--velocity",
        action="store_true",
        help="velocity head: each box also regresses its velocity over ground (vx, vy)",
    )
    ap.add_argument("--method", default="gap", choices=METHODS, help="DDM decoding")
    ap.add_argument("--data", default="synthetic", choices=DATA_SOURCES)
    ap.add_argument("--radial-root", default=None, help="RADIal download (with --data radial)")
    ap.add_argument("--radial-labels", default=None, help="RADIal 3D label CSV")
    ap.add_argument(
        "--radial-layouts",
        action="store_true",
        help="synthetic scenes laid out from the real RADIal labels",
    )
    ap.add_argument(
        "--condition",
        choices=DATA_CONDITIONS,
        default=argparse.SUPPRESS,  # the config owns the default
        help="simulated weather, road and light of every split, or mixed: each in turn "
        f"({DATA_DEFAULTS.condition})",
    )
    ap.add_argument("--n-train", type=int, default=DATA_DEFAULTS.n_train)
    ap.add_argument("--n-test", type=int, default=DATA_DEFAULTS.n_test)
    ap.add_argument("--data-seed", type=int, default=0)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--steps", type=int, default=DEFAULTS["steps"])
    ap.add_argument("--batch-size", type=int, default=DEFAULTS["batch_size"])
    ap.add_argument("--lr", type=float, default=DEFAULTS["lr"])
    ap.add_argument("--lr-mimo", type=float, default=DEFAULTS["lr_mimo"])
    ap.add_argument("--tau-start", type=float, default=DEFAULTS["tau_start"])
    ap.add_argument("--tau-end", type=float, default=DEFAULTS["tau_end"])
    ap.add_argument("--weight-decay", type=float, default=DEFAULTS["weight_decay"])
    ap.add_argument("--n-val", type=int, default=DATA_DEFAULTS.n_val, help="validation frames")
    recipe = ap.add_argument_group("recipe (training.recipe)")
    recipe.add_argument("--lr-warmup", type=int, default=DEFAULTS["lr_warmup"], help="steps")
    recipe.add_argument(
        "--lr-schedule", default=DEFAULTS["lr_schedule"], choices=LR_SCHEDULES, help="after warm-up"
    )
    recipe.add_argument(
        "--lr-final", type=float, default=DEFAULTS["lr_final"], help="cosine end, x --lr"
    )
    recipe.add_argument(
        "--val-every", type=int, default=DEFAULTS["val_every"], help="validation AP every N steps"
    )
    recipe.add_argument(
        "--keep-best", action="store_true", help="end on the best validation step's weights"
    )
    recipe.add_argument(
        "--mimo-warmup",
        type=int,
        default=DEFAULTS["mimo_warmup"],
        help="steps the detector trains before the design module moves",
    )
    recipe.add_argument(
        "--hard-steps",
        type=int,
        default=DEFAULTS["hard_steps"],
        help="last steps on the deployed hard mask",
    )
    recipe.add_argument(
        "--anneal-noise", action="store_true", help="shrink the design's score noise with tau"
    )
    ap.add_argument("--checkpoint-every", type=int, default=DEFAULTS["checkpoint_every"])
    ap.add_argument("--log-every", type=int, default=DEFAULTS["log_every"])
    ap.add_argument("--device", default="cpu", help=f"one of {DEVICES}")
    ap.add_argument("--threads", type=int, default=None, help="torch intra-op threads")
    ap.add_argument("--workers", type=int, default=1, help="processes simulating the frame cache")
    ap.add_argument("--out", type=Path, required=True, help="run directory")
    ap.add_argument("--cache-dir", type=Path, default=None, help="frame cache (default OUT/cache)")
    ap.add_argument("--resume", action="store_true", help="continue the run in --out")
    ap.add_argument(
        "--no-ra-cache",
        action="store_true",
        help="run the radar front-end at every step even while the masks are fixed",
    )
    ap.add_argument("--quiet", action="store_true", help="no progress bar")
    return add_version_flag(ap)


def config_from_args(args: argparse.Namespace) -> TrainConfig:
    """The frozen run configuration the flags describe (validated on construction)."""
    from .data.camera import CameraConfig
    from .detector import DetectorConfig
    from .frontend import FrontendConfig
    from .mimo import MimoConfig
    from .model import ModelConfig

    fixed = args.mode != "budget"
    if fixed and args.n_r is None:
        raise DeeperRadarError(f"--mode {args.mode} needs --n-r")
    mimo = MimoConfig(
        mode=args.mode,
        n_active=args.n_r,
        layout=args.layout,
        lam=args.lam,
        straight_through=args.straight_through,
        anneal_noise=args.anneal_noise,
    )
    mimo_tx = None
    if args.tx_mode != "all":
        if args.tx_mode != "budget" and args.n_tx is None:
            raise DeeperRadarError(f"--tx-mode {args.tx_mode} needs --n-tx")
        mimo_tx = MimoConfig(
            mode=args.tx_mode,
            n_active=args.n_tx,
            layout=args.tx_layout,
            lam=args.tx_lam,
            kappa_min=1.0,
            straight_through=args.straight_through,
            anneal_noise=args.anneal_noise,
        )
    elif args.n_tx is not None:
        raise DeeperRadarError("--n-tx needs --tx-mode heuristic, learned or budget")
    camera = CameraConfig()
    model = ModelConfig(
        detector=DetectorConfig(
            stack=args.stack,
            width=args.width,
            image_size=(camera.height, camera.width),
            velocity=args.velocity,
        ),
        mimo=mimo,
        frontend=FrontendConfig(method=args.method),
        camera=camera,
        mimo_tx=mimo_tx,
    )
    data = DataConfig(
        source=args.data,
        n_train=args.n_train,
        n_val=args.n_val,
        n_test=args.n_test,
        data_seed=args.data_seed,
        radial_layouts=args.radial_layouts,
        radial_root=args.radial_root,
        radial_labels=args.radial_labels,
        **({"condition": args.condition} if hasattr(args, "condition") else {}),
    )
    return TrainConfig(
        profile=args.profile,
        model=model,
        data=data,
        steps=args.steps,
        batch_size=args.batch_size,
        lr=args.lr,
        lr_mimo=args.lr_mimo,
        tau_start=args.tau_start,
        tau_end=args.tau_end,
        seed=args.seed,
        device=args.device,
        checkpoint_every=args.checkpoint_every,
        log_every=args.log_every,
        weight_decay=args.weight_decay,
        lr_warmup=args.lr_warmup,
        lr_schedule=args.lr_schedule,
        lr_final=args.lr_final,
        val_every=args.val_every,
        keep_best=args.keep_best,
        mimo_warmup=args.mimo_warmup,
        hard_steps=args.hard_steps,
    )


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(
        level=logging.WARNING if args.quiet else logging.INFO,
        format="%(levelname)s %(name)s: %(message)s",
    )
    try:
        if args.threads is not None:
            if args.threads < 1:
                raise DeeperRadarError(f"--threads must be >= 1, got {args.threads}")
            import torch

            torch.set_num_threads(args.threads)
        cfg = config_from_args(args)
        from .loop import train

        result = train(
            cfg,
            args.out,
            args.cache_dir,
            resume=args.resume,
            progress=not args.quiet,
            workers=args.workers,
            ra_cache=not args.no_ra_cache,
        )
    except DeeperRadarError as err:
        return fail("deeperradar-train", err)
    except KeyboardInterrupt:
        return interrupted("deeperradar-train", "resume with --resume")
    m = result.metrics
    summary = {"checkpoint": str(result.checkpoint), "mimo": m.get("mimo")}
    if "test" in m:
        summary["test"] = {k: m["test"][k] for k in ("ap3d", "ap3d_0_50", "ap3d_50_100", "apbev")}
    print(json.dumps(summary))
    return 0


if __name__ == "__main__":
    sys.exit(main())
