"""The receiver experiment's report, from the committed dumps alone: intervals, tables, plot.

Every number on test is recomputed here from the runs' dumps (``runs/*/test.jsonl.gz``) and
checked against the AP each run reported. Intervals resample the test frames (one draw shared
by all runs) and the seeds (paired by seed), ``training.eval.bootstrap.seeds_frames_interval``.

Writes ``results.json``, ``table.md`` and ``ap_vs_nrx.png`` beside the runs.
"""

from __future__ import annotations

import json
import logging
from pathlib import Path
from typing import Any

import numpy as np

from deeperradar.hwconfig.errors import DataError

from ..eval.bootstrap import equivalence, frame_draw_aps, resample_counts, runs_interval
from ..provenance import provenance
from .dumps import read_dump
from .receiver_plan import Plan, plan_profile
from .records import read_json, renamed, write_json

log = logging.getLogger(__name__)

SECONDARY = "ap3d"  # the paper's metric, reported beside the primary one


def keys_of(metric: str) -> tuple[str, ...]:
    """The AP keys scored: the primary metric and 3D AP, each overall and by band."""
    out = [f"{m}{band}" for m in (metric, SECONDARY) for band in ("", "_0_50", "_50_100")]
    return tuple(dict.fromkeys(out))


Cell = tuple[str, str, int | None, float | None]  # stack, mode, n_r, lambda


def load_runs(out: Path) -> dict[str, dict[str, Any]]:
    """Every run with a test result and a dump, by name."""
    recs = {}
    for path in sorted((out / "runs").glob("*/run.json")):
        rec = renamed(json.loads(path.read_text()))
        if "test" in rec and (path.parent / "test.jsonl.gz").exists():
            recs[rec["run"]["name"]] = rec
    return recs


def _same_frames(
    gts: list[np.ndarray], ign: list[np.ndarray] | None, gts0: Any, ign0: list[np.ndarray] | None
) -> bool:
    """Whether two dumps hold the same ground truth and ignore flags."""
    if len(gts) != len(gts0) or (ign is None) != (ign0 is None):
        return False
    same = all(np.array_equal(a, b) for a, b in zip(gts, gts0, strict=True))
    if ign is not None and ign0 is not None:
        same = same and all(np.array_equal(a, b) for a, b in zip(ign, ign0, strict=True))
    return same


def draws_of(out: Path, recs: dict[str, Any], n_boot: int, keys: tuple[str, ...]) -> dict[str, Any]:
    """Per run: the AP of its dump and on each frame draw; raises when a dump's AP differs
    from the reported one or the runs were not scored on the same frames."""
    gts0: list[np.ndarray] | None = None
    ign0: list[np.ndarray] | None = None
    counts = None
    res = {}
    for name, rec in recs.items():
        preds, gts, ignore = read_dump(out / "runs" / name / "test.jsonl.gz")
        if gts0 is None:
            gts0, ign0, counts = gts, ignore, resample_counts(len(gts), n_boot, seed=0)
        elif not _same_frames(gts, ignore, gts0, ign0):
            raise DataError(f"run {name} was scored on other test frames than the first run")
        assert counts is not None
        d = frame_draw_aps(preds, gts, counts, keys, ignore=ignore)
        for k in keys:
            if d[k][0] != rec["test"][k]:
                raise DataError(
                    f"run {name}: {k} of its dump {d[k][0]} != reported {rec['test'][k]}"
                )
        res[name] = d
    return res


def cell_of(rec: dict[str, Any]) -> Cell:
    r = rec["run"]
    return (r["stack"], r["mode"], r["n_r"], r["lam"])


