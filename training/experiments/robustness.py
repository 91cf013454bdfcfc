"""Robustness under the named conditions: AP per stack x condition, the drop from clear, the
radar's fusion gain over the camera, and n_R* per condition.

Input: run directories of ``deeperradar-train`` (each trained under one condition, clear
unless ``--condition``), scored on every condition by ``deeperradar-eval``:

    deeperradar-eval RUN/checkpoint.pt --split test --condition fog \\
        --out RUN/test-fog.json --dump-preds RUN/test-fog.jsonl.gz

(``test.json`` / ``test.jsonl.gz`` stand for the run's own condition; ``val-<condition>``
likewise on validation, for the n_R* read-off). Each dump's JSON names the condition its
frames were simulated under, and the report refuses a dump whose condition or split is not
the one its name says. ``collect`` compacts every dump (``experiments.dumps``: the
predictions scoring above its cut, rounded) into ``OUT/runs/<name>/`` beside the run's
``run.json``, learning curve and access log; ``report`` then computes everything from
``OUT`` alone, so the committed dumps reproduce every number:

* per (stack, design, n_R) and condition, the mean test AP over seeds, with intervals whose
  draws resample the test frames and the seeds together (``eval.bootstrap``);
* the drop from clear per cell and condition, paired by seed and frame (fog, rain and night
  show the clear frame's scene; the urban case draws its own layout, so its frames are not
  the same scenes: its draws then pair frame indices, not scenes);
* the radar's fusion gain over the camera (each radar-and-camera cell minus C, paired by
  seed) per condition, and its change from clear (the double difference);
* n_R* per condition for each stack with the radar, read off validation as the receiver
  experiment does (``receiver.read_off``: the smallest n_R whose mean validation AP is within
  ``tol`` of the full array's), with the test AP of every n_R beside it.

Writes ``results.json``, ``table.md`` and ``robustness.png``.
"""

from __future__ import annotations

import json
import shutil
import sys
from pathlib import Path
from typing import Any

import numpy as np

from deeperradar.hwconfig.cli_common import module_parser
from deeperradar.hwconfig.errors import DataError

from ..choices import DATA_CONDITIONS
from ..data.conditions import CLEAR_NAME, CONDITION_NAMES
from ..eval.ap import evaluate
from ..eval.bootstrap import frame_draw_aps, resample_counts, runs_interval, seeds_frames_interval
from ..provenance import provenance
from .dumps import read_dump, score_frames, write_dump
from .receiver import read_off
from .recipe_report import describe as describe_recipe
from .records import read_json, write_json

MODULE = "deeperradar.training.experiments.robustness"
KEYS = ("apbev", "ap3d")
N_BOOT = 1000
TOL_AP = 2.0  # the receiver experiment's tolerance of "no loss" (receiver_plan.Plan.tol_ap)
METRIC = "apbev"  # and its metric (receiver_plan.Plan.metric)

# stack, design mode, n_R (None without the radar), the condition it was trained under
Cell = tuple[str, str | None, int | None, str]


# --------------------------------------------------------------------------- collect
def describe(run: Path) -> dict[str, Any]:
    """The run's record: stack, design mode and n_R (None for a stack without the radar,
    whose design module is idle), seed and the condition it was trained under (in the name
    when it is not clear)."""
    d = describe_recipe(run)
    d["trained_on"] = d["config"]["data"].get("condition", CLEAR_NAME)
    if "R" not in d["stack"].split("+"):
        d.update(mode=None, n_r=None, rx=None, agreement=None)
        d["name"] = f"{d['stack'].replace('+', '')}-s{d['seed']}"
    if d["trained_on"] != CLEAR_NAME:  # e.g. RC-mixed-heuristic-16-s0
        tag = d["stack"].replace("+", "")
        d["name"] = d["name"].replace(tag, f"{tag}-{d['trained_on']}", 1)
    del d["config"]
    return d


