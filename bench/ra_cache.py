"""Benchmark of the RA-map cache: training frames/s of fixed-mask runs with and without it.

A fixed Rx mask (a heuristic layout, or a learned design in the recipe's hard phase) makes the
radar front-end a per-frame constant; ``deeperradar-train`` then reads each frame's RA map from
a cache built once (``training.ra_cache``) instead of decoding and beamforming the cube at every
step (``--no-ra-cache`` turns it off). Each case trains the same short run through the real CLI
(one process, one thread, batch 8, width 16) on one shared frame cache, cached and plain
interleaved ``--repeats`` times; the table gives the median rate of each and their ratio, so
the ratio holds on this machine whatever its load (absolute rates do not transfer).

Usage: python bench/ra_cache.py [--steps 40] [--repeats 3] [--out bench/results]
Writes bench/results/ra_cache.json and bench/results/ra_cache.md.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
from pathlib import Path
from typing import Any

from record import provenance, write_results
from train import measure

CASES = (("R", "3"), ("R+C", "3"), ("R+C", "16"))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=40)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--out", type=Path, default=Path("bench/results"))
    args = ap.parse_args()
    rows: list[dict[str, Any]] = []
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        for stack, n_r in CASES:
            flags = ("--mode", "heuristic", "--n-r", n_r, "--width", "16")
            rates: dict[str, list[float]] = {"cached": [], "plain": []}
            for i in range(args.repeats):
                for kind, extra in (("cached", ()), ("plain", ("--no-ra-cache",))):
                    tag = f"-{n_r}-{kind}-{i}"
                    rate = measure(
                        stack, args.steps, work / "cache", work, 1, 1, flags + extra, tag
                    )
                    rates[kind].append(rate)
            cached, plain = statistics.median(rates["cached"]), statistics.median(rates["plain"])
            rows.append(
                {
                    "stack": stack,
                    "n_r": int(n_r),
                    "cached": cached,
                    "plain": plain,
                    "ratio": cached / plain,
                    "rates": rates,
                }  # fmt: skip
            )
            print(f"{stack} n_R {n_r}: {cached:.1f} / {plain:.1f} frames/s", flush=True)
    lines = [
        "| stack | n_R | with the RA-map cache | front-end every step | ratio | each run, cached "
        "/ plain |",
        "|---|---|---|---|---|---|",
    ]
    for r in rows:
        spread = " / ".join(
            ", ".join(f"{v:.0f}" for v in r["rates"][k]) for k in ("cached", "plain")
        )
        lines.append(
            f"| {r['stack']} | {r['n_r']} | {r['cached']:.1f} | {r['plain']:.1f} "
            f"| {r['ratio']:.2f}x | {spread} |"
        )
    table = "\n".join(lines) + "\n"
    print(table)
    doc = {
        "provenance": provenance(threads=1),
        **{"steps": args.steps, "repeats": args.repeats, "batch": 8, "profile": "mini"},
        "rows": rows,
    }
    load = doc["provenance"].get("load_average")
    md = (
        "Training frames/s of fixed-mask runs on `mini` (heuristic layout, batch 8, width 16, "
        f"one thread; median of {args.repeats} interleaved runs; `python bench/ra_cache.py`; "
        f"load average {load} at the end: a ratio is trusted only where each run's rates do "
        "not overlap)\n\n"
    )
    write_results("ra_cache", doc, md + table, args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