def summarise(
    recs: dict[str, Any], draws: dict[str, Any], n_full: int, tol: float, metric: str
) -> dict[str, Any]:
    """Cells (mean AP with intervals), learned - heuristic, reduced - full array, budgets."""
    by_cell: dict[Cell, dict[int, str]] = {}
    for name, rec in recs.items():
        by_cell.setdefault(cell_of(rec), {})[rec["run"]["seed"]] = name
    cells = []
    for cell, seeds in sorted(by_cell.items(), key=lambda kv: str(kv[0])):
        names = [seeds[s] for s in sorted(seeds)]
        entry: dict[str, Any] = {
            "stack": cell[0],
            "mode": cell[1],
            "n_r": cell[2],
            "lam": cell[3],
            "seeds": sorted(seeds),
        }
        for k in keys_of(metric):
            entry[k] = runs_interval(draws, k, names)
        for split in ("train", "val", "test_miss"):
            for k in dict.fromkeys((metric, SECONDARY)):
                vals = [recs[n][split][k] for n in names if split in recs[n]]
                entry[f"{split}_{k}"] = float(np.mean(vals)) if vals else None
        entry["n_r_deployed"] = [recs[n]["mimo"]["n_r"] for n in names]
        cells.append(entry)

    def paired(a: Cell, b: Cell) -> tuple[list[str], list[str], list[int]] | None:
        sa, sb = by_cell.get(a, {}), by_cell.get(b, {})
        common = sorted(set(sa) & set(sb))
        return ([sa[s] for s in common], [sb[s] for s in common], common) if common else None

    lvh, rvf, bvf = [], [], []
    for stack in ("R+C", "R"):
        full = (stack, "heuristic", n_full, None)
        for n in sorted({c[2] for c in by_cell if c[0] == stack and c[2] and c[2] < n_full}):
            p = paired((stack, "learned", n, None), (stack, "heuristic", n, None))
            if p:
                iv = {k: runs_interval(draws, k, p[0], p[1]) for k in keys_of(metric)}
                lvh.append({"stack": stack, "n_r": n, "seeds": p[2], **iv})
            for mode in ("heuristic", "learned"):
                p = paired((stack, mode, n, None), full)
                if p:
                    ivs = {k: runs_interval(draws, k, p[0], p[1]) for k in (metric, SECONDARY)}
                    rvf.append(
                        {
                            "stack": stack,
                            "mode": mode,
                            "n_r": n,
                            "seeds": p[2],
                            **ivs,
                            "equivalence": equivalence(ivs[metric], tol),
                        }
                    )
        for cell in by_cell:
            if cell[0] == stack and cell[1] == "budget":
                p = paired(cell, full)
                if p:
                    ivs = {k: runs_interval(draws, k, p[0], p[1]) for k in (metric, SECONDARY)}
                    bvf.append(
                        {
                            "stack": stack,
                            "lam": cell[3],
                            "seeds": p[2],
                            **ivs,
                            "equivalence": equivalence(ivs[metric], tol),
                        }
                    )
    return {
        "cells": cells,
        "learned_minus_heuristic": lvh,
        "reduced_minus_full": rvf,
        "budget_minus_full": bvf,
    }


def _ci(iv: dict[str, Any]) -> str:
    return f"{iv['point']:.1f} [{iv['ci95'][0]:.1f}, {iv['ci95'][1]:.1f}]"


def _dci(iv: dict[str, Any]) -> str:
    return f"{iv['point']:+.1f} [{iv['ci95'][0]:+.1f}, {iv['ci95'][1]:+.1f}]"


def verdict(iv: dict[str, Any], a: str, b: str) -> str:
    lo, hi = iv["ci95"]
    if lo > 0:
        return f"{a} > {b}"
    if hi < 0:
        return f"{a} < {b}"
    return f"not resolved (smallest detectable: {iv['mde80']:.1f} AP)"


def _seeds(n: int) -> str:
    """A seed count; one seed is marked: its interval holds the test frames only."""
    return f"{n} †" if n == 1 else str(n)


def _f(x: float | None) -> str:
    return "—" if x is None else f"{x:.1f}"


NAMES = {"apbev": "BEV AP@0.5", "ap3d": "3D AP@0.5"}


def _ignored_line(test: dict[str, Any], protocol: str | None, val_protocol: str) -> str:
    if protocol != "dontcare":
        return "Test ground truth carries no ignore flags: every car counts (misses included)."
    bands = [("all", ""), ("0–50 m", "_0_50"), ("50–100 m", "_50_100")]
    parts = [
        f"{b} {test[f'n_ignored{k}']} of {test[f'n_ignored{k}'] + test[f'n_gt{k}']}"
        for b, k in bands
    ]
    said = (
        "Test: unobservable cars (no LiDAR point, no radar line of sight, no visible camera "
        f"surface) are DontCare: {', '.join(parts)} (ignored of all cars). "
    )
    if val_protocol == "miss":
        return said + (
            "The train / val / test columns marked 'misses counted' score every car, as "
            "validation did."
        )
    return said + (
        "Train and validation APs treat them as test does; in the columns marked "
        "'misses counted' the test AP scores every car."
    )


