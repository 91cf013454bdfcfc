"""Report of runs trained with the converged recipe: learning curves, test AP, paired differences.

Input: run directories of ``deeperradar-train`` (``checkpoint.pt``, ``metrics.json``,
``metrics.jsonl``) whose test predictions were dumped by ``deeperradar-eval --split test
--dump-preds RUN/test.jsonl.gz`` (the sealed split's one logged read). Output, in ``--out``:

* ``runs/<name>/`` per run: ``run.json`` (stack, mode, n_r, seed, the configuration, the best
  validation step, the test AP recomputed from the dump), ``metrics.jsonl`` (the learning curve,
  the design's phase and sample/deploy agreement), ``test.jsonl.gz`` (the dump) and
  ``access.jsonl`` (the run's logged split reads);
* ``results.json`` and ``table.md``: test 3D / BEV AP@0.5 (DontCare) per run with a bootstrap
  95 % interval over test frames, and learned - heuristic at the same n_R and seed, paired on the
  same frames; over seeds (``pooled``): each (stack, mode, n_R)'s mean AP, learned - heuristic
  and reduced - full array paired by seed, with intervals whose draws resample the test frames
  and the seeds together (``eval.bootstrap.seeds_frames_interval``);
* ``curves.png``: validation AP against step for every run.

Every choice (the step each run ends on) was made on validation; the test split is read once
per run, through ``deeperradar-eval``.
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
from deeperradar.hwconfig.files import write_atomic

from ..checkpoint import read_payload
from ..eval.ap import evaluate
from ..eval.bootstrap import bootstrap_ap, frame_draw_aps, resample_counts, runs_interval
from ..eval.preds import read_predictions
from ..provenance import portable_provenance, provenance
from .records import renamed

MODULE = "deeperradar.training.experiments.recipe_report"
KEYS = ("ap3d", "apbev", "ap3d_0_50", "ap3d_50_100", "apbev_0_50", "apbev_50_100")
N_BOOT = 1000


def describe(run: Path) -> dict[str, Any]:
    """Name, stack, mode, n_R and seed of a run, from its checkpoint's configuration."""
    cfg = json.loads(read_payload(run / "checkpoint.pt")["config"])
    mimo = cfg["model"]["mimo"]
    metrics = renamed(json.loads((run / "metrics.json").read_text()))
    n_r = metrics["mimo"]["n_r"]
    stack = cfg["model"]["detector"]["stack"]
    name = f"{stack.replace('+', '')}-{mimo['mode']}-{n_r}-s{cfg['seed']}"
    return {"name": name, "stack": stack, "mode": mimo["mode"], "n_r": n_r,
            "rx": metrics["mimo"]["rx"], "seed": cfg["seed"], "config": cfg,
            "best_val": metrics.get("best_val"), "weights": metrics.get("weights"),
            "agreement": agreement(run) if mimo["mode"] != "heuristic" else None,
            "train_provenance": portable_provenance(metrics.get("provenance"))}  # fmt: skip


def agreement(run: Path) -> dict[str, float] | None:
    """The learned design's sample/deploy agreement over its learning phase (the share of
    training-time samples equal to the subset it deploys): at its end and at its highest;
    None when its log has no learning phase."""
    recs = [json.loads(ln) for ln in (run / "metrics.jsonl").read_text().splitlines() if ln]
    learn = [float(r["agree"]) for r in recs if r.get("phase") == "learn" and "agree" in r]
    if not learn:
        return None
    return {"end_of_learning": learn[-1], "max": max(learn)}


def _load(run: Path) -> tuple[list[np.ndarray], list[np.ndarray], list[np.ndarray]]:
    frames = read_predictions(run / "test.jsonl.gz")
    ignore = [np.zeros(len(f.gt), bool) if f.ignore is None else f.ignore for f in frames]
    return [f.pred for f in frames], [f.gt for f in frames], ignore


def _interval(entry: dict[str, Any]) -> dict[str, Any]:
    """AP and its 95 % interval (and the paired difference with its interval, for a pair)."""
    out = {"ap": entry["ap"], "lo": entry["ci95"][0], "hi": entry["ci95"][1]}
    if "diff" in entry:
        d = entry["diff"]
        out.update(diff=d["point"], diff_lo=d["ci95"][0], diff_hi=d["ci95"][1])
    return out


