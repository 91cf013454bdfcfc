"""Diagnostic: which box quantity holds a model's AP back (ground truth substituted, one at a time).

For each run's test dump (``run.json`` + ``test.jsonl.gz``, as the experiments commit them) the
3D and BEV AP@0.5 as predicted and with the ground truth substituted for z, h, heading, size and
x-y (``training.eval.diagnose``), and the matched predictions' median errors by range band
(range, cross-range, z, heading). The quantity whose substitution lifts 3D AP most is named.

Usage: python bench/diagnose.py RUN_DIR [RUN_DIR ...] [--name diagnose] [--out bench/results]
Writes bench/results/<name>.json and <name>.md and prints the Markdown tables.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from record import provenance, write_results

from deeperradar.training.eval.diagnose import QUANTITIES, matched_errors, substitution_table
from deeperradar.training.eval.preds import read_predictions

REPO = Path(__file__).resolve().parents[1]


def diagnose(run_dir: Path) -> dict[str, Any]:
    frames = read_predictions(run_dir / "test.jsonl.gz")
    preds, gts = [f.pred for f in frames], [f.gt for f in frames]
    has_flags = any(f.ignore is not None for f in frames)
    ignore = [f.ignore if f.ignore is not None else [False] * len(f.gt) for f in frames]
    ignore = ignore if has_flags else None
    table = substitution_table(preds, gts, ignore)
    base = table["as predicted"]["ap3d"]
    lift = {q: table[q]["ap3d"] - base for q in QUANTITIES}
    try:
        name = str(run_dir.resolve().relative_to(REPO))
    except ValueError:
        name = run_dir.name
    return {
        "run": name,
        "frames": len(gts),
        "ap": table,
        "bottleneck_3d": max(lift, key=lambda q: lift[q]),
        "errors_by_range": matched_errors(preds, gts),
    }


def markdown(runs: list[dict[str, Any]]) -> str:
    cols = ["as predicted", *QUANTITIES]
    lines = [
        "3D AP@0.5 (BEV AP@0.5) in percent, test split, with the ground truth substituted for one",
        "quantity at a time (a prediction takes it from the nearest box within 3 m).",
        "",
        "| run | " + " | ".join(cols) + " | 3D bottleneck |",
        "|---" * (len(cols) + 2) + "|",
    ]
    for r in runs:
        cells = [f"{r['ap'][c]['ap3d']:.1f} ({r['ap'][c]['apbev']:.1f})" for c in cols]
        lines.append(f"| {r['run']} | " + " | ".join(cells) + f" | {r['bottleneck_3d']} |")
    lines += [
        "",
        "Median |error| of matched predictions (score >= 0.3), by range of the true centre:",
        "",
        "| run | band (m) | n | range (m) | cross-range (m) | z (m) | heading (deg) |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in runs:
        for b in r["errors_by_range"]:
            lo, hi = b["band_m"]
            band = f"{lo:g}-{hi:g}" if hi is not None else f"> {lo:g}"
            lines.append(
                f"| {r['run']} | {band} | {b['n']} | {b['range_m']:.2f} | "
                f"{b['cross_range_m']:.2f} | {b['z_m']:.2f} | {b['heading_deg']:.1f} |"
            )
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("runs", type=Path, nargs="+", help="run directories with test.jsonl.gz")
    ap.add_argument("--name", default="diagnose", help="result file stem")
    ap.add_argument("--out", type=Path, default=Path("bench/results"))
    args = ap.parse_args(argv)
    missing = [str(r) for r in args.runs if not (r / "test.jsonl.gz").is_file()]
    if missing:
        print(f"error: no test.jsonl.gz in {', '.join(missing)}")
        return 2
    runs = [diagnose(r) for r in args.runs]
    md = markdown(runs)
    write_results(args.name, {"provenance": provenance(threads=None), "runs": runs}, md, args.out)
    print(md, end="")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