def markdown(
    s: dict[str, Any], sel: dict[str, Any], plan: Plan, n_checked: int, ignored: str
) -> str:
    t, sp, m, m3 = sel["training"], plan.splits, plan.metric, SECONDARY
    lam = sel["lambdas"]
    name = NAMES.get(m, m)
    grouped = {"miss": "train / val / test"}.get(plan.val_protocol, "train / val (DontCare) / test")
    lines = [
        f"Splits: {sp.n_train} train / {sp.n_val} validation / {sp.n_test} test frames of "
        f"`mini` (data seed {sp.data_seed}; disjoint seed spaces, `splits.json`). Every run: "
        f"{t['steps']} steps, batch {plan.batch_size}, weight decay {t['weight_decay']:g}, "
        f"width {plan.width} (chosen on validation {name}: {t['rule']}). Budget weights chosen "
        f"on validation: {', '.join(f'{x:g}' for x in lam['lambdas'])} ({lam['rule']}).",
        "",
        f"AP in percent; the primary metric is {name} (every choice and comparison), 3D AP@0.5 "
        "is beside it. Brackets: 95 % interval of a bootstrap that resamples seeds and test "
        f"frames together ({plan.n_boot} draws). The test APs of all {n_checked} runs were "
        "recomputed from their dumps and equal the reported ones.",
        "",
        ignored,
        "",
        "**Every cell (mean over seeds)**",
        "",
        f"| stack | design | n_R | seeds | {grouped} {name}, misses counted | "
        f"test {name} [95 %] | 0–50 m | 50–100 m | test 3D AP [95 %] | "
        f"{grouped} 3D AP, misses counted |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for c in s["cells"]:
        n = c["n_r"] if c["n_r"] else "n_R* " + ",".join(str(x) for x in c["n_r_deployed"])
        if c["mode"] == "none":
            n = "— (no radar)"
        design = c["mode"] + (f" λ={c['lam']:g}" if c["lam"] is not None else "")
        lines.append(
            f"| {c['stack']} | {design} | {n} | {_seeds(len(c['seeds']))} | "
            f"{_f(c[f'train_{m}'])} / "
            f"{_f(c[f'val_{m}'])} / {_f(c[f'test_miss_{m}'])} | {_ci(c[m])} | "
            f"{_ci(c[f'{m}_0_50'])} | {_ci(c[f'{m}_50_100'])} | {_ci(c[m3])} | "
            f"{_f(c[f'train_{m3}'])} / {_f(c[f'val_{m3}'])} / {_f(c[f'test_miss_{m3}'])} |"
        )
    lines += [
        "",
        "**Learned − heuristic (paired by seed and test frames)**",
        "",
        f"| stack | n_R | seeds | {name} diff [95 %] | verdict | 0–50 m | 50–100 m | "
        "3D AP diff [95 %] | verdict (3D) |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for d in s["learned_minus_heuristic"]:
        lines.append(
            f"| {d['stack']} | {d['n_r']} | {_seeds(len(d['seeds']))} | {_dci(d[m])} | "
            f"{verdict(d[m], 'learned', 'heuristic')} | {_dci(d[f'{m}_0_50'])} | "
            f"{_dci(d[f'{m}_50_100'])} | {_dci(d[m3])} | {verdict(d[m3], 'learned', 'heuristic')} |"
        )
    lines += [
        "",
        f"**Reduced n_R − full array (paired by seed and test frames; equivalence margin "
        f"±{plan.tol_ap:g} {name}, two one-sided 5 % tests on the 90 % interval)**",
        "",
        f"| stack | design | n_R | seeds | {name} diff [95 %] | 90 % interval | equivalent "
        f"within ±{plan.tol_ap:g}? | the data bound the difference within | 3D AP diff [95 %] |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    rows = [(d, d["mode"], d["n_r"]) for d in s["reduced_minus_full"]]
    rows += [(d, f"budget λ={d['lam']:g}", "n_R*") for d in s["budget_minus_full"]]
    for d, design, n in rows:
        iv, eq = d[m], d["equivalence"]
        lines.append(
            f"| {d['stack']} | {design} | {n} | {_seeds(len(d['seeds']))} | {_dci(iv)} | "
            f"[{iv['ci90'][0]:+.1f}, {iv['ci90'][1]:+.1f}] | {'yes' if eq['equivalent'] else 'no'}"
            f" | ±{eq['bound']:.1f} | {_dci(d[m3])} |"
        )
    lines += [
        "",
        f"**n_R* read off on validation** (smallest n_R within {plan.tol_ap:g} AP of the full "
        f"array's mean validation {name})",
        "",
    ]
    for k, v in sel.get("n_r_star", {}).items():
        lines.append(f"- {k}: n_R* = {v['n_r_star']}")
    lines += [
        "",
        "† one seed: the interval holds the test frames only, not the seed-to-seed spread "
        "(2–3 seeds also understate it: the seed bootstrap of a mean of S seeds is narrow by "
        "about √((S−1)/S)).",
    ]
    if sel.get("not_trained"):
        lines += ["", f"Not trained (cut by the clock): {', '.join(sel['not_trained'])}."]
    return "\n".join(lines) + "\n"


def _panel(ax: Any, cells: list[dict[str, Any]], key: str, n_full: int) -> None:
    styles = {
        ("R+C", "heuristic"): ("tab:blue", "o", -0.12),
        ("R+C", "learned"): ("tab:orange", "s", 0.12),
        ("R", "heuristic"): ("tab:green", "o", -0.12),
        ("R", "learned"): ("tab:red", "s", 0.12),
    }
    for (stack, mode), (colour, marker, dx) in styles.items():
        pts = [
            c
            for c in cells
            if c["stack"] == stack
            and c["n_r"]
            and (c["mode"] == mode or (c["n_r"] == n_full and c["mode"] == "heuristic"))
        ]
        pts.sort(key=lambda c: c["n_r"])
        if not [c for c in pts if c["n_r"] != n_full]:
            continue
        x = np.array([c["n_r"] for c in pts]) + dx
        y = np.array([c[key]["point"] for c in pts])
        lo = y - np.array([c[key]["ci95"][0] for c in pts])
        hi = np.array([c[key]["ci95"][1] for c in pts]) - y
        seeds = min(len(c["seeds"]) for c in pts)
        ax.errorbar(
            x,
            y,
            yerr=[lo, hi],
            marker=marker,
            capsize=3,
            color=colour,
            label=f"{stack} {mode} (>= {seeds} seeds)",
        )
    star = iter(("black", "tab:purple", "tab:brown", "tab:pink", "tab:olive"))
    for c in cells:
        if c["mode"] == "budget" and c["stack"] in ("R+C", "R"):
            nr = np.array(c["n_r_deployed"], dtype=float)
            ax.errorbar(
                [nr.mean()],
                [c[key]["point"]],
                xerr=[[nr.mean() - nr.min()], [nr.max() - nr.mean()]],
                yerr=[[c[key]["point"] - c[key]["ci95"][0]], [c[key]["ci95"][1] - c[key]["point"]]],
                marker="*",
                markersize=12,
                color=next(star, "grey"),
                linestyle="none",
                capsize=2,
                label=f"{c['stack']} learned budget λ={c['lam']:g} "
                f"({len(c['seeds'])} seeds; bar: n_R* range)",
            )
    ax.set_xlabel(f"n_R (active receivers; {n_full} = full array)")
    ax.set_ylabel(f"test {NAMES.get(key, key)} (%)")
    ax.grid(alpha=0.3)


def plot(s: dict[str, Any], n_full: int, steps: int, n_test: int, metric: str, out: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(10.0, 4.2))
    for ax, key in zip(axes, (metric, SECONDARY), strict=True):
        _panel(ax, s["cells"], key, n_full)
    axes[0].legend(fontsize=6)
    fig.suptitle(
        f"every point {steps} training steps; {n_test} test frames; "
        "bars: 95 % interval over seeds and test frames",
        fontsize=9,
    )
    fig.tight_layout()
    fig.savefig(out / "ap_vs_nrx.png", dpi=130)
    plt.close(fig)


def report(plan: Plan, dirs: Any) -> dict[str, Any]:
    """Recompute every test AP from its dump, the intervals, and write the report files."""
    sel = read_json(dirs.selection)
    if sel is None or "training" not in sel or "lambdas" not in sel:
        raise DataError(f"{dirs.selection} holds no choices yet: run the experiment first")
    recs = load_runs(dirs.out)
    if not recs:
        raise DataError(f"no finished runs under {dirs.out / 'runs'}")
    n_full = int(plan_profile(plan).n_rx)
    draws = draws_of(dirs.out, recs, plan.n_boot, keys_of(plan.metric))
    summary = summarise(recs, draws, n_full, plan.tol_ap, plan.metric)
    result = {
        "provenance": provenance(),
        "selection": sel,
        "summary": summary,
        "n_runs_recomputed_from_dumps": len(recs),
        "runs": {
            n: {
                k: r[k]
                for k in ("run", "mimo", "val", "test", "test_protocol", "test_miss")
                if k in r
            }
            | {"train": r.get("train")}
            for n, r in recs.items()
        },
    }
    write_json(dirs.out / "results.json", result)
    first = next(iter(recs.values()))
    ignored = _ignored_line(first["test"], first.get("test_protocol"), plan.val_protocol)
    (dirs.out / "table.md").write_text(markdown(summary, sel, plan, len(recs), ignored))
    plot(summary, n_full, sel["training"]["steps"], plan.splits.n_test, plan.metric, dirs.out)
    return result