def report(runs: list[Path], out: Path) -> dict[str, Any]:
    """Copy the runs into ``out/runs`` and write results.json and table.md; returns the doc."""
    rows, dumps = [], {}
    for run in runs:
        d = describe(run)
        preds, gts, ignore = _load(run)
        boot = bootstrap_ap(preds, gts, n_resamples=N_BOOT, ignore=ignore)
        d["test"] = {k: _interval(boot[k]) for k in KEYS}
        miss = evaluate(preds, gts, ignore=ignore, ignored="miss")  # every box a target
        d["test_miss"] = {k: miss[k] for k in ("ap3d", "apbev")}
        d["n_test_frames"] = len(gts)
        dumps[d["name"]] = (preds, gts, ignore)
        dest = out / "runs" / d["name"]
        dest.mkdir(parents=True, exist_ok=True)
        for f in ("metrics.jsonl", "test.jsonl.gz", "access.jsonl"):
            if (run / f).is_file():  # access.jsonl: the run's logged split reads
                shutil.copyfile(run / f, dest / f)
        write_atomic(dest / "run.json", json.dumps(d, indent=1) + "\n")
        rows.append(d)
    pairs = []
    for r in rows:
        if r["mode"] != "learned":
            continue
        twin = f"{r['stack'].replace('+', '')}-heuristic-{r['n_r']}-s{r['seed']}"
        if twin not in dumps:
            continue
        preds, gts, ignore = dumps[r["name"]]
        boot = bootstrap_ap(preds, gts, n_resamples=N_BOOT, baseline=dumps[twin][0], ignore=ignore)
        pairs.append({"learned": r["name"], "heuristic": twin,
                      **{k: _interval(boot[k]) for k in ("ap3d", "apbev")}})  # fmt: skip
    doc = {"provenance": provenance(), "runs": [{k: v for k, v in r.items() if k != "config"}
                                                for r in rows], "pairs": pairs,
           "pooled": pooled(rows, dumps)}  # fmt: skip
    write_atomic(out / "results.json", json.dumps(doc, indent=1) + "\n")
    write_atomic(out / "table.md", table(doc))
    curves(runs, [r["name"] for r in rows], out / "curves.png")
    return doc


Cell = tuple[str, str, int]  # stack, mode, n_R


def pooled(rows: list[dict[str, Any]], dumps: dict[str, Any]) -> dict[str, Any]:
    """Over seeds: each cell's mean AP, learned - heuristic and reduced - full (paired by
    seed); every interval's draws resample the test frames (one draw shared by all runs) and
    the seeds together."""
    by_cell: dict[Cell, dict[int, str]] = {}
    for r in rows:
        by_cell.setdefault((r["stack"], r["mode"], r["n_r"]), {})[r["seed"]] = r["name"]
    n_frames = {len(gts) for _, gts, _ in dumps.values()}
    if len(n_frames) != 1:
        raise DataError(f"the runs were scored on different test sets: {sorted(n_frames)} frames")
    counts = resample_counts(n_frames.pop(), N_BOOT, seed=0)
    keys = ("ap3d", "apbev")
    draws = {n: frame_draw_aps(p, g, counts, keys, ignore=i) for n, (p, g, i) in dumps.items()}
    undefined = [f"{n} {k}" for n, d in draws.items() for k in keys if d[k][0] is None]
    if undefined:
        raise DataError(f"test dumps without ground truth for: {', '.join(undefined)}")

    def pair(a: Cell, b: Cell, kind: str) -> dict[str, Any] | None:
        common = sorted(set(by_cell.get(a, {})) & set(by_cell.get(b, {})))
        if not common:
            return None
        na, nb = [by_cell[a][s] for s in common], [by_cell[b][s] for s in common]
        return {"kind": kind, "a": list(a), "b": list(b), "seeds": common,
                **{k: runs_interval(draws, k, na, nb) for k in keys}}  # fmt: skip

    cells = [{"stack": c[0], "mode": c[1], "n_r": c[2], "seeds": sorted(seeds),
              **{k: runs_interval(draws, k, [seeds[s] for s in sorted(seeds)]) for k in keys}}
             for c, seeds in sorted(by_cell.items())]  # fmt: skip
    n_full = max(c[2] for c in by_cell)
    pairs = []
    for stack, mode, n in sorted(by_cell):
        if mode == "learned":
            pairs.append(pair((stack, mode, n), (stack, "heuristic", n), "learned - heuristic"))
        if n < n_full:
            pairs.append(pair((stack, mode, n), (stack, "heuristic", n_full), "reduced - full"))
    return {"cells": cells, "pairs": [p for p in pairs if p is not None], "n_draws": N_BOOT}


