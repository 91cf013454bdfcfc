"""The transmitter experiment's report: AP vs (n_T, n_R), learned vs heuristic Tx, the joint
budget and the train/deploy gap, each with 95 % intervals over seeds and test frames.

Every AP comes from a committed dump and must equal the run's recorded AP (recomputed here);
the all-Tx cells are read from the receiver experiment's dumps, which must hold the same test
frames. Writes ``results.json`` (with provenance) and ``table.md``.
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any

import numpy as np

from deeperradar.hwconfig.ddm_code import max_velocity_mps
from deeperradar.hwconfig.errors import DataError
from deeperradar.hwconfig.profile import Profile

from ..eval.bootstrap import equivalence, frame_draw_aps, resample_counts, runs_interval
from ..provenance import provenance
from .dumps import read_dump
from .receiver_report import _same_frames, keys_of
from .records import read_json, write_json
from .transmitter_plan import TxPlan, plan_profile, reused_runs

log = logging.getLogger(__name__)

Cell = tuple[str, str, Any, str, Any]  # stack, tx mode, n_T, rx mode, n_R


def _records(plan: TxPlan, out: Path, receiver: Path, n_full: int) -> dict[str, dict[str, Any]]:
    """Every finished run of the plan's seeds (with its dump paths): this experiment's and the
    reused ones."""
    seeds = {"R+C": set(plan.key_seeds), "R": set(plan.other_seeds)}
    recs: dict[str, dict[str, Any]] = {}
    for path in sorted((out / "runs").glob("*/run.json")):
        rec = read_json(path)
        run = rec["run"]
        if run["seed"] not in seeds.get(run["stack"], set()):
            continue
        if "test" in rec and (path.parent / "test.jsonl.gz").exists():
            recs[run["name"]] = {**rec, "_dir": path.parent}
    for run in reused_runs(plan, n_full):
        path = receiver / "runs" / run.name / "run.json"
        rec = read_json(path)
        if rec is not None and "test" in rec:
            recs[run.name] = {**rec, "run": run.to_dict(), "_dir": path.parent, "_reused": True}
    return recs


def _draws(recs: dict[str, Any], n_boot: int, keys: tuple[str, ...]) -> dict[str, Any]:
    """Per run and view: AP on all frames and on each frame draw; a dump whose AP differs
    from the recorded one, or other test frames than the first run's, is an error."""
    ref: tuple[Any, Any] | None = None
    counts = None
    out: dict[str, Any] = {}
    for name, rec in recs.items():
        for view in ("test", "test_twin"):
            path = rec["_dir"] / f"{view}.jsonl.gz"
            if view not in rec or not path.exists():
                continue
            preds, gts, ignore = read_dump(path)
            if ref is None:
                ref, counts = (gts, ignore), resample_counts(len(gts), n_boot, seed=0)
            elif not _same_frames(gts, ignore, *ref):
                raise DataError(f"run {name} ({view}) was scored on other test frames")
            assert counts is not None
            d = frame_draw_aps(preds, gts, counts, keys, ignore=ignore)
            for k in keys:
                if d[k][0] != rec[view][k]:
                    raise DataError(
                        f"run {name}: {view} {k} of its dump {d[k][0]} != {rec[view][k]}"
                    )
            out[f"{name}/{view}"] = d
    return out


def _cell(rec: dict[str, Any]) -> Cell:
    r = rec["run"]
    return (r["stack"], r["tx_mode"], r["n_tx"], r["rx_mode"], r["n_r"])


