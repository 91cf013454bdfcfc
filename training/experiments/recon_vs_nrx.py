"""Experiment (paper Q1, Fig. 3): reconstruction PSNR vs n_R, heuristic vs learned Rx layouts.

For every n_R in the list and every seed, it trains a U-Net on heuristic layouts and on a
learned subset, plus learned-budget runs for each lambda, all on the same cached frames
(``recon_loop.train``), then writes ``results.json``, ``results.md``, ``psnr_vs_nrx.png``
and ``learned_layouts.png`` to ``--out``.

Heuristic layouts: seed s trains pool layouts {s, 3 + s, 6 + s} (one uniform, two Sobol),
so the 3 seeds together cover the whole pool of 9 once; the heuristic curve is the mean
(and std) over those 9 runs. At n_R = N_R every layout is the full array, so one set of
seeded full-array runs serves every curve (and its input already is the target).

Learned variants: ``plain`` (relaxed mask forward, then the last 20 % of steps on the hard
mask with the design frozen) and ``st`` (straight-through: hard top-round(kappa) of the
relaxed sample forward, relaxed gradient backward). The budget runs start at
``--kappa-init`` and use each lambda of ``--lambdas``.

Run: ``python -m deeperradar.training.experiments.recon_vs_nrx --out docs/results/recon``
"""

from __future__ import annotations

import argparse
import json
import logging
import time
from collections.abc import Iterator
from contextlib import ExitStack
from dataclasses import asdict
from multiprocessing import get_context
from pathlib import Path
from typing import Any

import numpy as np

from deeperradar.hwconfig.cli_common import add_old_spelling, module_parser
from deeperradar.hwconfig.errors import ConfigError, DeeperRadarError
from deeperradar.hwconfig.files import write_atomic
from deeperradar.hwconfig.profile import DEFAULT_PROFILE, load_profile

from ..mimo import N_UNIFORM, POOL_SIZE, heuristic_pool
from ..provenance import paired_differences, provenance
from ..provenance import summarise as _stats
from ..recon import source_fingerprint
from ..recon_config import ReconTrainConfig
from ..recon_loop import load_or_build_cache, train
from .records import renamed

log = logging.getLogger(__name__)
_COMMAND = "python -m deeperradar.training.experiments.recon_vs_nrx"
_CODE_DIRS = ("hwconfig", "runtime", "training")  # what a run imports


LEARNED_KINDS = {"plain": "learned", "st": "learned_st"}  # variant -> run kind
BUDGET_KINDS = {"plain": "budget", "st": "budget_st"}


def make_jobs(args: argparse.Namespace, n_rx_total: int) -> list[dict[str, Any]]:
    """Every run of the experiment as a dict: kind, n_r/layout/lam, seed, cfg (kwargs)."""
    common = dict(
        profile=args.profile, steps=args.steps, batch=args.batch, n_train=args.n_train,
        n_test=args.n_test, source=args.source, unet_base=args.unet_base, floor_db=args.floor_db,
    )  # fmt: skip
    jobs: list[dict[str, Any]] = []
    per_seed = POOL_SIZE // N_UNIFORM
    for seed in args.seeds:
        for n in args.n_r:
            if n == n_rx_total:
                jobs.append({"kind": "full", "n_r": n, "seed": seed, "layout": 0,
                             "cfg": dict(common, mode="heuristic", n_r=n, seed=seed)})  # fmt: skip
                continue
            for j in range(per_seed):
                layout = seed % N_UNIFORM + N_UNIFORM * j
                jobs.append({"kind": "heuristic", "n_r": n, "seed": seed, "layout": layout,
                             "cfg": dict(common, mode="heuristic", n_r=n, layout=layout,
                                         seed=seed)})  # fmt: skip
            for v in args.variants:
                jobs.append({"kind": LEARNED_KINDS[v], "n_r": n, "seed": seed,
                             "cfg": dict(common, mode="learned", n_r=n, seed=seed,
                                         straight_through=v == "st")})  # fmt: skip
        for lam in args.lambdas:
            for v in args.variants:
                jobs.append({"kind": BUDGET_KINDS[v], "lam": lam, "seed": seed,
                             "cfg": dict(common, mode="budget", n_r=args.kappa_init, lam=lam,
                                         seed=seed, straight_through=v == "st")})  # fmt: skip
    return jobs