def dump_source(run: Path, split: str, cond: str, own: str) -> tuple[Path, Path] | None:
    """The (dump, metrics JSON) of ``run`` on ``split`` under ``cond``: ``<split>-<cond>``,
    or the plain ``<split>`` files for the run's own condition; None when there are none."""
    names = [f"{split}-{cond}"] + ([split] if cond == own else [])
    for name in names:
        dump, meta = run / f"{name}.jsonl.gz", run / f"{name}.json"
        if dump.is_file() and meta.is_file():
            return dump, meta
    return None


def checked_condition(meta: Path, split: str, cond: str) -> dict[str, Any]:
    """The metrics JSON of a dump, refused unless it was scored on ``split`` under ``cond``."""
    m: dict[str, Any] = json.loads(meta.read_text())
    got_cond = (m.get("dataset") or {}).get("condition", CLEAR_NAME)
    if m.get("split") != split or got_cond != cond:
        raise DataError(
            f"{meta} holds split {m.get('split')!r} under {got_cond!r}, "
            f"not {split!r} under {cond!r}"
        )
    return m


def collect(runs: list[Path], out: Path, conditions: tuple[str, ...]) -> list[str]:
    """Copy each run's record, curve, access log and compacted dumps into ``out/runs``;
    returns the run names. A run needs its test dump under every condition."""
    names = []
    for run in runs:
        d = describe(run)
        dest = out / "runs" / d["name"]
        dest.mkdir(parents=True, exist_ok=True)
        d["scored"] = {}
        for split in ("test", "val"):
            for cond in conditions:
                src = dump_source(run, split, cond, d["trained_on"])
                if src is None:
                    if split == "test":
                        raise DataError(f"{run}: no test dump under {cond!r} (deeperradar-eval)")
                    continue
                meta = checked_condition(src[1], split, cond)
                frames, metrics = score_frames(*read_dump(src[0]))
                write_dump(dest / f"{split}-{cond}.jsonl.gz", frames)
                d["scored"][f"{split}-{cond}"] = {
                    "compact": {k: metrics[k] for k in KEYS},
                    "full_dump": {k: meta[k] for k in KEYS},  # deeperradar-eval's, all boxes
                    "step": meta.get("step"),
                    "provenance": meta.get("provenance"),
                }
        for f in ("metrics.jsonl", "access.jsonl"):
            if (run / f).is_file():
                shutil.copyfile(run / f, dest / f)
        write_json(dest / "run.json", d)
        names.append(d["name"])
    return names


# --------------------------------------------------------------------------- report
def _arrays(draws: dict[str, Any], key: str, names: list[str]) -> tuple[np.ndarray, np.ndarray]:
    """Points (S,) and draws (S, B) of named dumps (an undefined AP as NaN)."""
    pts = np.array([np.nan if draws[n][key][0] is None else draws[n][key][0] for n in names])
    return pts, np.stack([np.asarray(draws[n][key][1]) for n in names])


def _load_split(
    out: Path,
    recs: dict[str, dict[str, Any]],
    split: str,
    conditions: tuple[str, ...],
    with_draws: bool = True,
) -> tuple[dict[str, Any], dict[str, bool]]:
    """Frame-draw APs of every ``<run>@<condition>`` dump of ``split`` (``with_draws`` False:
    the APs on all frames alone, draws None), and per condition whether its frames show the
    clear frames' scenes (the same ground truth)."""
    dumps = {}
    for name in recs:
        for cond in conditions:
            path = out / "runs" / name / f"{split}-{cond}.jsonl.gz"
            if path.is_file():
                dumps[f"{name}@{cond}"] = read_dump(path)
    if not dumps:
        return {}, {}
    sizes = {len(g) for _, g, _ in dumps.values()}
    if len(sizes) != 1:
        raise DataError(f"the {split} dumps hold different frame counts: {sorted(sizes)}")
    draws: dict[str, Any]
    if with_draws:
        counts = resample_counts(sizes.pop(), N_BOOT, seed=0)
        draws = {n: frame_draw_aps(p, g, counts, KEYS, ignore=i) for n, (p, g, i) in dumps.items()}
    else:
        aps = {n: evaluate(p, g, ignore=i) for n, (p, g, i) in dumps.items()}
        draws = {n: {k: (ap[k], None) for k in KEYS} for n, ap in aps.items()}
    first = next(iter(recs))
    same = {}
    for cond in conditions:
        a, b = dumps.get(f"{first}@{CLEAR_NAME}"), dumps.get(f"{first}@{cond}")
        if a is not None and b is not None:
            same[cond] = all(np.array_equal(x, y) for x, y in zip(a[1], b[1], strict=True))
    return draws, same


