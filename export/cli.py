"""``deeperradar-export CHECKPOINT --out DIR [--n-rx N | --rx 0,3,...] [--n-tx N | --tx 0,3,...]
[--int8] [--sign-key K | --signer CMD --signer-pub PUB]``.

Parses the flags into an ``ExportConfig`` and calls ``run_export``; a project error is one
line on stderr and exit status 2, never a traceback. The exporter (torch, onnx) is imported
only after the flags are parsed: ``--help`` is instant, and the lean install refuses in one
line naming the ``[train]`` extra.
"""

from __future__ import annotations

import argparse
import json
import logging
from pathlib import Path

from deeperradar.hwconfig.cli_common import (
    OneLineParser,
    add_old_spelling,
    add_version_flag,
    guarded,
)
from deeperradar.runtime.manifest import STACKS

from .cli_signing import add_signing_arguments, signing_from_args

PROG = "deeperradar-export"


def build_parser() -> argparse.ArgumentParser:
    ap = OneLineParser(
        prog=PROG,
        description="Export a training checkpoint to ONNX + manifest + radar channel config.",
    )
    ap.add_argument("checkpoint", type=Path, help="training checkpoint (checkpoint.pt)")
    ap.add_argument("--out", type=Path, required=True, help="export directory to write")
    pick = ap.add_mutually_exclusive_group()
    n_r = pick.add_argument("--n-r", type=int, help="keep the top n_R receivers by learned score")
    add_old_spelling(pick, "--n-rx", n_r)
    pick.add_argument("--rx", help="keep exactly these receivers, e.g. 0,3,7")
    pick_tx = ap.add_mutually_exclusive_group()
    pick_tx.add_argument(
        "--n-tx",
        type=int,
        help="keep the top-N transmitters by learned score, as a DDM-decodable set "
        "(default: the checkpoint's Tx design; every Tx for a checkpoint without one)",
    )
    pick_tx.add_argument(
        "--tx", help="keep exactly these transmitters, e.g. 0,3,7 (refused if not decodable)"
    )
    ap.add_argument("--stack", choices=STACKS, help="the stack to export (must be the model's)")
    ap.add_argument("--int8", action="store_true", help="INT8 static quantisation")
    ap.add_argument("--force", action="store_true", help="replace a non-empty --out")
    ap.add_argument("--verify-frames", type=int, default=8, help="ORT vs PyTorch frames")
    ap.add_argument("--ap-frames", type=int, default=32, help="held-out frames for the AP check")
    ap.add_argument("--calib-frames", type=int, default=16, help="INT8 calibration frames")
    ap.add_argument(
        "--int8-min-score",
        type=float,
        default=None,
        help="the INT8 gate compares boxes scoring at least this (the deployment's threshold; "
        "default: the gate's own, export.int8_gate.Int8Gate.min_score)",
    )
    ap.add_argument("--threads", type=int, default=1, help="ONNX Runtime threads")
    ap.add_argument(
        "--manifest-schema",
        type=int,
        choices=(2, 3),
        help="manifest schema to write: 3 (the newest, default) or 2 for runtimes that read "
        "the kept count as n_rx",
    )
    add_signing_arguments(ap)
    ap.add_argument("--quiet", action="store_true", help="only errors and the summary")
    return add_version_flag(ap)


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(
        level=logging.WARNING if args.quiet else logging.INFO,
        format="%(levelname)s %(name)s: %(message)s",
    )
    # the exporter's own chatter (optional torchvision ops, IR pass notes) is not ours to show
    for noisy in ("torch.onnx", "onnx_ir", "onnxscript"):
        logging.getLogger(noisy).setLevel(logging.ERROR)
    return guarded(PROG, lambda: _export(args), interrupt_note="nothing was written")


def _export(args: argparse.Namespace) -> int:
    from .exporter import ExportConfig, run_export  # torch and onnx: the [train] extra
    from .int8_gate import Int8Gate
    from .select import parse_rx_list

    config = ExportConfig(
        checkpoint=args.checkpoint,
        out=args.out,
        n_r=args.n_r,
        rx=None if args.rx is None else tuple(parse_rx_list(args.rx)),
        n_tx=args.n_tx,
        tx=None if args.tx is None else tuple(parse_rx_list(args.tx, "--tx")),
        stack=args.stack,
        int8=args.int8,
        force=args.force,
        verify_frames=args.verify_frames,
        ap_frames=args.ap_frames,
        calib_frames=args.calib_frames,
        threads=args.threads,
        manifest_schema=args.manifest_schema,
        signing=signing_from_args(args),
        int8_gate=Int8Gate()
        if args.int8_min_score is None
        else Int8Gate(min_score=args.int8_min_score),
    )
    result = run_export(config)
    m, man = result.metrics, result.manifest
    summary = {
        "out": str(result.out),
        "stack": man.stack,
        "rx": list(man.active_rx),
        "tx": list(man.channels.tx),
        "n_tx": len(man.channels.tx),
        "max_velocity_mps": m["tx_choice"]["max_velocity_mps"],  # of the Tx set's DDM code
        "precision": man.precision,
        "sha256": man.onnx.sha256,
        "signed": args.sign_key is not None or args.signer is not None,
        "agreement": m["agreement"],  # the shipped graph's: fp32 vs PyTorch, INT8 vs fp32
        "ap3d_torch": m["ap_torch"]["ap3d"],
        "ap3d_onnx": m["ap_onnx"]["ap3d"],  # the shipped graph's, at its precision
    }
    if man.precision == "int8":
        summary["ap_gap_int8"] = m["ap_gap_int8"]
    print(json.dumps(summary))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