def job_tag(job: dict[str, Any]) -> str:
    # "n_rx" in the tag: the run directories keep the names they had before n_R was renamed
    label = {"n_r": "n_rx"}
    keys = ("kind", "n_r", "layout", "lam", "seed")
    return "_".join(f"{label.get(k, k)}{job[k]}" for k in keys if k in job)


def _run(job: dict[str, Any], runs_dir: str, cache_dir: str) -> dict[str, Any]:
    import torch

    torch.set_num_threads(1)
    cfg = ReconTrainConfig(**job["cfg"])
    tag = job_tag(job)
    metrics = train(cfg, Path(runs_dir) / tag, Path(cache_dir), progress=False)
    return {k: v for k, v in job.items() if k != "cfg"} | {"tag": tag, "metrics": metrics}


def _json_safe(obj: Any) -> Any:
    """inf/nan -> strings, so results.json stays standard JSON."""
    if isinstance(obj, float) and not np.isfinite(obj):
        return str(obj)
    if isinstance(obj, dict):
        return {k: _json_safe(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_json_safe(v) for v in obj]
    return obj


def paired_vs_heuristic(results: list[dict[str, Any]], kind: str, n: int) -> dict[str, Any]:
    """Per-seed PSNR differences ``kind - heuristic`` at n_R = n, with their spread.

    Seed s's learned run is paired with the mean of the heuristic runs of the same seed (the
    same U-Net initialisation, batch order and frames; layouts {s, 3+s, 6+s} of the pool).
    Also gives the mean relative gain (% of that seed's heuristic PSNR).
    """

    def by_seed(k: str) -> dict[int, list[float]]:
        out: dict[int, list[float]] = {}
        for r in results:
            if r["kind"] == k and r["n_r"] == n:
                out.setdefault(int(r["seed"]), []).append(float(r["metrics"]["psnr"]))
        return out

    learned, heur = by_seed(kind), by_seed("heuristic")
    seeds = sorted(set(learned) & set(heur))
    if not seeds:
        return {}
    a = [float(np.mean(learned[s])) for s in seeds]
    b = [float(np.mean(heur[s])) for s in seeds]
    out = paired_differences(a, b)
    out["seeds"] = seeds
    out["gain_pct"] = float(np.mean([100.0 * (x / y - 1.0) for x, y in zip(a, b, strict=True)]))
    return out


def summarise(results: list[dict[str, Any]], n_r_list: list[int], n_total: int) -> dict[str, Any]:
    """Mean/std PSNR per n_R and kind, the relative gains, and the budget runs per lambda."""
    kinds = [k for k in LEARNED_KINDS.values() if any(r["kind"] == k for r in results)]
    table = []
    for n in n_r_list:

        def pick(kind: str, key: str = "psnr", n: int = n) -> list[float]:
            want = "full" if n == n_total else kind
            return [float(r["metrics"][key]) for r in results if r["kind"] == want
                    and r["n_r"] == n]  # fmt: skip

        heur = pick("heuristic")
        if not heur:
            continue
        row: dict[str, Any] = {
            "n_r": n,
            "heuristic": _stats(heur),
            "heuristic_best_layout": float(max(heur)),
            "heuristic_input": _stats(pick("heuristic", "psnr_input")),
        }
        for kind in kinds:
            vals = pick(kind)
            if not vals:
                continue
            row[kind] = _stats(vals)
            row[f"{kind}_input"] = _stats(pick(kind, "psnr_input"))
            same = n == n_total  # one set of full-array runs serves every curve
            ratio = row[kind]["mean"] / row["heuristic"]["mean"]
            row[f"{kind}_gain_pct"] = 0.0 if same else 100.0 * (ratio - 1.0)
            if not same:
                row[f"{kind}_paired"] = paired_vs_heuristic(results, kind, n)
                row[f"{kind}_relaxed_mask"] = _stats(pick(kind, "psnr_relaxed_mask"))
                row[f"{kind}_layouts"] = [
                    r["metrics"]["selected_rx"] for r in results if r["kind"] == kind
                    and r["n_r"] == n
                ]  # fmt: skip
        table.append(row)
    budget = []
    keys = sorted({(r["kind"], r["lam"]) for r in results if r["kind"] in BUDGET_KINDS.values()})
    for kind, lam in keys:
        runs = [r for r in results if r["kind"] == kind and r["lam"] == lam]
        budget.append({
            "kind": kind,
            "lambda": lam,
            "kappa": _stats([r["metrics"]["kappa"] for r in runs]),
            "n_r_star": _stats([float(r["metrics"]["n_r_deploy"]) for r in runs]),
            "n_r_star_per_seed": [r["metrics"]["n_r_deploy"] for r in runs],
            "psnr": _stats([float(r["metrics"]["psnr"]) for r in runs]),
            "psnr_input": _stats([float(r["metrics"]["psnr_input"]) for r in runs]),
            "layouts": [r["metrics"]["selected_rx"] for r in runs],
        })  # fmt: skip
    return {"kinds": kinds, "table": table, "budget": budget}


def _ms(s: dict[str, float] | None) -> str:
    return "-" if s is None else f"{s['mean']:.2f} ± {s['std']:.2f}"


def write_markdown(summary: dict[str, Any], meta: dict[str, Any], path: Path) -> None:
    kinds = summary["kinds"]
    names = {"learned": "learned", "learned_st": "learned (ST)"}
    head = (
        "| n_R | heuristic | best heuristic layout | "
        + " | ".join(f"{names[k]} | gain" for k in kinds)
        + " | input: heuristic | "
        + " | ".join(f"input: {names[k]}" for k in kinds)
        + " |"
    )
    lines = [
        "# Reconstruction PSNR vs n_R (mini profile)", "",
        f"PSNR in dB on {meta['n_test']} held-out frames, fixed data range "
        f"[{meta['floor_db']:.1f}, {meta['ceil_db']:.1f}] dB; mean ± std over runs "
        f"(heuristic: 3 seeds x 3 pool layouts = the whole pool of 9 once; learned: "
        f"{len(meta['seeds'])} seeds). Gain = relative PSNR change vs heuristic. 'input' = the "
        "subsampled map itself, before the U-Net. At n_R = 16 the input is the target "
        "(PSNR inf).", "",
        head, "|" + "---:|" * (4 + 3 * len(kinds)),
    ]  # fmt: skip
    for r in summary["table"]:
        cells = [str(r["n_r"]), _ms(r["heuristic"]), f"{r['heuristic_best_layout']:.2f}"]
        for k in kinds:
            cells += [_ms(r.get(k)), f"{r.get(f'{k}_gain_pct', float('nan')):+.2f} %"]
        cells.append(_ms(r["heuristic_input"]))
        cells += [_ms(r.get(f"{k}_input")) for k in kinds]
        lines.append("| " + " | ".join(cells) + " |")
    lines += ["", "Paired per seed (learned - heuristic on the same seed and frames; the heuristic "
              "side is the mean of that seed's 3 pool layouts): differences in dB, their mean ± "
              "std, the 95 % t-interval of the mean, wins/ties/losses over seeds, and whether "
              "the interval excludes 0:", "",
              "| n_R | variant | per seed | mean ± std | 95 % CI | gain | W/T/L | verdict |",
              "|---:|---|---|---:|---:|---:|---:|---|"]  # fmt: skip
    verdicts = {"a > b": "learned > heuristic", "a < b": "learned < heuristic"}
    for r in summary["table"]:
        for k in kinds:
            pd = r.get(f"{k}_paired")
            if not pd:
                continue
            ci = "-" if pd["ci95"] is None else f"[{pd['ci95'][0]:+.2f}, {pd['ci95'][1]:+.2f}]"
            per = ", ".join(f"{d:+.2f}" for d in pd["diffs"])
            lines.append(
                f"| {r['n_r']} | {names[k]} | {per} | {pd['mean']:+.2f} ± {pd['std']:.2f} | "
                f"{ci} | {pd['gain_pct']:+.2f} % | {pd['wins']}/{pd['ties']}/{pd['losses']} | "
                f"{verdicts.get(pd['verdict'], pd['verdict'])} |"
            )
    lines += ["", "Train-time vs deploy-time mask (test PSNR with one train-time mask sample per "
              "frame at the final temperature -- relaxed, or for ST its hard top-k -- vs the "
              "deploy-time hard mask by log alpha):", "",
              "| n_R | " + " | ".join(f"{names[k]}: train-time | {names[k]}: deploy" for k in kinds)
              + " |", "|" + "---:|" * (1 + 2 * len(kinds))]  # fmt: skip
    for r in summary["table"]:
        if not any(f"{k}_relaxed_mask" in r for k in kinds):
            continue
        cells = [str(r["n_r"])]
        for k in kinds:
            cells += [_ms(r.get(f"{k}_relaxed_mask")), _ms(r.get(k))]
        lines.append("| " + " | ".join(cells) + " |")
    lines += ["", "Learned budget (n_R* = round(kappa), deploy-time hard mask; kappa starts at "
              f"{meta['settings']['kappa_init']}):", "",
              "| variant | lambda | kappa | n_R* per seed | PSNR | input PSNR |",
              "|---|---:|---:|---:|---:|---:|"]  # fmt: skip
    for b in summary["budget"]:
        lines.append(
            f"| {b['kind']} | {b['lambda']:g} | {_ms(b['kappa'])} | {b['n_r_star_per_seed']} "
            f"| {_ms(b['psnr'])} | {_ms(b['psnr_input'])} |"
        )
    lines += [
        "",
        f"Settings: {json.dumps(meta['settings'])}",
        "",
        f"Commands: {'; '.join(f'`{c}`' for c in meta['commands'])}",
        f"Wall time: {meta['wall_seconds']:.0f} s",
        "",
    ]
    for i, prov in enumerate(meta.get("provenance", [])):
        v = prov["versions"]
        dirty = ""
        if prov["dirty"]:  # edits outside the packages (docs, bench, tests) cannot move a result
            code = [f for f in prov["dirty_files"] if f.split("/")[0] in _CODE_DIRS]
            where = "/, ".join(_CODE_DIRS) + "/"
            listed = ", ".join(code) if code else "none"
            n_dirty = len(prov["dirty_files"])
            dirty = f" (tree dirty: {n_dirty} tracked files, under {where}: {listed})"
        lines.append(
            f"Provenance of command {i + 1}: commit `{prov['commit']}`{dirty}; Python "
            f"{prov['python']}, torch {v['torch']}, numpy {v['numpy']}, scipy {v['scipy']}, "
            f"onnxruntime {v['onnxruntime']}; CPU {prov['cpu_model']}, {prov['logical_cores']} "
            f"logical cores; torch threads per run {prov.get('run_torch_threads')}, "
            f"{prov.get('workers')} worker process(es); env {prov['thread_env']}; frames "
            f"fingerprint {prov.get('data_fingerprint')}."
        )
    if meta.get("provenance"):
        lines.append("")
    else:
        lines += ["Provenance: not recorded (these runs predate it; the commit that added this "
                  "results file is in the git history).", ""]  # fmt: skip
    path.write_text("\n".join(lines))


def plot(summary: dict[str, Any], profile_name: str, out: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    profile = load_profile(profile_name)
    t = [r for r in summary["table"] if r["n_r"] < profile.n_rx]  # n_R = N_R: input = target
    n = [r["n_r"] for r in t]
    fig, ax = plt.subplots(figsize=(6.5, 4.5))
    curves = [("heuristic", "heuristic layouts (pool of 9)", "o--")]
    curves += [(k, {"learned": "learned", "learned_st": "learned, straight-through"}[k], "s-")
               for k in summary["kinds"]]  # fmt: skip
    for key, label, fmt in curves:
        ax.errorbar(n, [r[key]["mean"] for r in t], yerr=[r[key]["std"] for r in t], fmt=fmt,
                    capsize=3, label=label)  # fmt: skip
    notes = []
    for b in summary["budget"]:
        label = f"{b['kind']} n_R* (lambda={b['lambda']:g})"
        if b["n_r_star"]["mean"] >= profile.n_rx - 0.5:
            notes.append(f"{label}: n_R* = {profile.n_rx} (full array)")
            continue
        ax.errorbar(b["n_r_star"]["mean"], b["psnr"]["mean"], xerr=b["n_r_star"]["std"],
                    yerr=b["psnr"]["std"], fmt="*", ms=14, capsize=3, label=label)  # fmt: skip
    if notes:
        ax.text(0.02, 0.02, "\n".join(notes), transform=ax.transAxes, fontsize=7)
    ax.set_xlabel("number of receivers n_R")
    ax.set_ylabel("PSNR (dB)")
    ax.set_title(f"RA-map reconstruction, {profile_name} profile (n_R = 16: input = target)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, loc="upper left")
    fig.tight_layout()
    fig.savefig(out / "psnr_vs_nrx.png", dpi=120)
    plt.close(fig)

    az = np.asarray(profile.rx_az, dtype=np.float64)  # (R,)
    rows = [(f"{k} n_R={r['n_r']}", r[f"{k}_layouts"]) for k in summary["kinds"] for r in t
            if f"{k}_layouts" in r]  # fmt: skip
    rows += [(f"{b['kind']} lambda={b['lambda']:g}", b["layouts"]) for b in summary["budget"]]
    for r in t[:1]:  # one heuristic row for reference
        uniform0 = list(heuristic_pool(profile.rx_az, r["n_r"])[0])
        rows.append((f"heuristic n_R={r['n_r']} (uniform layout 0)", [uniform0]))
    fig, ax = plt.subplots(figsize=(8, 0.35 * len(rows) + 1.2))
    for i, (label, layouts) in enumerate(rows):
        freq = np.zeros(profile.n_rx)
        for lay in layouts:
            freq[list(lay)] += 1.0 / len(layouts)
        ax.scatter(az, np.full_like(az, i), s=50, facecolors="none", edgecolors="0.6")
        ax.scatter(az, np.full_like(az, i), s=50 * freq, c="C3")
        ax.text(az.max() + 2, i, label, va="center", fontsize=7)
    ax.set_yticks([])
    ax.invert_yaxis()
    ax.set_xlabel("Rx azimuth position (half-wavelengths at the design frequency)")
    ax.set_title("Learned Rx layouts (dot area = fraction of seeds that keep the Rx)", fontsize=9)
    ax.set_xlim(az.min() - 2, az.max() + 30)
    fig.tight_layout()
    fig.savefig(out / "learned_layouts.png", dpi=120)
    plt.close(fig)


def build_parser() -> argparse.ArgumentParser:
    ap = module_parser("deeperradar.training.experiments.recon_vs_nrx", __doc__.split("\n")[0])
    ap.add_argument("--profile", default=DEFAULT_PROFILE)
    n_r = ap.add_argument("--n-r", type=int, nargs="+", default=[3, 5, 7, 9, 12, 16])
    add_old_spelling(ap, "--n-rx", n_r)
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--lambdas", type=float, nargs="+", default=[5e-4, 1e-4, 2e-5])
    ap.add_argument("--kappa-init", type=float, default=12.0)
    ap.add_argument("--steps", type=int, default=200)
    ap.add_argument("--batch", type=int, default=8)
    ap.add_argument("--n-train", type=int, default=128)
    ap.add_argument("--n-test", type=int, default=32)
    ap.add_argument("--source", default="synthetic")
    ap.add_argument("--unet-base", type=int, default=8)
    ap.add_argument("--floor-db", type=float, default=0.0)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--out", type=Path, default=Path("docs/results/recon"))
    ap.add_argument("--runs-dir", type=Path, default=Path("runs/recon_vs_nrx"))
    ap.add_argument(
        "--variants",
        nargs="+",
        choices=sorted(LEARNED_KINDS),
        default=["plain", "st"],
        help="learned/budget variants: plain relaxed mask, st = straight-through",
    )
    ap.add_argument(
        "--resume",
        action="store_true",
        help="keep the runs already in --out/results.json, run only the missing ones",
    )
    ap.add_argument("--replot", action="store_true", help="only redo md/png from results.json")
    return ap


def _finished_run(job: dict[str, Any], runs_dir: Path, fingerprint: str) -> dict[str, Any] | None:
    """The result of a job whose run directory holds a finished run on the same frames."""
    path = runs_dir / job_tag(job) / "metrics.json"
    if not path.is_file():
        return None
    try:
        saved = renamed(json.loads(path.read_text()))
    except (OSError, json.JSONDecodeError):
        return None  # half-written by an older version: run it again
    want = asdict(ReconTrainConfig(**job["cfg"]))
    if saved.get("config") != want or saved.get("data_fingerprint") != fingerprint:
        return None
    metrics = {k: v for k, v in saved.items() if k != "config"}
    return {k: v for k, v in job.items() if k != "cfg"} | {"tag": job_tag(job), "metrics": metrics}


def _write_json(path: Path, blob: dict[str, Any]) -> None:
    write_atomic(path, json.dumps(_json_safe(blob), indent=2))  # a kill never leaves half a file


def main(argv: list[str] | None = None) -> int:
    import sys

    args = build_parser().parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(message)s")
    try:
        return _main(args, argv if argv is not None else sys.argv[1:])
    except (DeeperRadarError, OSError, json.JSONDecodeError) as err:
        log.error("%s", err)  # one line, no traceback
        return 2


def _main(args: argparse.Namespace, argv: list[str]) -> int:
    profile = load_profile(args.profile)
    if args.replot:
        blob = renamed(json.loads((args.out / "results.json").read_text()))
        summary = summarise(blob["runs"], args.n_r, profile.n_rx)
        write_markdown(summary, blob["meta"], args.out / "results.md")
        plot(summary, profile.name, args.out)
        return 0
    t0 = time.perf_counter()
    jobs = make_jobs(args, profile.n_rx)
    base = ReconTrainConfig(**jobs[0]["cfg"])
    cache_dir = args.runs_dir / "cache"
    load_or_build_cache(base, profile, cache_dir)  # once, before the workers start
    fingerprint = source_fingerprint(profile, base.source, base.data_seed)
    args.out.mkdir(parents=True, exist_ok=True)
    command = " ".join([_COMMAND, *argv])
    prov = provenance() | {
        "workers": args.workers, "run_torch_threads": 1, "data_fingerprint": fingerprint,
    }  # fmt: skip
    results: list[dict[str, Any]] = []
    meta: dict[str, Any] = {
        "profile": profile.name, "profile_hash": profile.hash, "seeds": args.seeds,
        "n_test": args.n_test, "commands": [command], "provenance": [prov], "wall_seconds": 0.0,
        "settings": {k: (str(v) if isinstance(v, Path) else v) for k, v in vars(args).items()},
        "train_config_defaults": base.__dict__, "heuristic_layouts_per_seed": "{s, 3+s, 6+s}",
        "data_fingerprint": fingerprint,
    }  # fmt: skip
    if args.resume and (args.out / "results.json").is_file():
        old = renamed(json.loads((args.out / "results.json").read_text()))
        results = old["runs"]
        stale = sorted({r["metrics"].get("data_fingerprint") for r in results} - {fingerprint})
        if stale:
            raise ConfigError(
                f"{args.out}/results.json holds runs on other frames (fingerprints {stale}, "
                f"now {fingerprint}): write to another --out instead of --resume"
            )
        meta["commands"] = old["meta"].get("commands", [old["meta"].get("command", "?")])
        meta["commands"].append(command)
        meta["provenance"] = old["meta"].get("provenance", []) + [prov]
        meta["wall_seconds"] = float(old["meta"].get("wall_seconds", 0.0))
        meta["settings"]["lambdas"] = sorted({r["lam"] for r in results if "lam" in r} |
                                             set(args.lambdas))  # fmt: skip
        old_variants = old["meta"]["settings"].get("variants", ["plain"])
        meta["settings"]["variants"] = sorted(set(old_variants) | set(args.variants))
    done = {r["tag"] for r in results}
    jobs = [j for j in jobs if job_tag(j) not in done]
    if args.resume:  # runs that finished after the last results.json write
        found = [r for j in jobs if (r := _finished_run(j, args.runs_dir, fingerprint))]
        results += found
        jobs = [j for j in jobs if job_tag(j) not in {r["tag"] for r in found}]
    wall0 = meta["wall_seconds"]
    log.info("%d runs on %d workers (%d kept)", len(jobs), args.workers, len(results))
    summary = summarise(results, args.n_r, profile.n_rx)
    with ExitStack() as stack:
        if args.workers > 1:
            pool = stack.enter_context(get_context("spawn").Pool(args.workers))
            where = (str(args.runs_dir), str(cache_dir))
            pending = [pool.apply_async(_run, (j, *where)) for j in jobs]
            outcomes: Iterator[dict[str, Any]] = (p.get() for p in pending)
        else:  # one worker: in this process, one run after the other
            outcomes = (_run(j, str(args.runs_dir), str(cache_dir)) for j in jobs)
        for i, outcome in enumerate(outcomes):
            results.append(outcome)
            r = results[-1]
            log.info("[%d/%d] %s psnr %.2f (input %.2f) kappa %.2f  %.0f s", i + 1, len(jobs),
                     r["tag"], r["metrics"]["psnr"], r["metrics"]["psnr_input"],
                     r["metrics"]["kappa"], time.perf_counter() - t0)  # fmt: skip
            meta["floor_db"], meta["ceil_db"] = r["metrics"]["floor_db"], r["metrics"]["ceil_db"]
            meta["wall_seconds"] = wall0 + time.perf_counter() - t0
            summary = summarise(results, args.n_r, profile.n_rx)
            _write_json(args.out / "results.json", {"meta": meta, "summary": summary,
                                                    "runs": results})  # fmt: skip
    if results:
        last = results[-1]["metrics"]
        meta["floor_db"], meta["ceil_db"] = last["floor_db"], last["ceil_db"]
    _write_json(args.out / "results.json", {"meta": meta, "summary": summary, "runs": results})
    write_markdown(summary, meta, args.out / "results.md")
    plot(summary, profile.name, args.out)
    log.info("done in %.0f s -> %s", time.perf_counter() - t0, args.out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