def _cells(recs: dict[str, dict[str, Any]]) -> dict[Cell, dict[int, str]]:
    by: dict[Cell, dict[int, str]] = {}
    for name, r in recs.items():
        cell = (r["stack"], r["mode"], r["n_r"], r.get("trained_on", CLEAR_NAME))
        by.setdefault(cell, {})[r["seed"]] = name
    order = {c: i for i, c in enumerate(DATA_CONDITIONS)}
    return dict(
        sorted(
            by.items(), key=lambda kv: (order[kv[0][3]], kv[0][0], kv[0][1] or "", kv[0][2] or 0)
        )
    )


def _label(c: Cell) -> str:
    base = c[0] if c[1] is None else f"{c[0]} {c[1]} n_R {c[2]}"
    return base if c[3] == CLEAR_NAME else f"{base}, trained on {c[3]}"


def report(out: Path, conditions: tuple[str, ...], tol: float = TOL_AP) -> dict[str, Any]:
    """Every table from the dumps under ``out/runs``; writes results.json, table.md, plot."""
    recs = {p.parent.name: read_json(p) for p in sorted((out / "runs").glob("*/run.json"))}
    if not recs:
        raise DataError(f"no runs under {out / 'runs'} (collect them first)")
    draws, same = _load_split(out, recs, "test", conditions)
    cells = _cells(recs)
    doc: dict[str, Any] = {
        "provenance": provenance(),
        "conditions": list(conditions),
        "same_scenes_as_clear": same,
        "n_draws": N_BOOT,
        "runs": list(recs.values()),
    }
    table_cells: list[dict[str, Any]] = []
    drops: list[dict[str, Any]] = []
    for cell, seeds in cells.items():
        names = [seeds[s] for s in sorted(seeds)]
        entry: dict[str, Any] = {"cell": list(cell), "label": _label(cell), "seeds": sorted(seeds)}
        entry["ap"] = {
            cond: {k: runs_interval(draws, k, [f"{n}@{cond}" for n in names]) for k in KEYS}
            for cond in conditions
        }
        table_cells.append(entry)
        for cond in conditions[1:]:
            at, clear = [f"{n}@{cond}" for n in names], [f"{n}@{CLEAR_NAME}" for n in names]
            drops.append({"cell": list(cell), "label": _label(cell), "condition": cond,
                          **{k: runs_interval(draws, k, at, clear) for k in KEYS}})  # fmt: skip
    doc.update(cells=table_cells, drops=drops, comparisons=comparisons(cells, draws, conditions))
    doc["n_r_star"] = n_r_star(out, recs, cells, draws, conditions, tol)
    write_json(out / "results.json", doc)
    (out / "table.md").write_text(table(doc))
    plot(doc, out / "robustness.png")
    return doc


