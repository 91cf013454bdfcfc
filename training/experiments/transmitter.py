"""The transmitter question: which Tx, and how many, can the radar switch off at no loss?

Phases, each resumable and written atomically (the receiver experiment's machinery):

1. **the training** is the receiver experiment's validation choice (steps, weight decay),
   read from its ``selection.json``; the all-Tx runs are its runs (``transmitter_plan``).
2. **choose the Tx budget weight** on validation: the joint budget (Rx at the receiver's
   first lambda, Tx at each candidate) on the pilot seed; the largest Tx lambda within
   ``tol_ap`` of the receiver's pilot full array is kept (the best one when none is).
3. **train the reported runs**, scored on validation (all-Tx frames through the hard masks:
   the twin view; validation never sees a deployed Tx set) and on training frames.
4. **read off n_T*** per stack and Tx design from validation: the smallest n_T whose mean
   validation AP is within ``tol_ap`` of the same seeds' all-Tx runs. ``selection.json``
   then holds every choice.
5. **the final evaluation**: the test split is unsealed; each run is scored on test frames
   where only its kept Tx transmitted, decoded as the runtime decodes them (``test.jsonl.gz``,
   the reported AP), and on the all-Tx test frames through its hard mask
   (``test_twin.jsonl.gz``): the train/deploy gap.

    python -m deeperradar.training.experiments.transmitter --plan transmitter --jobs 2
"""

from __future__ import annotations

import logging
import sys
from pathlib import Path
from typing import Any

import numpy as np

from deeperradar.hwconfig.cli_common import module_parser
from deeperradar.hwconfig.errors import DeeperRadarError

from .. import splits
from .receiver import (
    Dirs,
    process_pool,
    save_selection,
    setup_worker,
    train_run,
    until_clock,
)
from .receiver_plan import add_condition_flag, condition_path, plan_record, under_condition
from .records import read_json, write_json
from .transmitter_plan import (
    PLANS,
    RECEIVER_RESULTS,
    TxPlan,
    TxRun,
    plan_profile,
    reused_runs,
    runs_of,
    tx_train_config,
)

log = logging.getLogger(__name__)


def receiver_choice(receiver: Path, condition: str = "clear") -> dict[str, Any]:
    """The receiver experiment's training choice and pilot full-array validation AP; refused
    when its splits were simulated under another condition than ``condition``."""
    manifest = read_json(receiver / "splits.json") or {}
    theirs = manifest.get("condition", "clear")
    if theirs != condition:
        raise DeeperRadarError(
            f"{receiver} ran under {theirs!r}, this plan under {condition!r}: pass the "
            "receiver experiment of the same condition (--receiver)"
        )
    sel = read_json(receiver / "selection.json")
    if not sel or "training" not in sel or "lambdas" not in sel:
        raise DeeperRadarError(f"{receiver}/selection.json holds no finished receiver choice")
    t = sel["training"]
    return {
        "steps": int(t["steps"]),
        "weight_decay": float(t["weight_decay"]),
        "full_array_val_ap": float(sel["lambdas"]["full_array_val_ap"]),
        "source": str(receiver / "selection.json"),
    }


# --------------------------------------------------------------------------- phase 2
def choose_tx_lambda(
    pilots: dict[float, dict[str, Any]], full_val: float, tol: float, metric: str
) -> dict[str, Any]:
    """The largest Tx budget weight whose joint-budget validation AP is within ``tol`` of the
    full array's (the best-scoring weight when none is)."""
    val = {lam: float(p["val"][metric]) for lam, p in pilots.items()}
    ok = [lam for lam in val if val[lam] >= full_val - tol]
    pick = max(ok) if ok else max(val, key=lambda lam: val[lam])
    return {
        "tx_lambda": pick,
        "val_ap": {str(k): v for k, v in val.items()},
        "n_tx_star": {str(k): p["mimo"]["tx"]["n_tx"] for k, p in pilots.items()},
        "n_r_star": {str(k): p["mimo"]["n_r"] for k, p in pilots.items()},
        "full_array_val_ap": full_val,
        "rule": f"largest Tx lambda within {tol:g} AP of the full array (else the best)",
    }


