"""Experiment (paper Q1, Fig. 3): reconstruction PSNR vs n_R, heuristic vs learned Rx layouts.

For every n_R in the list and every seed, it trains a U-Net on heuristic layouts and on a
learned subset, plus learned-budget runs for each lambda, all on the same cached frames
(``cli_recon.train``), then writes ``results.json``, ``results.md``, ``psnr_vs_nrx.png``
and ``learned_layouts.png`` to ``--out``.

Heuristic layouts: seed s trains pool layouts {s, 3 + s, 6 + s} (one uniform, two Sobol),
so the 3 seeds together cover the whole pool of 9 once; the heuristic curve is the mean
(and std) over those 9 runs. At n_R = N_R every layout is the full array, so one set of
seeded full-array runs serves both curves.

Run: ``python -m deeperradar.training.experiments.recon_vs_nrx --out docs/results/recon``
"""

from __future__ import annotations

import argparse
import json
import logging
import time
from multiprocessing import get_context
from pathlib import Path
from typing import Any

import numpy as np
from deeperradar.hwconfig.profile import load_profile

from ..cli_recon import ReconTrainConfig, load_or_build_cache, train
from ..mimo import N_UNIFORM, POOL_SIZE, heuristic_pool

log = logging.getLogger(__name__)
_COMMAND = "python -m deeperradar.training.experiments.recon_vs_nrx"


def make_jobs(args: argparse.Namespace, n_rx_total: int) -> list[dict[str, Any]]:
    """Every run of the experiment as (tag, ReconTrainConfig kwargs)."""
    common = dict(
        profile=args.profile, steps=args.steps, batch=args.batch, n_train=args.n_train,
        n_test=args.n_test, source=args.source, unet_base=args.unet_base, floor_db=args.floor_db,
    )  # fmt: skip
    jobs: list[dict[str, Any]] = []
    per_seed = POOL_SIZE // N_UNIFORM
    for seed in args.seeds:
        for n in args.n_rx:
            if n == n_rx_total:
                jobs.append({"kind": "full", "n_rx": n, "seed": seed, "layout": 0,
                             "cfg": dict(common, mode="heuristic", n_rx=n, seed=seed)})  # fmt: skip
                continue
            for j in range(per_seed):
                layout = seed % N_UNIFORM + N_UNIFORM * j
                jobs.append({"kind": "heuristic", "n_rx": n, "seed": seed, "layout": layout,
                             "cfg": dict(common, mode="heuristic", n_rx=n, layout=layout,
                                         seed=seed)})  # fmt: skip
            jobs.append({"kind": "learned", "n_rx": n, "seed": seed,
                         "cfg": dict(common, mode="learned", n_rx=n, seed=seed)})  # fmt: skip
        for lam in args.lambdas:
            jobs.append({"kind": "budget", "lam": lam, "seed": seed,
                         "cfg": dict(common, mode="budget", n_rx=args.kappa_init, lam=lam,
                                     seed=seed)})  # fmt: skip
    return jobs


def _run(job: dict[str, Any], runs_dir: str, cache_dir: str) -> dict[str, Any]:
    import torch

    torch.set_num_threads(1)
    cfg = ReconTrainConfig(**job["cfg"])
    tag = "_".join(f"{k}{job[k]}" for k in ("kind", "n_rx", "layout", "lam", "seed") if k in job)
    metrics = train(cfg, Path(runs_dir) / tag, Path(cache_dir), progress=False)
    return {k: v for k, v in job.items() if k != "cfg"} | {"tag": tag, "metrics": metrics}


def _stats(values: list[float]) -> dict[str, float]:
    """Mean, sample std and count; an all-inf list (input = target) keeps mean inf, std 0."""
    a = np.asarray(values, dtype=np.float64)
    if np.isinf(a).all():
        return {"mean": float(a[0]), "std": 0.0, "n": int(a.size)}
    return {"mean": float(a.mean()), "std": float(a.std(ddof=1)) if a.size > 1 else 0.0,
            "n": int(a.size)}  # fmt: skip