def comparisons(
    cells: dict[Cell, dict[int, str]], draws: dict[str, Any], conditions: tuple[str, ...]
) -> list[dict[str, Any]]:
    """Paired by seed, per condition and as a change from clear (the double difference):
    each cell with the radar and the camera minus the camera alone ("over C"), each cell with
    the radar and another sensor minus the full-array radar alone ("over R"), both among runs
    trained under the same condition; and each cell trained on a mix minus the same cell
    trained on clear ("mix over clear")."""
    out = []
    n_full = max((c[2] for c in cells if c[2] is not None), default=None)
    for cell, seeds in cells.items():
        parts, trained = cell[0].split("+"), cell[3]
        pairs: list[tuple[str, Cell]] = []
        if "R" in parts and "C" in parts:
            pairs.append(("over C", ("C", None, None, trained)))
        if "R" in parts and len(parts) > 1:
            pairs.append(("over R", ("R", "heuristic", n_full, trained)))
        if trained != CLEAR_NAME:
            pairs.append(("mix over clear", (cell[0], cell[1], cell[2], CLEAR_NAME)))
        for kind, other in pairs:
            if other in cells and set(seeds) & set(cells[other]):
                out.append(_paired(kind, cell, other, seeds, cells[other], draws, conditions))
    return out


def _paired(
    kind: str,
    a: Cell,
    b: Cell,
    seeds_a: dict[int, str],
    seeds_b: dict[int, str],
    draws: dict[str, Any],
    conditions: tuple[str, ...],
) -> dict[str, Any]:
    common = sorted(set(seeds_a) & set(seeds_b))
    na, nb = [seeds_a[s] for s in common], [seeds_b[s] for s in common]
    entry: dict[str, Any] = {"kind": kind, "a": _label(a), "b": _label(b), "seeds": common,
                             "diff": {}, "change_from_clear": {}}  # fmt: skip
    for cond in conditions:
        at = [f"{n}@{cond}" for n in na], [f"{n}@{cond}" for n in nb]
        entry["diff"][cond] = {k: runs_interval(draws, k, *at) for k in KEYS}
        if cond == CLEAR_NAME:
            continue
        clear = [f"{n}@{CLEAR_NAME}" for n in na], [f"{n}@{CLEAR_NAME}" for n in nb]
        change = {}
        for k in KEYS:
            (pa, da), (pb, db) = _arrays(draws, k, at[0]), _arrays(draws, k, at[1])
            (pc, dc), (pd, dd) = _arrays(draws, k, clear[0]), _arrays(draws, k, clear[1])
            change[k] = seeds_frames_interval(pa - pb, da - db, pc - pd, dc - dd)
        entry["change_from_clear"][cond] = change
    return entry


def n_r_star(
    out: Path,
    recs: dict[str, dict[str, Any]],
    cells: dict[Cell, dict[int, str]],
    test_draws: dict[str, Any],
    conditions: tuple[str, ...],
    tol: float,
) -> dict[str, Any]:
    """Per condition: n_R* of each stack with the radar and design mode trained on clear, read
    off validation (``receiver.read_off``: the validation APs on all frames), beside reduced -
    full on test (``test_draws``: the test dumps' frame-draw APs)."""
    recs = {n: r for n, r in recs.items() if r.get("trained_on", CLEAR_NAME) == CLEAR_NAME}
    cells = {c: s for c, s in cells.items() if c[3] == CLEAR_NAME}
    draws, _ = _load_split(out, recs, "val", conditions, with_draws=False)
    n_full = max((c[2] for c in cells if c[2] is not None), default=None)
    if n_full is None:
        return {}
    result: dict[str, Any] = {}
    for cond in conditions:
        val = {
            n: {"run": recs[n], "val": {METRIC: draws[f"{n}@{cond}"][METRIC][0]}}
            for n in recs
            if f"{n}@{cond}" in draws and recs[n]["n_r"] is not None
        }
        per = read_off(val, n_full, tol, METRIC) if val else {}
        per = {who: r for who, r in per.items() if r["val_ap"]}  # designs that were trained
        reduced = []
        for cell, seeds in cells.items():
            full = cells.get((cell[0], "heuristic", n_full, CLEAR_NAME))
            if cell[2] is None or cell[2] == n_full or full is None:
                continue
            common = sorted(set(seeds) & set(full))
            if common:
                a = [f"{seeds[s]}@{cond}" for s in common]
                b = [f"{full[s]}@{cond}" for s in common]
                reduced.append(
                    {
                        "cell": list(cell),
                        "seeds": common,
                        **{k: runs_interval(test_draws, k, a, b) for k in KEYS},
                    }
                )
        result[cond] = {"read_off": per, "reduced_minus_full_test": reduced}
    return {"metric": METRIC, "tol": tol, "n_full": n_full, "by_condition": result}