# --------------------------------------------------------------------------- phase 4
def read_off_tx(
    results: dict[str, dict[str, Any]],
    reused: dict[str, dict[str, Any]],
    tol: float,
    metric: str,
    n_tx_all: int,
) -> dict[str, Any]:
    """n_T* per (stack, Tx design, n_R) from validation: the smallest n_T whose mean
    validation AP is within ``tol`` of the same stack's all-Tx runs at that n_R (``n_tx_all``,
    every Tx, when none is)."""
    out: dict[str, Any] = {}
    groups: dict[tuple[str, str, int], dict[int, list[float]]] = {}
    for rec in results.values():
        r = rec["run"]
        if r["tx_mode"] in ("heuristic", "learned"):
            key = (r["stack"], r["tx_mode"], r["n_r"])
            groups.setdefault(key, {}).setdefault(r["n_tx"], []).append(rec["val"][metric])
    for (stack, mode, n_r), vals in sorted(groups.items()):
        ref_vals = [
            rec["val"][metric]
            for rec in reused.values()
            if rec["run"]["stack"] == stack and rec["run"]["n_r"] == n_r
        ]
        if not ref_vals:
            continue
        ref = float(np.mean(ref_vals))
        means = {n: float(np.mean(v)) for n, v in sorted(vals.items())}
        ok = [n for n, v in means.items() if v >= ref - tol]
        out[f"{stack} {mode} n_R {n_r}"] = {
            "n_tx_star": min(ok) if ok else n_tx_all,
            "val_ap": means,
            "all_tx_val_ap": ref,
        }
    return out


# --------------------------------------------------------------------------- phase 5
def final_tx_run(run: TxRun, plan: TxPlan, dirs: Dirs) -> dict[str, Any]:
    """Score one trained run on the test split, deploy view (only its Tx transmitted) and
    twin view (all Tx, hard masks); each view's dump, and its AP from the dump."""
    from ..checkpoint import load_checkpoint
    from ..predict import predict
    from ..provenance import provenance
    from .dumps import score_frames, write_dump

    rec = dict(read_json(dirs.result(run)))
    run_dir = dirs.result(run).parent
    if "test" in rec and "test_twin" in rec and (run_dir / "test.jsonl.gz").exists():
        return rec
    setup_worker(dirs)
    splits.unseal_test()
    ck = load_checkpoint(dirs.work / run.name / "checkpoint.pt")
    tx = ck.model.selected_tx()
    views = {
        "test": splits.load_split(
            ck.config, ck.profile, "test", "final", dirs.cache, run=run.name, tx=tx
        ),
        "test_twin": splits.load_split(
            ck.config, ck.profile, "test", "final", dirs.cache, run=run.name
        ),
    }
    for key, frames in views.items():
        ignore = [np.asarray(f, bool) for f in frames.ignore]
        scored, metrics = score_frames(predict(ck.model, frames), frames.boxes, ignore)
        write_dump(run_dir / f"{key}.jsonl.gz", scored)
        rec[key] = metrics
    rec["test_tx"] = tx
    rec["test_protocol"] = "dontcare"
    rec["test_provenance"] = provenance()
    write_json(dirs.result(run), rec)
    return rec


def reused_records(plan: TxPlan, receiver: Path, n_rx_full: int) -> dict[str, dict[str, Any]]:
    """The all-Tx runs' records from the receiver experiment (they must all exist)."""
    out = {}
    for run in reused_runs(plan, n_rx_full):
        rec = read_json(receiver / "runs" / run.name / "run.json")
        if rec is None or "test" not in rec:
            raise DeeperRadarError(f"the receiver experiment has no finished run {run.name}")
        out[run.name] = {**rec, "run": {**rec["run"], **run.to_dict()}}
    return out


