"""The paper's detection experiments (Q2-Q4, Table II, Figs. 4-6) on the ``mini`` profile.

Runs (resumable: a finished run is read back, a killed one resumes from its checkpoint):
- the n_R sweep of the R+C stack, heuristic layout vs learned subset, per seed;
- the learned budget (n_R*) of every stack R, R+C, R+L, R+C+L, and the C-only / L-only
  baselines (no radar, so no design module), per seed.

Results in ``--out``: ``results.json`` (every run's metrics, provenance, summaries and the
per-seed paired differences learned - heuristic), ``table.md``, ``ap_vs_nrx.png`` (AP vs n_R
with the n_R* marker), ``scatter.png`` (learned vs heuristic per seed), ``attention.png``
(image-to-polar attention and the per-range spread of the radar attention, for several n_R).

    python -m deeperradar.training.experiments.detect_vs_nrx --plan paper --jobs 2
"""

from __future__ import annotations

import json
import logging
import sys
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from deeperradar.hwconfig.cli_common import module_parser
from deeperradar.hwconfig.errors import DeeperRadarError

from .records import renamed

log = logging.getLogger(__name__)

SWEEP_NRX = (3, 5, 7, 9, 12, 16)
BUDGET_STACKS = ("R", "R+C", "R+L", "R+C+L")
BASELINES = ("C", "L")
PAPER_LAMBDA = 5e-4
PLANS_LAMBDAS = (0.02,)  # the larger budget weights of the plans below


@dataclass(frozen=True)
class Run:
    stack: str
    mode: str  # heuristic | learned | budget | none (no radar)
    n_r: int | None
    seed: int
    steps: int
    lam: float = PAPER_LAMBDA

    @property
    def name(self) -> str:
        n = "b" if self.n_r is None else str(self.n_r)
        lam = "" if self.lam == PAPER_LAMBDA else f"-lam{self.lam:g}"
        return f"{self.stack.replace('+', '')}-{self.mode}-{n}{lam}-s{self.seed}"

    @property
    def layout(self) -> int:
        return self.seed % 9  # heuristic: pool layout = seed (0-2 are the uniform ones)


@dataclass(frozen=True)
class Plan:
    seeds: tuple[int, ...]  # of the n_R sweep
    sweep_nrx: tuple[int, ...]
    sweep_steps: int
    budget_steps: int
    n_train: int
    n_test: int
    other_seeds: tuple[int, ...]  # of the remaining stacks (R+L, R+C+L, L)
    main_seeds: tuple[int, ...]  # of the main stacks R+C, R, C
    lambdas: tuple[float, ...] = ()  # extra budget weights for R+C (the n_R vs AP trade-off)


MAIN_STACKS = ("R+C", "R", "C")
PLANS = {
    # What 2 CPU cores finish in about an hour.
    "paper": Plan((0, 1, 2), (3, 7, 16), 400, 800, 400, 100, (0,), (0, 1), PLANS_LAMBDAS),
    "full": Plan((0, 1, 2), SWEEP_NRX, 1500, 1500, 800, 200, (0, 1, 2), (0, 1, 2), PLANS_LAMBDAS),
    "smoke": Plan((0, 1), (3, 16), 3, 3, 8, 4, (0,), (0,), PLANS_LAMBDAS),
}


def _stack_run(stack: str, seed: int, steps: int) -> Run:
    return Run(stack, "budget" if "R" in stack else "none", None, seed, steps)


def plan_runs(plan: Plan) -> list[Run]:
    """In order of what answers the most: the main stacks, two seeds of the sweep, the other
    stacks and the budget weights, then the remaining sweep seeds."""
    runs = [_stack_run(s, seed, plan.budget_steps) for seed in plan.main_seeds for s in MAIN_STACKS]

    def sweep(seed: int) -> list[Run]:
        out = []
        for n in plan.sweep_nrx:
            modes = ("heuristic",) if n == 16 else ("heuristic", "learned")
            out += [Run("R+C", m, n, seed, plan.sweep_steps) for m in modes]
        return out

    for seed in plan.seeds[:2]:
        runs += sweep(seed)
    others = [s for s in (*BUDGET_STACKS, *BASELINES) if s not in MAIN_STACKS]
    runs += [_stack_run(s, seed, plan.budget_steps) for seed in plan.other_seeds for s in others]
    runs += [Run("R+C", "budget", None, 0, plan.budget_steps, lam) for lam in plan.lambdas]
    for seed in plan.seeds[2:]:
        runs += sweep(seed)
    return runs