def _json_safe(obj: Any) -> Any:
    """inf/nan -> strings, so results.json stays standard JSON."""
    if isinstance(obj, float) and not np.isfinite(obj):
        return str(obj)
    if isinstance(obj, dict):
        return {k: _json_safe(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_json_safe(v) for v in obj]
    return obj


def summarise(results: list[dict[str, Any]], n_rx_list: list[int], n_total: int) -> dict[str, Any]:
    """Mean/std PSNR per n_R and kind, the relative gain, and the budget runs per lambda."""
    table = []
    for n in n_rx_list:

        def pick(kind: str, key: str = "psnr", n: int = n) -> list[float]:
            kinds = ("full",) if n == n_total else (kind,)
            return [r["metrics"][key] for r in results if r["kind"] in kinds and r["n_rx"] == n]

        heur, learned = pick("heuristic"), pick("learned")
        if not heur or not learned:
            continue
        row: dict[str, Any] = {"n_rx": n, "heuristic": _stats(heur), "learned": _stats(learned),
               "heuristic_best_layout": float(max(heur)),
               "heuristic_input": _stats(pick("heuristic", "psnr_input")),
               "learned_input": _stats(pick("learned", "psnr_input"))}  # fmt: skip
        same = n == n_total  # one set of full-array runs serves both curves
        row["gain_pct"] = (
            0.0 if same else 100.0 * (row["learned"]["mean"] / row["heuristic"]["mean"] - 1.0)
        )
        if n != n_total:
            row["learned_relaxed_mask"] = _stats(pick("learned", "psnr_relaxed_mask"))
            row["learned_layouts"] = [
                r["metrics"]["selected_rx"] for r in results
                if r["kind"] == "learned" and r["n_rx"] == n
            ]  # fmt: skip
        table.append(row)
    budget = []
    for lam in sorted({r["lam"] for r in results if r["kind"] == "budget"}):
        runs = [r for r in results if r["kind"] == "budget" and r["lam"] == lam]
        budget.append({
            "lambda": lam,
            "kappa": _stats([r["metrics"]["kappa"] for r in runs]),
            "n_rx_star": _stats([float(r["metrics"]["n_rx_deploy"]) for r in runs]),
            "n_rx_star_per_seed": [r["metrics"]["n_rx_deploy"] for r in runs],
            "psnr": _stats([r["metrics"]["psnr"] for r in runs]),
            "layouts": [r["metrics"]["selected_rx"] for r in runs],
        })  # fmt: skip
    return {"table": table, "budget": budget}


def write_markdown(summary: dict[str, Any], meta: dict[str, Any], path: Path) -> None:
    lines = [
        "# Reconstruction PSNR vs n_R (mini profile)", "",
        f"PSNR in dB on {meta['n_test']} held-out frames, fixed data range "
        f"[{meta['floor_db']:.1f}, {meta['ceil_db']:.1f}] dB; mean ± std over runs "
        f"(heuristic: 3 seeds x 3 pool layouts; learned: {len(meta['seeds'])} seeds). "
        "'input' = the subsampled map itself, before the U-Net.", "",
        "| n_R | heuristic | heuristic best layout | learned | gain | input (heur.) "
        "| input (learned) |",
        "|---:|---:|---:|---:|---:|---:|---:|",
    ]  # fmt: skip
    for r in summary["table"]:
        h, le = r["heuristic"], r["learned"]
        lines.append(
            f"| {r['n_rx']} | {h['mean']:.2f} ± {h['std']:.2f} | {r['heuristic_best_layout']:.2f} "
            f"| {le['mean']:.2f} ± {le['std']:.2f} | {r['gain_pct']:+.2f} % "
            f"| {r['heuristic_input']['mean']:.2f} | {r['learned_input']['mean']:.2f} |"
        )
    lines += ["", "Learned budget (n_R* = round(kappa), deploy-time hard mask):", "",
              "| lambda | kappa | n_R* per seed | PSNR |", "|---:|---:|---:|---:|"]  # fmt: skip
    for b in summary["budget"]:
        lines.append(
            f"| {b['lambda']:g} | {b['kappa']['mean']:.2f} ± {b['kappa']['std']:.2f} "
            f"| {b['n_rx_star_per_seed']} | {b['psnr']['mean']:.2f} ± {b['psnr']['std']:.2f} |"
        )
    lines += [
        "",
        f"Settings: {json.dumps(meta['settings'])}",
        "",
        f"Command: `{meta['command']}`",
        f"Wall time: {meta['wall_seconds']:.0f} s",
        "",
    ]
    path.write_text("\n".join(lines))


def plot(summary: dict[str, Any], profile_name: str, out: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = [r for r in summary["table"] if np.isfinite(r["learned"]["mean"])]  # n_R = N_R: inf
    n = [r["n_rx"] for r in t]
    fig, ax = plt.subplots(figsize=(6, 4))
    for key, label, fmt in (
        ("heuristic", "heuristic layouts", "o--"),
        ("learned", "learned", "s-"),
    ):
        ax.errorbar(n, [r[key]["mean"] for r in t], yerr=[r[key]["std"] for r in t], fmt=fmt,
                    capsize=3, label=label)  # fmt: skip
    for b in summary["budget"]:
        ax.errorbar(b["n_rx_star"]["mean"], b["psnr"]["mean"], xerr=b["n_rx_star"]["std"],
                    yerr=b["psnr"]["std"], fmt="*", ms=14, capsize=3,
                    label=f"learned budget n_R* (lambda={b['lambda']:g})")  # fmt: skip
    ax.set_xlabel("number of receivers n_R")
    ax.set_ylabel("PSNR (dB)")
    ax.set_title(f"RA-map reconstruction, {profile_name} profile")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "psnr_vs_nrx.png", dpi=120)
    plt.close(fig)

    profile = load_profile(profile_name)
    az = np.asarray(profile.rx_az, dtype=np.float64)  # (R,)
    rows = [(f"learned n_R={r['n_rx']}", r["learned_layouts"]) for r in t if "learned_layouts" in r]
    rows += [(f"budget lambda={b['lambda']:g}", b["layouts"]) for b in summary["budget"]]
    for r in [r for r in t if "learned_layouts" in r][:1]:  # one heuristic row for reference
        uniform0 = list(heuristic_pool(profile.rx_az, r["n_rx"])[0])
        rows.append((f"heuristic n_R={r['n_rx']} (uniform layout 0)", [uniform0]))
    fig, ax = plt.subplots(figsize=(8, 0.5 * len(rows) + 1.2))
    for i, (label, layouts) in enumerate(rows):
        freq = np.zeros(profile.n_rx)
        for lay in layouts:
            freq[list(lay)] += 1.0 / len(layouts)
        ax.scatter(az, np.full_like(az, i), s=60, facecolors="none", edgecolors="0.6")
        ax.scatter(az, np.full_like(az, i), s=60 * freq, c="C3")
        ax.text(az.max() + 2, i, label, va="center", fontsize=8)
    ax.set_yticks([])
    ax.set_xlabel("Rx azimuth position (half-wavelengths at the design frequency)")
    ax.set_title("Learned Rx layouts (dot size = fraction of seeds that keep the Rx)")
    ax.set_xlim(az.min() - 2, az.max() + 30)
    fig.tight_layout()
    fig.savefig(out / "learned_layouts.png", dpi=120)
    plt.close(fig)


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--profile", default="mini")
    ap.add_argument("--n-rx", type=int, nargs="+", default=[3, 5, 7, 9, 12, 16])
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--lambdas", type=float, nargs="+", default=[5e-4, 2e-5])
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
    ap.add_argument("--replot", action="store_true", help="only redo md/png from results.json")
    return ap


def main(argv: list[str] | None = None) -> int:
    import sys

    args = build_parser().parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(message)s")
    profile = load_profile(args.profile)
    if args.replot:
        blob = json.loads((args.out / "results.json").read_text())
        summary = summarise(blob["runs"], args.n_rx, profile.n_rx)
        write_markdown(summary, blob["meta"], args.out / "results.md")
        plot(summary, profile.name, args.out)
        return 0
    t0 = time.perf_counter()
    jobs = make_jobs(args, profile.n_rx)
    base = ReconTrainConfig(**jobs[0]["cfg"])
    cache_dir = args.runs_dir / "cache"
    load_or_build_cache(base, profile, cache_dir)  # once, before the workers start
    log.info("%d runs on %d workers", len(jobs), args.workers)
    args.out.mkdir(parents=True, exist_ok=True)
    results: list[dict[str, Any]] = []
    meta = {
        "profile": profile.name, "profile_hash": profile.hash, "seeds": args.seeds,
        "n_test": args.n_test, "command": " ".join([_COMMAND, *(argv or sys.argv[1:])]),
        "settings": {k: (str(v) if isinstance(v, Path) else v) for k, v in vars(args).items()},
        "train_config_defaults": base.__dict__, "heuristic_layouts_per_seed": "{s, 3+s, 6+s}",
    }  # fmt: skip
    with get_context("spawn").Pool(args.workers) as pool:
        pending = [pool.apply_async(_run, (j, str(args.runs_dir), str(cache_dir))) for j in jobs]
        for i, p in enumerate(pending):
            results.append(p.get())
            r = results[-1]
            log.info("[%d/%d] %s psnr %.2f (input %.2f) kappa %.2f  %.0f s", i + 1, len(jobs),
                     r["tag"], r["metrics"]["psnr"], r["metrics"]["psnr_input"],
                     r["metrics"]["kappa"], time.perf_counter() - t0)  # fmt: skip
            meta["floor_db"], meta["ceil_db"] = r["metrics"]["floor_db"], r["metrics"]["ceil_db"]
            meta["wall_seconds"] = time.perf_counter() - t0
            summary = summarise(results, args.n_rx, profile.n_rx)
            blob = {"meta": meta, "summary": summary, "runs": results}
            (args.out / "results.json").write_text(json.dumps(_json_safe(blob), indent=2))
    write_markdown(summary, meta, args.out / "results.md")
    plot(summary, profile.name, args.out)
    log.info("done in %.0f s -> %s", time.perf_counter() - t0, args.out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