def summarise(
    recs: dict[str, Any], draws: dict[str, Any], plan: TxPlan, profile: Profile
) -> dict[str, Any]:
    metric, keys = plan.metric, keys_of(plan.metric)
    n_full = profile.n_rx
    by_cell: dict[Cell, dict[int, str]] = {}
    for name, rec in recs.items():
        by_cell.setdefault(_cell(rec), {})[rec["run"]["seed"]] = name
    cells = []
    for cell, seeds in sorted(by_cell.items(), key=lambda kv: str(kv[0])):
        names = [seeds[s] for s in sorted(seeds)]
        entry: dict[str, Any] = dict(
            zip(("stack", "tx_mode", "n_tx", "rx_mode", "n_r"), cell, strict=True)
        )
        entry["seeds"] = sorted(seeds)
        for k in keys:
            entry[k] = runs_interval(draws, k, [f"{n}/test" for n in names])
        twin = [f"{n}/test_twin" for n in names if f"{n}/test_twin" in draws]
        if len(twin) == len(names):
            entry["twin_" + metric] = runs_interval(draws, metric, twin)
            entry["deploy_minus_twin"] = runs_interval(
                draws, metric, [f"{n}/test" for n in names], twin
            )
        for split in ("train", "val"):
            vals = [recs[n][split][metric] for n in names if split in recs[n]]
            entry[f"{split}_{metric}"] = float(np.mean(vals)) if vals else None
        txs = [recs[n].get("tx") or list(range(profile.n_tx)) for n in names]
        rxs = [recs[n]["mimo"]["rx"] for n in names]
        entry["n_tx_deployed"] = [len(t) for t in txs]
        entry["n_r_deployed"] = [len(r) for r in rxs]
        entry["virtual_channels"] = [len(t) * len(r) for t, r in zip(txs, rxs, strict=True)]
        entry["max_velocity_mps"] = [round(max_velocity_mps(profile, t), 2) for t in txs]
        entry["reused"] = bool(recs[names[0]].get("_reused"))
        cells.append(entry)

    def paired(a: Cell, b: Cell) -> tuple[list[str], list[str], list[int]] | None:
        sa, sb = by_cell.get(a, {}), by_cell.get(b, {})
        common = sorted(set(sa) & set(sb))
        if not common:
            return None
        return [f"{sa[s]}/test" for s in common], [f"{sb[s]}/test" for s in common], common

    comparisons = []

    def compare(kind: str, a: Cell, b: Cell) -> None:
        p = paired(a, b)
        if p:
            ivs = {k: runs_interval(draws, k, p[0], p[1]) for k in (metric, "ap3d")}
            comparisons.append(
                {
                    "kind": kind,
                    "a": list(a),
                    "b": list(b),
                    "seeds": p[2],
                    **ivs,
                    "equivalence": equivalence(ivs[metric], plan.tol_ap),
                }
            )

    for stack in ("R+C", "R"):
        for n_r in plan.rx_points:
            full = (stack, "all", None, "heuristic", n_r)
            for n_t in plan.tx_points:
                compare("reduced Tx - all Tx", (stack, "heuristic", n_t, "heuristic", n_r), full)
                compare("reduced Tx - all Tx", (stack, "learned", n_t, "heuristic", n_r), full)
                compare(
                    "learned Tx - heuristic Tx",
                    (stack, "learned", n_t, "heuristic", n_r),
                    (stack, "heuristic", n_t, "heuristic", n_r),
                )
        compare(
            "joint budget - full array",
            (stack, "budget", None, "budget", None),
            (stack, "all", None, "heuristic", n_full),
        )
    return {"cells": cells, "comparisons": comparisons}


def _ci(iv: dict[str, Any], sign: str = "") -> str:
    return f"{iv['point']:{sign}.1f} [{iv['ci95'][0]:{sign}.1f}, {iv['ci95'][1]:{sign}.1f}]"


def _verdict(c: dict[str, Any], metric: str) -> str:
    iv, eq = c[metric], c["equivalence"]
    lo, hi = iv["ci95"]
    if lo > 0 or hi < 0:
        return "resolved: " + ("a > b" if lo > 0 else "a < b")
    if eq["equivalent"]:
        return f"equivalent within ±{eq['margin']:g}"
    return f"not resolved (smallest detectable {iv['mde80']:.1f})"


