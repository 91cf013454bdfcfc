"""Benchmark of training throughput (frames/s) per stack on ``mini``: 1 process vs 2 DDP processes.

Each configuration trains the same short run through the real CLI (``deeperradar-train``; the
DDP one under ``torchrun --nproc-per-node 2``, gloo, one thread per process) on one shared
frame cache, and the rate is taken between the first and the last log line, so start-up,
frame loading and the first (slower) steps are left out. Both are measured in one run, so their
ratio holds on this machine whatever its load; absolute numbers do not transfer.

Usage: python bench/train.py [--steps 40] [--stacks R,R+C,...] [--out bench/results]
Writes bench/results/train.json and bench/results/train.md.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any

from record import provenance, write_results

from deeperradar.training.detector import STACKS

COMMON = ["--n-train", "64", "--n-test", "0", "--batch-size", "8", "--quiet", "--log-every", "5"]


def _rate(run: Path) -> float:
    recs = [json.loads(ln) for ln in (run / "metrics.jsonl").read_text().splitlines()]
    first, last = recs[0], recs[-1]
    frames = (last["step"] - first["step"]) * 8
    return frames / (last["elapsed_s"] - first["elapsed_s"])


def measure(
    stack: str,
    steps: int,
    cache: Path,
    work: Path,
    world: int,
    threads: int,
    extra: tuple[str, ...] = (),
    tag: str = "",
) -> float:
    """frames/s of one short ``deeperradar-train`` run (``extra``: more flags; ``tag`` names
    its run directory)."""
    env = dict(os.environ, OMP_NUM_THREADS=str(threads), MKL_NUM_THREADS=str(threads))
    out = work / f"{stack.replace('+', '')}-w{world}-t{threads}{tag}"
    args = [
        *extra,
        *COMMON,
        "--stack",
        stack,
        "--steps",
        str(steps),
        "--cache-dir",
        str(cache),
        "--out",
        str(out),
        "--threads",
        str(threads),
    ]
    if world == 1:
        cmd = [sys.executable, "-m", "deeperradar.training.cli_train", *args]
    else:
        cmd = [
            sys.executable,
            "-m",
            "torch.distributed.run",
            "--standalone",
            "--nproc-per-node",
            str(world),
            "-m",
            "deeperradar.training.cli_train",
            *args,
        ]
    subprocess.run(cmd, check=True, env=env, stdout=subprocess.DEVNULL)
    return _rate(out)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=40)
    ap.add_argument("--stacks", default=",".join(STACKS))
    ap.add_argument("--out", type=Path, default=Path("bench/results"))
    args = ap.parse_args()
    rows: list[dict[str, Any]] = []
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        cache = work / "cache"
        for stack in args.stacks.split(","):
            one_1t = measure(stack, args.steps, cache, work, 1, 1)
            one_2t = measure(stack, args.steps, cache, work, 1, 2)
            two = measure(stack, args.steps, cache, work, 2, 1)
            rows.append(
                {
                    "stack": stack,
                    "one_process_1_thread": one_1t,
                    "one_process_2_threads": one_2t,
                    "ddp_2_processes_1_thread": two,
                    "ddp_over_1_thread": two / one_1t,
                    "ddp_over_2_threads": two / one_2t,
                }
            )
            print(f"{stack}: {one_1t:.1f} / {one_2t:.1f} / {two:.1f} frames/s", flush=True)
    lines = [
        "| stack | 1 proc, 1 thread | 1 proc, 2 threads | 2 DDP procs (gloo), 1 thread each "
        "| DDP / 1 thread | DDP / 2 threads |",
        "|---|---|---|---|---|---|",
    ]
    for r in rows:
        cells = [
            f"{r[k]:.1f}"
            for k in ("one_process_1_thread", "one_process_2_threads", "ddp_2_processes_1_thread")
        ]
        cells += [f"{r[k]:.2f}" for k in ("ddp_over_1_thread", "ddp_over_2_threads")]
        lines.append(f"| {r['stack']} | " + " | ".join(cells) + " |")
    table = "\n".join(lines) + "\n"
    print(table)
    doc = {
        "provenance": provenance(threads="1 and 2 per process (the table's columns)"),
        **{"steps": args.steps, "batch": 8, "profile": "mini", "width": 16, "rows": rows},
    }
    md = "Training throughput on `mini` (frames/s, batch 8, width 16; `python bench/train.py`)\n\n"
    write_results("train", doc, md + table, args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