# --------------------------------------------------------------------------- orchestration
def run_experiment(
    plan: TxPlan, dirs: Dirs, receiver: Path, jobs: int, until: float | None
) -> dict[str, Any]:
    """Phases 1-5 (resumable); returns the selection."""
    dirs.out.mkdir(parents=True, exist_ok=True)
    splits.set_access_log(dirs.access_log)
    profile = plan_profile(plan)
    n_full = int(profile.n_rx)
    reused = reused_records(plan, receiver, n_full)
    sel: dict[str, Any] = read_json(dirs.selection) or {}
    sel["plan"] = plan_record(plan)
    sel["training"] = receiver_choice(receiver, plan.splits.condition)
    choice = sel["training"]
    cfg0 = tx_train_config(TxRun("R+C", "all", None, "budget", None, 0), plan, 1, 0.0, 1)
    from ..selection import frames_for

    for s in ("train", "val"):
        frames_for(cfg0, profile, s, dirs.cache, max(1, jobs))
    with process_pool(jobs) as pool:
        if "tx_lambda" not in sel:
            pilots = {
                lam: pool.submit(
                    train_run,
                    TxRun(
                        "R+C", "budget", None, "budget", None, plan.pilot_seed, plan.rx_lambda, lam
                    ),
                    plan,
                    choice,
                    dirs,
                    "select",
                    None,
                    tx_train_config,
                )
                for lam in plan.tx_lambdas
            }
            full_val = choice["full_array_val_ap"]
            res = {lam: f.result() for lam, f in pilots.items()}
            sel["tx_lambda"] = choose_tx_lambda(res, full_val, plan.tol_ap, plan.metric)
            save_selection(dirs, sel, "tx_lambda")
        runs = runs_of(plan, n_full, float(sel["tx_lambda"]["tx_lambda"]))
        futs = [
            pool.submit(train_run, r, plan, choice, dirs, "report", until, tx_train_config)
            for r in runs
        ]
        done = {r.name: rec for r, f in zip(runs, futs, strict=True) if (rec := f.result())}
    sel["n_tx_star"] = read_off_tx(done, reused, plan.tol_ap, plan.metric, profile.n_tx)
    sel["trained"] = sorted(done)
    sel["not_trained"] = sorted(r.name for r in runs if r.name not in done)
    save_selection(dirs, sel, "n_tx_star")
    splits.unseal_test()
    splits.load_split(cfg0, profile, "test", "final", dirs.cache, run="build", workers=jobs)
    finished = [r for r in runs if r.name in done]
    with process_pool(jobs) as pool:
        for f in [pool.submit(final_tx_run, r, plan, dirs) for r in finished]:
            f.result()
    return sel


def main(argv: list[str] | None = None) -> int:
    ap = module_parser(
        "deeperradar.training.experiments.transmitter",
        "the transmitter question: Tx subsets and budgets",
    )
    ap.add_argument("--plan", default="transmitter", choices=sorted(PLANS))
    add_condition_flag(ap)
    ap.add_argument("--out", type=Path, default=None, help="docs/results/transmitter[_COND]")
    ap.add_argument("--receiver", type=Path, default=None, help=f"{RECEIVER_RESULTS}[_COND]")
    ap.add_argument("--work", type=Path, default=None, help="runs/transmitter[_COND]")
    ap.add_argument("--cache-dir", type=Path, default=Path("runs/cache"))
    ap.add_argument("--jobs", type=int, default=2, help="runs at once (1: in this process)")
    ap.add_argument("--train-until", default=None, help="HH:MM: start no run after it")
    ap.add_argument("--report-only", action="store_true", help="only re-aggregate")
    ap.add_argument("--report-dir", type=Path, default=None, help="report into (default --out)")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s: %(message)s")
    plan = under_condition(PLANS[args.plan], args.condition)
    args.receiver = args.receiver or condition_path(RECEIVER_RESULTS, args.condition)
    args.out = args.out or condition_path("docs/results/transmitter", args.condition)
    dirs = Dirs(
        args.out, args.work or condition_path("runs/transmitter", args.condition), args.cache_dir
    )
    from .transmitter_report import report

    try:
        if not args.report_only:
            run_experiment(plan, dirs, args.receiver, args.jobs, until_clock(args.train_until))
        if args.report_dir is not None:
            args.report_dir.mkdir(parents=True, exist_ok=True)
        report(plan, dirs, args.receiver, args.report_dir)
    except (DeeperRadarError, OSError, ValueError) as err:
        log.error("transmitter: error: %s", err)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
