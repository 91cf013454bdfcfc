"""Benchmark of the detection evaluation (training.eval): AP of a test split and the IoU kernel.

A synthetic split of F frames, each with G cars and P predictions (G noisy detections of the
cars, the rest ghosts with lower scores), is evaluated end to end by ``evaluate`` under both
protocols; the rotated IoU of every prediction-GT pair of the split is timed batched in one
call (what ``evaluate`` does) and frame by frame (one ``iou_bev`` + ``iou_3d`` per frame), and
the polygon kernel alone on pairs that all overlap (so the circle pre-filter skips none);
and a paired bootstrap of the AP against a worse baseline (``bootstrap_ap``).
Times are the median (min) of the repeats in one run; ratios are against the batched IoU.

Usage: python bench/eval.py [--frames 500] [--preds 32] [--gts 5] [--repeats 7]
       [--draws 200] [--out bench/results]
Writes bench/results/eval.json and bench/results/eval.md and prints the Markdown table.
"""

from __future__ import annotations

import argparse
import os
import statistics
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
from record import provenance, write_results

from deeperradar.training.eval.ap import evaluate
from deeperradar.training.eval.bootstrap import bootstrap_ap
from deeperradar.training.eval.boxes3d import iou_3d, iou_bev, iou_pairs


def cars(rng: np.random.Generator, n: int) -> np.ndarray:
    """n car-sized boxes (n, 7) on a road 5-100 m ahead, 30 m wide."""
    centre = rng.uniform([5.0, -15.0], [100.0, 15.0], (n, 2))  # (n, 2)
    size = rng.uniform([1.7, 4.0, 1.4], [2.0, 4.8, 1.7], (n, 3))  # (n, 3) w, l, h
    yaw = rng.uniform(-np.pi, np.pi, n)  # (n,)
    return np.column_stack([centre, np.full(n, 0.75), size, yaw])


def split(frames: int, n_pred: int, n_gt: int, seed: int = 0) -> tuple[list, list]:
    rng = np.random.default_rng(seed)
    preds, gts = [], []
    for _ in range(frames):
        g = cars(rng, n_gt)  # (G, 7)
        found = g + rng.normal(0.0, 0.3, g.shape) * [1, 1, 0.1, 0, 0, 0, 0.1]  # (G, 7)
        boxes = np.concatenate([found, cars(rng, n_pred - n_gt)])  # (P, 7)
        scores = np.concatenate([rng.uniform(0.3, 1, n_gt), rng.uniform(0, 0.6, n_pred - n_gt)])
        preds.append(np.column_stack([scores, boxes]))
        gts.append(g)
    return preds, gts


def timed(fn: Callable[[], Any], repeats: int) -> tuple[float, float]:
    fn()  # warm-up
    ts = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    return 1e3 * statistics.median(ts), 1e3 * min(ts)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=500)
    ap.add_argument("--preds", type=int, default=32)
    ap.add_argument("--gts", type=int, default=5)
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--draws", type=int, default=200, help="bootstrap draws")
    ap.add_argument("--out", type=Path, default=Path("bench/results"))
    args = ap.parse_args()
    if not (0 < args.gts <= args.preds) or args.frames < 1 or args.repeats < 1:
        print("error: need frames >= 1, repeats >= 1 and 0 < gts <= preds")
        return 2

    preds, gts = split(args.frames, args.preds, args.gts)
    pi, gi = np.meshgrid(np.arange(args.preds), np.arange(args.gts), indexing="ij")
    pair_p = np.concatenate([p[pi.ravel(), 1:] for p in preds])  # (F P G, 7)
    pair_g = np.concatenate([g[gi.ravel()] for g in gts])  # (F P G, 7)
    n_pairs = len(pair_p)
    overlapping = pair_g + np.array([0.8, 0.4, 0.1, 0, 0, 0, 0.3])  # every pair overlaps
    worse = [p.copy() for p in preds]
    for w in worse:
        w[args.gts :, 0] += 0.2  # a baseline whose ghosts score higher

    cases: list[tuple[str, Callable[[], Any], int]] = [
        ("evaluate, coco", lambda: evaluate(preds, gts), args.frames),
        ("evaluate, echofusion", lambda: evaluate(preds, gts, protocol="echofusion"), args.frames),
        ("evaluate, coco + curves", lambda: evaluate(preds, gts, curves=True), args.frames),
        ("IoU of all pairs, batched", lambda: iou_pairs(pair_p, pair_g), n_pairs),
        (
            "IoU of all pairs, per frame",
            lambda: [
                (iou_bev(p[:, 1:], g), iou_3d(p[:, 1:], g)) for p, g in zip(preds, gts, strict=True)
            ],
            n_pairs,
        ),
        ("IoU kernel, all pairs overlapping", lambda: iou_pairs(overlapping, pair_g), n_pairs),
        (
            f"bootstrap, {args.draws} draws, paired",
            lambda: bootstrap_ap(preds, gts, n_resamples=args.draws, baseline=worse),
            args.frames,
        ),
    ]
    load_before = os.getloadavg()[0]
    rows = []
    for name, fn, units in cases:
        slow = name.startswith("bootstrap")  # seconds, not milliseconds: fewer repeats
        med, best = timed(fn, max(1, args.repeats // 3) if slow else args.repeats)
        rows.append({"case": name, "ms_median": med, "ms_min": best, "items": units})
    base = rows[3]["ms_median"]
    for r in rows:
        r["ratio_to_batched_iou"] = r["ms_median"] / base
    result = evaluate(preds, gts)
    results = {
        "provenance": provenance(threads={"OMP_NUM_THREADS": os.environ.get("OMP_NUM_THREADS")}),
        "frames": args.frames,
        "preds_per_frame": args.preds,
        "gts_per_frame": args.gts,
        "pairs": n_pairs,
        "repeats": args.repeats,
        "load_avg_1min": [load_before, os.getloadavg()[0]],
        "ap": {k: result[k] for k in ("ap3d", "apbev", "ap3d_0_50", "ap3d_50_100")},
        "rows": rows,
    }
    head = (
        f"training.eval on {args.frames} frames x {args.preds} predictions x {args.gts} GT "
        f"({n_pairs} pairs); median (min) of {args.repeats} runs; "
        f"CPU {results['provenance']['cpu_model']}, "
        f"OMP_NUM_THREADS={results['provenance']['thread_env']['OMP_NUM_THREADS']}, "
        f"load {load_before:.2f} -> {results['load_avg_1min'][1]:.2f} "
        f"({results['provenance']['logical_cores']} logical cores).\n\n"
        "| case | ms | per item | x batched IoU |\n|---|---:|---:|---:|\n"
    )
    lines = [
        f"| {r['case']} | {r['ms_median']:.1f} ({r['ms_min']:.1f}) | "
        f"{1e3 * r['ms_median'] / r['items']:.2f} us / "
        f"{'pair' if r['case'].startswith('IoU') else 'frame'} | "
        f"{r['ratio_to_batched_iou']:.2f} |"
        for r in rows
    ]
    md = head + "\n".join(lines) + "\n"
    write_results("eval", results, md, args.out)
    print(md)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