# --------------------------------------------------------------------------- table, plot
def _ci(iv: dict[str, Any], sign: str = "") -> str:
    if iv["point"] is None or not np.isfinite(iv["point"]):
        return "-"
    lo, hi = iv["ci95"]
    return f"{iv['point']:{sign}.1f} [{lo:{sign}.1f}, {hi:{sign}.1f}]"


def _grid(
    title: str,
    rows: list[tuple[str, dict[str, Any]]],
    conds: list[str],
    sign: str = "",
    n: str = "seeds",
) -> list[str]:
    lines = [
        "",
        title,
        "",
        f"| | {n} | " + " | ".join(conds) + " |",
        "|---|---|" + "---|" * len(conds),
    ]
    for label, row in rows:
        cols = [_ci(row["by"][c], sign) if c in row["by"] else "" for c in conds]
        lines.append(f"| {label} | {row['n']} | " + " | ".join(cols) + " |")
    return lines


def statement(doc: dict[str, Any], key: str = METRIC) -> list[str]:
    """For each comparison: under which conditions its difference grows, shrinks or stays
    within the noise against clear (the interval of the double difference), whatever the
    outcome."""
    lines = []
    for g in doc["comparisons"]:
        grows: list[str] = []
        shrinks: list[str] = []
        unresolved: list[str] = []
        for cond, ch in g["change_from_clear"].items():
            lo, hi = ch[key]["ci95"]
            (grows if lo > 0 else shrinks if hi < 0 else unresolved).append(cond)
        lines.append(
            f"- {g['a']} - {g['b']} ({key}, seeds {g['seeds']}): the difference grows under "
            f"{', '.join(grows) or 'no condition'}; shrinks under {', '.join(shrinks) or 'none'};"
            f" the change is within the noise under {', '.join(unresolved) or 'none'}."
        )
    return lines


def table(doc: dict[str, Any]) -> str:
    conds = doc["conditions"]
    lines = [
        f"Test AP@0.5 (percent, DontCare protocol), mean over seeds with a 95 % interval whose "
        f"{doc['n_draws']} draws resample the test frames and the seeds; each model trained "
        "under one condition (clear unless named) and scored on every condition's test split "
        "(its frames' scenes "
        + ", ".join(
            f"{c}: {'same as clear' if s else 'own layout'}"
            for c, s in doc["same_scenes_as_clear"].items()
            if c != CLEAR_NAME
        )
        + ").",
    ]
    for key, name in (("apbev", "BEV AP"), ("ap3d", "3D AP")):
        rows = [
            (c["label"], {"n": len(c["seeds"]), "by": {k: v[key] for k, v in c["ap"].items()}})
            for c in doc["cells"]
        ]
        lines += _grid(f"**{name}** per stack x condition:", rows, conds)
    drops = [c for c in conds if c != CLEAR_NAME]
    for key, name in (("apbev", "BEV AP"), ("ap3d", "3D AP")):
        rows = []
        for c in doc["cells"]:
            by = {d["condition"]: d[key] for d in doc["drops"] if d["label"] == c["label"]}
            rows.append((c["label"], {"n": len(c["seeds"]), "by": by}))
        lines += _grid(
            f"**Drop from clear, {name}** (condition - clear, paired by seed and frame):",
            rows,
            drops,
            "+",
        )
    if doc["comparisons"]:
        for key, name in (("apbev", "BEV AP"), ("ap3d", "3D AP")):
            rows = []
            for g in doc["comparisons"]:
                n = len(g["seeds"])
                by = {c: v[key] for c, v in g["diff"].items()}
                rows.append((f"{g['a']} - {g['b']}", {"n": n, "by": by}))
                by = {c: v[key] for c, v in g["change_from_clear"].items()}
                rows.append(("its change from clear", {"n": n, "by": by}))
            lines += _grid(
                f"**What a sensor or the mix adds, {name}** (paired by seed and frame; the "
                "change from clear is the double difference):",
                rows,
                conds,
                "+",
            )
        lines += ["", f"Read off the {METRIC} intervals:", ""] + statement(doc)
    lines += _n_r_lines(doc.get("n_r_star") or {})
    return "\n".join(lines) + "\n"