def run_config(run: Run, plan: Plan, width: int) -> Any:
    from ..config import DataConfig, TrainConfig
    from ..detector import DetectorConfig
    from ..mimo import MimoConfig
    from ..model import ModelConfig

    if run.mode in ("heuristic", "learned"):
        mimo = MimoConfig(mode=run.mode, n_active=run.n_r, layout=run.layout)
    else:
        mimo = MimoConfig(mode="budget", lam=run.lam)
    model = ModelConfig(detector=DetectorConfig(stack=run.stack, width=width), mimo=mimo)
    data = DataConfig(n_train=plan.n_train, n_test=plan.n_test)
    return TrainConfig(
        model=model, data=data, steps=run.steps, seed=run.seed, checkpoint_every=100, log_every=50
    )


def _execute(
    run: Run, plan: Plan, width: int, out: Path, cache: Path, threads: int
) -> dict[str, Any]:
    import torch

    from ..loop import train

    torch.set_num_threads(threads)
    run_dir = out / "runs" / run.name
    done = run_dir / "metrics.json"
    if done.exists():
        return dict(renamed(json.loads(done.read_text())))
    result = train(run_config(run, plan, width), run_dir, cache, resume=True)
    return result.metrics


def ensure_frames(plan: Plan, width: int, cache: Path, workers: int) -> None:
    """Simulate the train and test frames once, before the runs share them."""
    from deeperradar.hwconfig.profile import load_profile

    from ..selection import frames_for

    cfg = run_config(Run("R+C", "budget", None, 0, 1), plan, width)
    profile = load_profile(cfg.profile)
    for split in ("train", "test"):
        frames_for(cfg, profile, split, cache, workers)


# --------------------------------------------------------------------------- summaries
def summarise_runs(runs: list[Run], metrics: dict[str, dict[str, Any]]) -> dict[str, Any]:
    from ..provenance import paired_differences, summarise

    def ap(r: Run, key: str = "ap3d") -> float:
        return float(metrics[r.name]["test"][key])

    have = [r for r in runs if r.name in metrics]
    sweep: dict[str, Any] = {}
    for n in sorted({r.n_r for r in have if r.mode in ("heuristic", "learned") and r.n_r}):
        row: dict[str, Any] = {}
        for mode in ("heuristic", "learned"):
            rs = [r for r in have if r.mode == mode and r.n_r == n]
            if rs:
                row[mode] = {
                    k: summarise([ap(r, k) for r in rs])
                    for k in ("ap3d", "ap3d_0_50", "ap3d_50_100")
                }
                row[mode]["seeds"] = [r.seed for r in rs]
        heur = {r.seed: ap(r) for r in have if r.mode == "heuristic" and r.n_r == n}
        learn = {r.seed: ap(r) for r in have if r.mode == "learned" and r.n_r == n}
        common = sorted(set(heur) & set(learn))
        if common:
            row["paired_learned_minus_heuristic"] = paired_differences(
                [learn[s] for s in common], [heur[s] for s in common]
            )
            row["paired_seeds"] = common
        sweep[str(n)] = row
    stacks: dict[str, Any] = {}
    for stack in (*BUDGET_STACKS, *BASELINES):
        rs = [
            r
            for r in have
            if r.stack == stack and r.mode in ("budget", "none") and r.lam == PAPER_LAMBDA
        ]
        if not rs:
            continue
        entry: dict[str, Any] = {
            k: summarise([ap(r, k) for r in rs])
            for k in ("ap3d", "ap3d_0_50", "ap3d_50_100", "apbev")
        }
        if stack in BUDGET_STACKS:
            entry["n_r_star"] = [metrics[r.name]["mimo"]["n_r"] for r in rs]
            entry["kappa"] = [round(metrics[r.name]["mimo"]["kappa"], 2) for r in rs]
            entry["rx"] = [metrics[r.name]["mimo"]["rx"] for r in rs]
        entry["seeds"] = [r.seed for r in rs]
        stacks[stack] = entry
    budgets = [
        {
            "lam": r.lam,
            "seed": r.seed,
            "n_r_star": metrics[r.name]["mimo"]["n_r"],
            "kappa": metrics[r.name]["mimo"]["kappa"],
            "rx": metrics[r.name]["mimo"]["rx"],
            "ap3d": ap(r),
        }
        for r in have
        if r.stack == "R+C" and r.mode == "budget"
    ]
    return {"sweep_R+C": sweep, "stacks": stacks, "budget_R+C": budgets}


