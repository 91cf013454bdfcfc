"""Beam pattern of the receiver subsets: learned and heuristic ones against every C(16, k) subset.

For each n_R in --k: main-lobe width (-3 dB at boresight, the cross-range resolution) and peak
side-lobe level of every k-subset's virtual array (all 12 Tx; ``hwconfig.beampattern``), the
heuristic pool's layouts (``training.mimo.heuristic_pool``) and the learned subsets of the
committed runs (``docs/results/*/runs/*learned*/run.json``, and any --runs), each with its rank
among all subsets; and the choice of a cheap proxy: the narrowest main lobe whose peak side lobe
is no worse than the full array's own.

Usage: python bench/beam_pattern.py [--profile mini] [--k 3,5,7] [--runs DIR ...]
Writes bench/results/beam_pattern.json and beam_pattern.md and prints the Markdown table.
"""

from __future__ import annotations

import argparse
import json
import statistics
from pathlib import Path
from typing import Any

from record import provenance, write_results

from deeperradar.hwconfig import load_profile
from deeperradar.hwconfig.beampattern import BeamPattern, all_patterns, pattern, proxy_best, rank
from deeperradar.training.mimo import heuristic_pool

REPO = Path(__file__).resolve().parents[1]


def learned_subsets(run_dirs: list[Path]) -> dict[int, list[tuple[str, tuple[int, ...]]]]:
    """(run name, kept Rx) of every learned run.json under the given run folders, by n_R."""
    out: dict[int, list[tuple[str, tuple[int, ...]]]] = {}
    for d in run_dirs:
        for f in sorted(d.glob("*learned*/run.json")):
            rec = json.loads(f.read_text())  # the experiments' run.json, or the recipe report's
            rx = tuple(rec["mimo"]["rx"] if "mimo" in rec else rec["rx"])
            out.setdefault(len(rx), []).append((f"{d.parent.name}/{f.parent.name}", rx))
    return out


def row(kind: str, name: str, b: BeamPattern, pop: list[BeamPattern]) -> dict[str, Any]:
    return {"kind": kind, "name": name, "rx": list(b.rx), "width_deg": b.width_deg,
            "psl_db": b.psl_db, **rank(b, pop)}  # fmt: skip


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--profile", default="mini")
    ap.add_argument("--k", default="3,5,7", help="n_R values")
    ap.add_argument("--runs", type=Path, nargs="*", default=None, help="folders of run dirs")
    ap.add_argument("--out", type=Path, default=Path("bench/results"))
    args = ap.parse_args(argv)
    p = load_profile(args.profile)
    run_dirs = args.runs if args.runs is not None else sorted(REPO.glob("docs/results/*/runs"))
    learned = learned_subsets(run_dirs)
    full = pattern(p, range(p.n_rx))
    rows, summary = [], []
    for k in (int(x) for x in args.k.split(",")):
        pop = all_patterns(p, k)
        rows.append(row("full array", "all 16 Rx", full, pop) | {"k": k})
        for i, layout in enumerate(heuristic_pool(p.rx_az, k)):
            rows.append(row("heuristic", f"pool {i}", pattern(p, layout), pop) | {"k": k})
        for name, rx in learned.get(k, []):
            rows.append(row("learned", name, pattern(p, rx), pop) | {"k": k})
        best = proxy_best(pop, full.psl_db)
        rows.append(row("proxy", "narrowest with PSL <= full array's", best, pop) | {"k": k})
        kinds = {}
        for kind in ("heuristic", "learned"):
            sel = [r for r in rows if r["k"] == k and r["kind"] == kind]
            if sel:
                kinds[kind] = {
                    "n": len(sel),
                    "median_width_rank": statistics.median(r["width_rank"] for r in sel),
                    "median_psl_rank": statistics.median(r["psl_rank"] for r in sel),
                    "median_width_deg": statistics.median(r["width_deg"] for r in sel),
                }
        summary.append({"k": k, "subsets": len(pop), "proxy": list(best.rx), **kinds})
    md = [
        f"Beam pattern of receiver subsets, profile `{p.name}` (all 12 Tx): -3 dB main-lobe width",
        "at boresight and peak side-lobe level (PSL), with the rank among all C(16, k) subsets",
        "(1 = narrowest / lowest).",
        "",
        "| n_R | kind | subset | Rx | width (deg) | width rank | PSL (dB) | PSL rank |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        md.append(
            f"| {r['k']} | {r['kind']} | {r['name']} | {r['rx']} | {r['width_deg']:.2f} | "
            f"{r['width_rank']} of {r['of']} | {r['psl_db']:.1f} | {r['psl_rank']} of {r['of']} |"
        )
    text = "\n".join(md) + "\n"
    doc = {"provenance": provenance(threads=None), "profile": p.name, "rows": rows,
           "summary": summary}  # fmt: skip
    write_results("beam_pattern", doc, text, args.out)
    print(text, end="")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