def _n_r_lines(nrs: dict[str, Any]) -> list[str]:
    if not nrs:
        return []
    lines = [
        "",
        f"**n_R\\* per condition**, read off validation ({nrs['metric']}: the smallest "
        f"n_R whose mean validation AP is within {nrs['tol']:g} of the full array's "
        f"{nrs['n_full']}, among the n_R trained); test reduced - full beside it:",
        "",
        "| condition | stack, design | n_R* | validation AP by n_R | test BEV AP, reduced - full |",
        "|---|---|---|---|---|",
    ]
    for cond, entry in nrs["by_condition"].items():
        for who, r in entry["read_off"].items():
            stack, mode = who.rsplit(" ", 1)
            vals = ", ".join(f"{n}: {v:.1f}" for n, v in r["val_ap"].items())
            tests = "; ".join(
                f"n_R {x['cell'][2]}: {_ci(x['apbev'], '+')}"
                for x in entry["reduced_minus_full_test"]
                if x["cell"][0] == stack and x["cell"][1] == mode
            )
            lines.append(
                f"| {cond} | {who} | {r['n_r_star']} | {vals}; full "
                f"{r['full_array_val_ap']:.1f} | {tests} |"
            )
    return lines


def plot(doc: dict[str, Any], path: Path) -> None:
    """Test BEV AP per condition, one group of bars per condition, one bar per cell."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    conds, cells = doc["conditions"], doc["cells"]
    fig, ax = plt.subplots(figsize=(10, 3.8))
    width = 0.8 / max(len(cells), 1)
    for i, c in enumerate(cells):
        ivs = [c["ap"][k]["apbev"] for k in conds]
        mean = np.array([iv["point"] for iv in ivs], dtype=float)
        lo = np.array([iv["ci95"][0] for iv in ivs], dtype=float)
        hi = np.array([iv["ci95"][1] for iv in ivs], dtype=float)
        x = np.arange(len(conds)) + (i - (len(cells) - 1) / 2) * width
        ax.bar(
            x,
            mean,
            width,
            yerr=[mean - lo, hi - mean],
            capsize=2,
            label=f"{c['label']} ({len(c['seeds'])} seeds)",
        )
    ax.set_xticks(np.arange(len(conds)), conds)
    ax.set_ylabel("test BEV AP@0.5 (%)")
    ax.set_title("each model scored under each condition (trained on clear unless named)")
    ax.grid(axis="y", alpha=0.3)
    ax.legend(fontsize=7, ncol=2)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    ap = module_parser(MODULE, __doc__.splitlines()[0])
    ap.add_argument("runs", type=Path, nargs="*", help="deeperradar-train run directories")
    ap.add_argument("--out", type=Path, default=Path("docs/results/robustness"))
    ap.add_argument(
        "--conditions",
        default=",".join(CONDITION_NAMES),
        help="comma-separated (default: every condition)",
    )
    ap.add_argument("--tol", type=float, default=TOL_AP, help="n_R* tolerance, AP points")
    args = ap.parse_args(argv)
    conds = tuple(c.strip() for c in args.conditions.split(",") if c.strip())
    unknown = [c for c in conds if c not in CONDITION_NAMES]
    if unknown or CLEAR_NAME not in conds:
        ap.error(
            f"--conditions must include clear and name known ones ({', '.join(CONDITION_NAMES)})"
        )
    if args.runs:  # else: the report again from the dumps already under --out
        collect(args.runs, args.out, conds)
    doc = report(args.out, conds, args.tol)
    sys.stdout.write(table(doc))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