def _fmt(s: dict[str, Any]) -> str:
    return f"{s['mean']:.1f} ± {s['std']:.1f} (n={s['n']})"


def markdown(summary: dict[str, Any], plan_name: str, plan: Plan) -> str:
    lines = [
        f"Plan `{plan_name}`: {plan.n_train} train / {plan.n_test} test frames of `mini`, "
        f"sweep {plan.sweep_steps} steps, budget {plan.budget_steps} steps, batch 8. "
        "3D AP@0.5 in percent (mean ± std over seeds).",
        "",
        "**R+C, AP vs n_R (heuristic layout vs learned subset)**",
        "",
        "| n_R | heuristic | learned | learned − heuristic (per seed) | 95 % CI | verdict |",
        "|---|---|---|---|---|---|",
    ]
    for n, row in summary["sweep_R+C"].items():
        h = _fmt(row["heuristic"]["ap3d"]) if "heuristic" in row else "—"
        ln = _fmt(row["learned"]["ap3d"]) if "learned" in row else "—"
        p = row.get("paired_learned_minus_heuristic")
        if p:
            diffs = ", ".join(f"{d:+.1f}" for d in p["diffs"])
            ci = f"[{p['ci95'][0]:+.1f}, {p['ci95'][1]:+.1f}]" if p["ci95"] else "—"
            lines.append(
                f"| {n} | {h} | {ln} | {diffs} (mean {p['mean']:+.1f}) | {ci} | {p['verdict']} |"
            )
        else:
            lines.append(f"| {n} | {h} | {ln} | — | — | — |")
    lines += [
        "",
        "**Stacks at the learned budget (C and L have no radar, hence no design module)**",
        "",
        "| stack | 3D AP | 0–50 m | 50–100 m | BEV AP | n_R* (kappa) |",
        "|---|---|---|---|---|---|",
    ]
    for stack, e in summary["stacks"].items():
        nstar = ", ".join(
            f"{n} ({k})" for n, k in zip(e.get("n_r_star", []), e.get("kappa", []), strict=True)
        )
        lines.append(
            f"| {stack} | {_fmt(e['ap3d'])} | {_fmt(e['ap3d_0_50'])} | {_fmt(e['ap3d_50_100'])} | "
            f"{_fmt(e['apbev'])} | {nstar or '—'} |"
        )
    lines += [
        "",
        "**R+C learned budget vs the budget weight lambda (loss + lambda * kappa)**",
        "",
        "| lambda | seed | n_R* | kappa | Rx | 3D AP |",
        "|---|---|---|---|---|---|",
    ]
    for b in summary.get("budget_R+C", []):
        lines.append(
            f"| {b['lam']:g} | {b['seed']} | {b['n_r_star']} | {b['kappa']:.2f} | "
            f"{b['rx']} | {b['ap3d']:.1f} |"
        )
    return "\n".join(lines) + "\n"