def _pooled_table(pool: dict[str, Any]) -> list[str]:
    def ci(iv: dict[str, Any], sign: str = "") -> str:
        lo, hi = iv["ci95"]
        return f"{iv['point']:{sign}.1f} [{lo:{sign}.1f}, {hi:{sign}.1f}]"

    lines = [
        "",
        "Over seeds: mean test AP, the interval's draws resampling test frames and seeds:",
        "",
        "| stack | mode | n_R | seeds | BEV AP | 3D AP |",
        "|---|---|---|---|---|---|",
    ]
    for c in pool["cells"]:
        lines.append(
            f"| {c['stack']} | {c['mode']} | {c['n_r']} | {len(c['seeds'])} | "
            f"{ci(c['apbev'])} | {ci(c['ap3d'])} |"
        )
    lines += ["", "Paired by seed (same test frames), over seeds and frames:", "",
              "| difference | seeds | BEV AP diff [95 %] | 3D AP diff [95 %] |",
              "|---|---|---|---|"]  # fmt: skip
    for p in pool["pairs"]:
        name = f"{p['a'][0]}: {p['a'][1]} n_R {p['a'][2]} - {p['b'][1]} n_R {p['b'][2]}"
        lines.append(f"| {name} | {len(p['seeds'])} | {ci(p['apbev'], '+')} | "
                     f"{ci(p['ap3d'], '+')} |")  # fmt: skip
    return lines


def _miss(run: dict[str, Any]) -> str:
    m = run.get("test_miss")
    return "-" if not m else f"{m['apbev']:.1f} / {m['ap3d']:.1f}"


def _ci(e: dict[str, Any], diff: bool = False) -> str:
    if diff:
        return f"{e['diff']:+.1f} [{e['diff_lo']:+.1f}, {e['diff_hi']:+.1f}]"
    return f"{e['ap']:.1f} [{e['lo']:.1f}, {e['hi']:.1f}]"


def table(doc: dict[str, Any]) -> str:
    lines = [
        "Test split, AP@0.5 in percent with a bootstrap 95 % interval over test frames "
        f"({N_BOOT} draws),",
        "under the DontCare protocol (boxes the sensors cannot see are neither hits nor misses;",
        "the last column counts every box as a target). Each run ends on its best validation step.",
        "",
        "| run | Rx | best val step | val BEV / 3D | test BEV AP | test 3D AP | 3D 0-50 m "
        "| 3D 50-100 m | BEV / 3D, misses counted |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in doc["runs"]:
        b, t = r["best_val"] or {}, r["test"]
        lines.append(
            f"| {r['name']} | {r['rx']} | {b.get('step')} | {b.get('apbev', 0):.1f} / "
            f"{b.get('ap3d', 0):.1f} | {_ci(t['apbev'])} | {_ci(t['ap3d'])} | "
            f"{_ci(t['ap3d_0_50'])} | {_ci(t['ap3d_50_100'])} | {_miss(r)} |"
        )
    agree = [(r["name"], r["agreement"]) for r in doc["runs"] if r.get("agreement")]
    if agree:
        lines += ["", "Sample/deploy agreement of the learned designs (share of training-time "
                  "samples equal to the deployed subset) at the end of the learning phase "
                  "(its highest): " + ", ".join(f"{n} {a['end_of_learning']:.2f} ({a['max']:.2f})"
                                                for n, a in agree) + "."]  # fmt: skip
    if doc["pairs"]:
        lines += ["", "Learned - heuristic, same n_R and seed, paired on the same test frames:", "",
                  "| learned | heuristic | BEV AP diff [95 %] | 3D AP diff [95 %] |",
                  "|---|---|---|---|"]  # fmt: skip
        for p in doc["pairs"]:
            lines.append(f"| {p['learned']} | {p['heuristic']} | {_ci(p['apbev'], True)} | "
                         f"{_ci(p['ap3d'], True)} |")  # fmt: skip
    if doc.get("pooled"):
        lines += _pooled_table(doc["pooled"])
    return "\n".join(lines) + "\n"


def curves(runs: list[Path], names: list[str], path: Path) -> None:
    """Validation BEV and 3D AP against step, one line per run."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(10, 3.8), sharex=True)
    for run, name in zip(runs, names, strict=True):
        recs = [renamed(json.loads(ln)) for ln in (run / "metrics.jsonl").read_text().splitlines()]
        val = [r for r in recs if "val" in r]
        steps = [r["step"] for r in val]
        for ax, key in zip(axes, ("apbev", "ap3d"), strict=True):
            ax.plot(steps, [r["val"][key] for r in val], marker="o", ms=3, label=name)
    for ax, title in zip(axes, ("validation BEV AP@0.5", "validation 3D AP@0.5"), strict=True):
        ax.set_title(title)
        ax.set_xlabel("step")
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    ap = module_parser(MODULE, __doc__.splitlines()[0])
    ap.add_argument("runs", type=Path, nargs="+", help="deeperradar-train run directories")
    ap.add_argument("--out", type=Path, default=Path("docs/results/recipe"))
    args = ap.parse_args(argv)
    missing = [str(r) for r in args.runs if not (r / "test.jsonl.gz").is_file()]
    if missing:
        ap.error(f"no test.jsonl.gz (deeperradar-eval --dump-preds) in {', '.join(missing)}")
    doc = report(args.runs, args.out)
    sys.stdout.write(table(doc))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