def _label(cell: list[Any]) -> str:
    """``R+C, Tx heuristic 3, Rx heuristic 16`` (``budget`` for a learned budget)."""
    stack, tx_mode, n_tx, rx_mode, n_r = cell
    tx = "all Tx" if tx_mode == "all" else f"Tx {tx_mode}" + ("" if n_tx is None else f" {n_tx}")
    rx = f"Rx {rx_mode}" + ("" if n_r is None else f" {n_r}")
    return f"{stack}, {tx}, {rx}"


def markdown(s: dict[str, Any], plan: TxPlan, steps: int) -> str:
    m = plan.metric
    name = "BEV AP@0.5" if m == "apbev" else m
    lines = [
        f"# Transmitter selection: {name} vs (n_T, n_R) on the test split",
        "",
        f"{plan.splits.n_test} test frames, {steps} training steps, DontCare for unobservable "
        "cars. Deploy view: test frames where only the kept Tx transmitted, decoded as the "
        "runtime decodes them; twin view: all-Tx frames through the hard masks. Intervals: "
        "95 % over seeds and test frames (paired by seed for differences).",
        "",
        f"| stack | Tx | n_T | Rx | n_R | seeds | test {name} [95 %] | 0–50 m | 50–100 m | "
        f"3D AP | twin view | val | train | virtual ch. | v_max m/s |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for c in s["cells"]:
        twin = _ci(c["twin_" + m]) if "twin_" + m in c else "= deploy"
        nt = c["n_tx_deployed"][0] if c["tx_mode"] == "all" else c["n_tx"] or "b"
        nr = c["n_r"] if c["n_r"] is not None else "b"
        val = "" if c[f"val_{m}"] is None else f"{c[f'val_{m}']:.1f}"
        tr = "" if c[f"train_{m}"] is None else f"{c[f'train_{m}']:.1f}"
        tx_mode = c["tx_mode"] + (" ‡" if c["reused"] else "")
        lines.append(
            f"| {c['stack']} | {tx_mode} | {nt} {c['n_tx_deployed']} | {c['rx_mode']} | {nr} | "
            f"{len(c['seeds'])} | {_ci(c[m])} | {_ci(c[m + '_0_50'])} | {_ci(c[m + '_50_100'])} | "
            f"{_ci(c['ap3d'])} | {twin} | {val} | {tr} | {c['virtual_channels']} | "
            f"{c['max_velocity_mps']} |"
        )
    lines += [
        "",
        "‡ every Tx: the receiver experiment's runs (same splits, steps and seeds), read from "
        "its dumps.",
        "",
        f"| comparison | a | b | seeds | {name} diff [95 %] | 3D AP diff | "
        f"verdict (margin ±{plan.tol_ap:g}) |",
        "|---|---|---|---|---|---|---|",
    ]
    for c in s["comparisons"]:
        a, b = _label(c["a"]), _label(c["b"])
        lines.append(
            f"| {c['kind']} | {a} | {b} | {len(c['seeds'])} | {_ci(c[m], '+')} | "
            f"{_ci(c['ap3d'], '+')} | {_verdict(c, m)} |"
        )
    return "\n".join(lines) + "\n"


def report(plan: TxPlan, dirs: Any, receiver: Path, dest: Path | None = None) -> dict[str, Any]:
    """Recompute every AP from its dump, summarise, and write results.json and table.md
    (into ``dest``, default the experiment's folder)."""
    profile = plan_profile(plan)
    recs = _records(plan, dirs.out, receiver, profile.n_rx)
    if not recs:
        raise DataError(f"no finished runs under {dirs.out}")
    draws = _draws(recs, plan.n_boot, keys_of(plan.metric))
    s = summarise(recs, draws, plan, profile)
    sel = read_json(dirs.selection) or {}
    steps = int(sel.get("training", {}).get("steps", 0))
    result = {"summary": s, "selection": sel, "provenance": provenance(), "runs": sorted(recs)}
    dest = dirs.out if dest is None else dest
    write_json(dest / "results.json", result)
    (dest / "table.md").write_text(markdown(s, plan, steps))
    log.info("transmitter report: %d runs, %d comparisons", len(recs), len(s["comparisons"]))
    return result