def plot(
    summary: dict[str, Any], metrics: dict[str, dict[str, Any]], runs: list[Run], out: Path
) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5.5, 3.6))
    for mode, colour in (("heuristic", "tab:blue"), ("learned", "tab:orange")):
        ns = [
            int(n)
            for n, row in summary["sweep_R+C"].items()
            if mode in row or (mode == "learned" and n == "16")
        ]
        rows = [summary["sweep_R+C"][str(n)] for n in ns]
        stats = [r.get(mode, r.get("heuristic"))["ap3d"] for r in rows]
        ax.errorbar(
            ns,
            [s["mean"] for s in stats],
            yerr=[s["std"] for s in stats],
            marker="o",
            capsize=3,
            label=f"R+C {mode}",
            color=colour,
        )
    for lam, colour in ((PAPER_LAMBDA, "tab:red"), *((x, "tab:purple") for x in PLANS_LAMBDAS)):
        pts = [b for b in summary.get("budget_R+C", []) if b["lam"] == lam]
        if pts:
            ax.plot(
                [b["n_r_star"] for b in pts],
                [b["ap3d"] for b in pts],
                marker="*",
                markersize=14,
                color=colour,
                linestyle="none",
                label=f"R+C learned budget n_R* (lambda {lam:g})",
            )
    for stack, style in (("C", "--"), ("R", ":")):
        e = summary["stacks"].get(stack)
        if e:
            ax.axhline(
                e["ap3d"]["mean"],
                linestyle=style,
                color="grey",
                label=f"{stack} (budget)" if stack == "R" else "C only",
            )
    ax.set_xlabel("n_R (active receivers)")
    ax.set_ylabel("3D AP@0.5 (%)")
    ax.legend(fontsize=7)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(out / "ap_vs_nrx.png", dpi=130)
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(3.8, 3.6))
    for n, row in summary["sweep_R+C"].items():
        p = row.get("paired_learned_minus_heuristic")
        if not p:
            continue
        seeds = row["paired_seeds"]
        h = [metrics[Run("R+C", "heuristic", int(n), s, 0).name]["test"]["ap3d"] for s in seeds]
        ln = [metrics[Run("R+C", "learned", int(n), s, 0).name]["test"]["ap3d"] for s in seeds]
        ax.scatter(h, ln, label=f"n_R={n}")
    lim = ax.get_xlim()
    ax.plot(lim, lim, color="grey", linewidth=0.8)
    ax.set_xlabel("heuristic 3D AP (%)")
    ax.set_ylabel("learned 3D AP (%)")
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out / "scatter.png", dpi=130)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    ap = module_parser(
        "deeperradar.training.experiments.detect_vs_nrx",
        "detection experiments: AP vs n_R, stacks, budget",
    )
    ap.add_argument("--plan", default="paper", choices=sorted(PLANS))
    ap.add_argument("--out", type=Path, default=Path("docs/results/detect"))
    ap.add_argument("--cache-dir", type=Path, default=Path("runs/cache"))
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--threads", type=int, default=1, help="torch threads per job")
    ap.add_argument("--width", type=int, default=16)
    ap.add_argument("--replot", action="store_true", help="only re-aggregate finished runs")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s: %(message)s")
    plan = PLANS[args.plan]
    runs = plan_runs(plan)
    args.out.mkdir(parents=True, exist_ok=True)
    try:
        if not args.replot:
            ensure_frames(plan, args.width, args.cache_dir, args.jobs)
            with ProcessPoolExecutor(args.jobs) as pool:
                futures = {
                    r.name: pool.submit(
                        _execute, r, plan, args.width, args.out, args.cache_dir, args.threads
                    )
                    for r in runs
                }
                for name, fut in futures.items():
                    m = fut.result()
                    log.info("%s: 3D AP %.1f", name, m.get("test", {}).get("ap3d", float("nan")))
    except DeeperRadarError:
        return 2
    metrics = {}
    for r in runs:
        f = args.out / "runs" / r.name / "metrics.json"
        if f.exists():
            metrics[r.name] = renamed(json.loads(f.read_text()))
    import torch  # noqa: F401  (so provenance records torch's threads)

    from ..provenance import provenance

    summary = summarise_runs(runs, metrics)
    previous = args.out / "results.json"
    kept = json.loads(previous.read_text()).get("runs_provenance") if previous.exists() else None
    result = {
        "plan": args.plan,
        "plan_config": plan.__dict__,
        "provenance": {**provenance(), "jobs": args.jobs, "threads_per_job": args.threads},
        "summary": summary,
        "runs": metrics,
    }
    if kept is not None:  # what the runs were trained with, when they predate per-run records
        result["runs_provenance"] = kept
    (args.out / "results.json").write_text(json.dumps(result, indent=1))
    (args.out / "table.md").write_text(markdown(summary, args.plan, plan))
    plot(summary, metrics, runs, args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
