"""The receiver question: which receivers, and how many, can be dropped at no loss?

Phases, in this order, each resumable (a finished step is read back, a killed run resumes
from its checkpoint) and each writing its result atomically:

1. **choose the training** on validation: a pilot R+C full-array run (seed ``pilot_seed``,
   never reported) per weight decay, scored on validation every ``step_every`` steps up to
   ``max_steps``; the shortest (steps, weight decay) within ``tol_ap`` of the best is kept.
2. **choose two budget weights** on validation: the R+C learned budget at each candidate
   lambda (pilot seed); lambda 1 is the largest whose validation AP is within ``tol_ap`` of
   the pilot's full array ("no loss"), lambda 2 the largest within ``2 tol_ap``.
3. **train the reported runs**, in priority order (``receiver_plan``), scoring each on
   validation and on ``n_train_eval`` training frames.
4. **read off n_R*** per stack and design mode from validation: the smallest n_R whose mean
   validation AP is within ``tol_ap`` of the full array's. ``selection.json`` now holds
   every choice.
5. **the final evaluation**: the test split is unsealed and read for the first time; every
   trained run's test predictions go into its dump, and its test AP is the dump's AP.

The report (intervals over seeds and test frames, tables, plot) is ``receiver_report``.

    python -m deeperradar.training.experiments.receiver --plan receiver --jobs 2
"""

from __future__ import annotations

import json
import logging
import sys
import time
from collections.abc import Callable
from concurrent.futures import Future, ProcessPoolExecutor
from dataclasses import replace
from pathlib import Path
from typing import Any, Protocol

from deeperradar.hwconfig.cli_common import module_parser
from deeperradar.hwconfig.errors import DeeperRadarError

from .. import splits
from .receiver_plan import (
    PLANS,
    Plan,
    Run,
    add_condition_flag,
    budget_runs,
    condition_path,
    key_runs,
    other_runs,
    plan_profile,
    plan_record,
    train_config,
    under_condition,
)
from .receiver_report import report
from .records import read_json, write_json

log = logging.getLogger(__name__)


class RunLike(Protocol):
    """A run of an experiment (``Run`` here, ``transmitter_plan.TxRun``): a name, a record."""

    @property
    def name(self) -> str: ...

    def to_dict(self) -> dict[str, Any]: ...


class ScoredPlan(Protocol):
    """What ``train_run`` reads of a plan (``Plan`` here, ``transmitter_plan.TxPlan``)."""

    @property
    def val_protocol(self) -> str: ...

    @property
    def n_train_eval(self) -> int: ...


# (run, plan, steps, weight decay, checkpoint every) -> TrainConfig
ConfigOf = Callable[[Any, Any, int, float, int], Any]


class Dirs:
    """Where things go: ``out`` is committed (docs/results/...), ``work`` holds checkpoints."""

    def __init__(self, out: Path, work: Path, cache: Path) -> None:
        self.out, self.work, self.cache = out, work, cache
        self.access_log = out / "access.jsonl"
        self.selection = out / "selection.json"

    def result(self, run: RunLike) -> Path:
        return self.out / "runs" / run.name / "run.json"

    def dump(self, run: RunLike) -> Path:
        return self.out / "runs" / run.name / "test.jsonl.gz"

    def ckpt_dir(self, run: RunLike) -> Path:
        return self.work / run.name


def setup_worker(dirs: Dirs) -> None:
    import torch

    torch.set_num_threads(1)
    splits.set_access_log(dirs.access_log)


def _score(model: Any, frames: Any, protocol: str) -> dict[str, Any]:
    """AP of a validation or training-frame scoring under the plan's ``val_protocol``."""
    from ..predict import predict
    from .dumps import score_frames

    ignore = frames.ignore if protocol == "dontcare" else None  # the frame cache's flags
    return score_frames(predict(model, frames), frames.boxes, ignore)[1]


def _subset(frames: Any, n: int) -> Any:
    n = min(n, len(frames))
    arrays = {k: getattr(frames, k)[:n] for k in ("rd", "image", "lidar", "heat", "reg", "regmask")}
    return replace(frames, boxes=frames.boxes[:n], ignore=frames.ignore[:n], **arrays)


# --------------------------------------------------------------------------- phase 1
def pilot_curve(plan: Plan, wd: float, dirs: Dirs) -> list[dict[str, Any]]:
    """Validation AP every ``step_every`` steps of the pilot full-array run at weight decay
    ``wd`` (a heuristic layout has no temperature, so step k equals a k-step run)."""
    from ..checkpoint import load_checkpoint
    from ..loop import train

    setup_worker(dirs)
    profile = plan_profile(plan)
    run = Run("R+C", "heuristic", profile.n_rx, plan.pilot_seed)
    cfg = train_config(run, plan, plan.max_steps, wd, plan.step_every)
    run_dir = dirs.work / "pilot" / f"wd{wd:g}"
    curve_path = run_dir / "val_curve.json"
    curve: list[dict[str, Any]] = read_json(curve_path) or []
    val = splits.load_split(cfg, profile, "val", "select", dirs.cache, run=f"pilot-wd{wd:g}")

    def score_at(step: int, final: bool = False) -> None:
        # The loop saves the last step's checkpoint after its last on_step call: score it then.
        if step % plan.step_every or (step == plan.max_steps and not final):
            return
        if any(p["step"] == step for p in curve):
            return
        ck = load_checkpoint(run_dir / "checkpoint.pt")
        m = _score(ck.model, val, plan.val_protocol)
        curve.append(
            {
                "step": step,
                "checkpoint_step": ck.step,  # the model scored is the one of that step
                "weight_decay": wd,
                "val": m[plan.metric],
                "val_ap3d": m["ap3d"],
            }
        )
        write_json(curve_path, curve)

    if not any(p["step"] == plan.max_steps for p in curve):
        splits.record_event("read", split="train", purpose="train", run=f"pilot-wd{wd:g}")
        train(cfg, run_dir, dirs.cache, resume=True, evaluate_at_end=False, on_step=score_at)
        score_at(plan.max_steps, final=True)
    return sorted(curve, key=lambda p: p["step"])


def choose_training(curves: list[list[dict[str, Any]]], tol: float) -> dict[str, Any]:
    """The shortest (steps, weight decay) whose validation AP is within ``tol`` of the best."""
    points = [p for c in curves for p in c]
    best = max(p["val"] for p in points)
    ok = [p for p in points if p["val"] >= best - tol]
    pick = min(ok, key=lambda p: (p["step"], -p["val"]))
    return {
        "steps": pick["step"],
        "weight_decay": pick["weight_decay"],
        "val_ap": pick["val"],
        "best_val_ap": best,
        "rule": f"shortest within {tol:g} AP of the best",
        "curves": curves,
    }


# --------------------------------------------------------------------------- phases 2 and 3
def train_run(
    run: RunLike,
    plan: ScoredPlan,
    choice: dict[str, Any],
    dirs: Dirs,
    purpose: str,
    until: float | None,
    config_of: ConfigOf = train_config,
) -> dict[str, Any] | None:
    """Train one run (or read it back) and score it on validation (and training frames).

    ``purpose`` "select" for a pilot (validation only), "report" for a reported run. None when
    the run had not started by ``until`` (a clock time). ``config_of`` builds the run's
    TrainConfig (the transmitter experiment passes its own). A model with a Tx design also
    records the Tx it keeps (``tx``)."""
    from deeperradar.hwconfig.profile import load_profile

    from ..checkpoint import load_checkpoint
    from ..loop import train
    from ..train_step import mimo_summary

    path = dirs.work / "pilot" / run.name / "val.json" if purpose == "select" else dirs.result(run)
    done = read_json(path)
    if done is not None:
        return dict(done)
    if until is not None and time.time() > until:
        return None
    setup_worker(dirs)
    cfg = config_of(run, plan, choice["steps"], choice["weight_decay"], 100)
    profile = load_profile(cfg.profile)
    run_dir = dirs.work / "pilot" / run.name if purpose == "select" else dirs.ckpt_dir(run)
    splits.record_event("read", split="train", purpose="train", run=run.name)
    result = train(cfg, run_dir, dirs.cache, resume=True, evaluate_at_end=False)
    model = load_checkpoint(result.checkpoint).model
    val = splits.load_split(cfg, profile, "val", purpose, dirs.cache, run=run.name)
    rec: dict[str, Any] = {
        "run": run.to_dict(),
        "config": json.loads(cfg.to_json()),
        "mimo": mimo_summary(model),
        "val": _score(model, val, plan.val_protocol),
        "val_protocol": plan.val_protocol,  # the training-frame AP's too
        "train_metrics": result.metrics,
    }
    if model.mimo_tx is not None:
        rec["tx"] = model.selected_tx()
    if purpose == "report":
        tr = splits.load_split(cfg, profile, "train", "report", dirs.cache, run=run.name)
        rec["train"] = _score(model, _subset(tr, plan.n_train_eval), plan.val_protocol)
    write_json(path, rec)
    return rec


def choose_lambdas(
    pilots: dict[float, dict[str, Any]], full_val: float, tol: float, metric: str
) -> dict[str, Any]:
    """Two budget weights from validation: the largest lambda within ``tol`` AP of the full
    array, and the largest within ``2 tol`` (a different one; the next larger if they match)."""
    lams = sorted(pilots)
    val = {lam: pilots[lam]["val"][metric] for lam in lams}

    def largest_within(t: float) -> float:
        ok = [lam for lam in lams if val[lam] >= full_val - t]
        return max(ok) if ok else max(lams, key=lambda lam: val[lam])

    first = largest_within(tol)
    second = largest_within(2 * tol)
    if second == first:
        larger = [lam for lam in lams if lam > first]
        second = larger[0] if larger else max((x for x in lams if x != first), default=first)
    chosen = sorted({first, second})
    return {
        "lambdas": chosen,
        "full_array_val_ap": full_val,
        "val_ap": val,
        "n_r_star": {lam: pilots[lam]["mimo"]["n_r"] for lam in lams},
        "rule": f"largest lambda within {tol:g} AP and within {2 * tol:g} AP of the full array",
    }


# --------------------------------------------------------------------------- phase 4
def read_off(
    results: dict[str, dict[str, Any]], n_full: int, tol: float, metric: str
) -> dict[str, Any]:
    """n_R* per stack and mode from validation: the smallest n_R whose mean validation AP is
    within ``tol`` of the full array's (same seeds' mean)."""
    import numpy as np

    out: dict[str, Any] = {}
    for stack in ("R+C", "R"):
        full = [
            r["val"][metric]
            for r in results.values()
            if r["run"]["stack"] == stack and r["run"]["n_r"] == n_full
        ]
        if not full:
            continue
        ref = float(np.mean(full))
        for mode in ("heuristic", "learned"):
            vals: dict[int, list[float]] = {}
            for r in results.values():
                x = r["run"]
                if x["stack"] == stack and x["mode"] == mode and x["n_r"] != n_full:
                    vals.setdefault(x["n_r"], []).append(r["val"][metric])
            means = {n: float(np.mean(v)) for n, v in sorted(vals.items())}
            ok = [n for n, v in means.items() if v >= ref - tol]
            out[f"{stack} {mode}"] = {
                "n_r_star": min(ok) if ok else n_full,
                "val_ap": means,
                "full_array_val_ap": ref,
            }
    return out


# --------------------------------------------------------------------------- phase 5
def test_protocol(test: Any) -> str:
    """How the test AP treats unobservable cars: DontCare where the frame cache carries the
    simulator's ignore flags (``FrameSet.ignore``), else every car counts."""
    return "dontcare" if test.meta.get("ignore_flags") else "miss"


def final_run(run: Run, dirs: Dirs, protocol: str) -> dict[str, Any]:
    """Score one trained run on the test split: its dump, and the dump's AP in its result
    (``protocol`` as :func:`test_protocol`; ``test_miss`` counts every car, misses included,
    as validation does under ``val_protocol`` "miss")."""
    from ..checkpoint import load_checkpoint
    from ..eval.ap import evaluate
    from ..predict import predict
    from ..provenance import provenance
    from .dumps import score_frames, write_dump

    rec = dict(read_json(dirs.result(run)))
    if rec.get("test_protocol") == protocol and dirs.dump(run).exists():
        return rec
    setup_worker(dirs)
    splits.unseal_test()
    ck = load_checkpoint(dirs.ckpt_dir(run) / "checkpoint.pt")
    test = splits.load_split(ck.config, ck.profile, "test", "final", dirs.cache, run=run.name)
    ignore = test.ignore if protocol == "dontcare" else None
    frames, metrics = score_frames(predict(ck.model, test), test.boxes, ignore)
    write_dump(dirs.dump(run), frames)
    rec["test"] = metrics
    rec["test_protocol"] = protocol
    rec["test_miss"] = evaluate([f.pred for f in frames], [f.gt for f in frames])
    rec["test_provenance"] = provenance()
    write_json(dirs.result(run), rec)
    return rec


def manifest(plan: Plan, dirs: Dirs) -> dict[str, Any]:
    """The splits' manifest (read after the seal is lifted: it hashes the test frames), with
    the provenance of the process that hashed them."""
    from ..provenance import provenance

    setup_worker(dirs)
    splits.unseal_test()
    cfg = train_config(Run("R+C", "budget", None, 0), plan, 1, 0.0, 1)
    profile = plan_profile(plan)
    frames = {
        s: splits.load_split(
            cfg, profile, s, "final" if s == "test" else "report", dirs.cache, run="manifest"
        )
        for s in splits.SPLITS
    }
    return {**splits.split_manifest(plan.splits, frames), "provenance": provenance()}


# --------------------------------------------------------------------------- orchestration
class InlinePool:
    """An executor that runs each call at once in this process (``--jobs 1``, tests)."""

    def submit(self, fn: Any, *args: Any) -> Future[Any]:
        fut: Future[Any] = Future()
        fut.set_result(fn(*args))
        return fut

    def __enter__(self) -> InlinePool:
        return self

    def __exit__(self, *exc: object) -> None:
        return None


def process_pool(jobs: int) -> Any:
    if jobs <= 1:
        return InlinePool()
    import multiprocessing as mp

    return ProcessPoolExecutor(jobs, mp_context=mp.get_context("spawn"))


def save_selection(dirs: Dirs, sel: dict[str, Any], what: str) -> None:
    from ..provenance import provenance

    write_json(dirs.selection, {**sel, "provenance": provenance()})  # who wrote this choice
    splits.record_event("chose", what=what)


def _choose(plan: Plan, dirs: Dirs, pool: Any, sel: dict[str, Any]) -> None:
    if "training" not in sel:
        futs = [pool.submit(pilot_curve, plan, wd, dirs) for wd in plan.weight_decays]
        sel["training"] = choose_training([f.result() for f in futs], plan.tol_ap)
        save_selection(dirs, sel, "training")


def full_array_val(sel: dict[str, Any]) -> float:
    t = sel["training"]
    for curve in t["curves"]:
        for p in curve:
            if p["step"] == t["steps"] and p["weight_decay"] == t["weight_decay"]:
                return float(p["val"])
    raise DeeperRadarError("the chosen training is not on the pilot's validation curve")


def run_experiment(plan: Plan, dirs: Dirs, jobs: int, until: float | None) -> dict[str, Any]:
    """Phases 1-5 (resumable); returns the selection. Runs not started by ``until`` are left
    out of the final evaluation and listed in the selection as not trained."""
    dirs.out.mkdir(parents=True, exist_ok=True)
    splits.set_access_log(dirs.access_log)
    profile = plan_profile(plan)
    n_full = int(profile.n_rx)
    cfg0 = train_config(Run("R+C", "budget", None, 0), plan, 1, 0.0, 1)
    from ..selection import frames_for

    for s in ("train", "val"):  # simulated once here, in parallel, before the runs share them
        frames_for(cfg0, profile, s, dirs.cache, max(1, jobs))
    sel: dict[str, Any] = read_json(dirs.selection) or {}
    sel["plan"] = plan_record(plan)  # the plan of the latest call: the runs it lists
    with process_pool(jobs) as pool:
        _choose(plan, dirs, pool, sel)
        choice = sel["training"]
        lam_futs = {}
        if "lambdas" not in sel:
            for lam in plan.lambdas:
                pilot = Run("R+C", "budget", None, plan.pilot_seed, lam)
                lam_futs[lam] = pool.submit(train_run, pilot, plan, choice, dirs, "select", None)
        runs = key_runs(plan, n_full)
        futs = [pool.submit(train_run, r, plan, choice, dirs, "report", until) for r in runs]
        if "lambdas" not in sel:
            pilots = {lam: f.result() for lam, f in lam_futs.items()}
            sel["lambdas"] = choose_lambdas(pilots, full_array_val(sel), plan.tol_ap, plan.metric)
            save_selection(dirs, sel, "lambdas")
        lams = tuple(sel["lambdas"]["lambdas"])
        more = budget_runs(plan, lams) + other_runs(plan, n_full, lams[0])
        futs += [pool.submit(train_run, r, plan, choice, dirs, "report", until) for r in more]
        runs += more
        done = {r.name: rec for r, f in zip(runs, futs, strict=True) if (rec := f.result())}
    sel["n_r_star"] = read_off(done, n_full, plan.tol_ap, plan.metric)
    sel["trained"] = sorted(done)
    sel["not_trained"] = sorted(r.name for r in runs if r.name not in done)
    save_selection(dirs, sel, "n_r_star")
    # Every choice is written down: only now is the test split simulated and read.
    splits.unseal_test()
    test = splits.load_split(cfg0, profile, "test", "final", dirs.cache, run="build", workers=jobs)
    protocol = test_protocol(test)
    finished = [r for r in runs if r.name in done]
    with process_pool(jobs) as pool:
        m = pool.submit(manifest, plan, dirs)
        for f in [pool.submit(final_run, r, dirs, protocol) for r in finished]:
            f.result()
        write_json(dirs.out / "splits.json", m.result())
    return sel


def until_clock(text: str | None) -> float | None:
    """Today's epoch time of a clock time HH:MM (None passes through)."""
    if text is None:
        return None
    h, m = (int(x) for x in text.split(":"))
    now = time.localtime()
    return time.mktime((now.tm_year, now.tm_mon, now.tm_mday, h, m, 0, 0, 0, -1))


def main(argv: list[str] | None = None) -> int:
    ap = module_parser(
        "deeperradar.training.experiments.receiver",
        "the receiver question: splits, runs, statistics",
    )
    ap.add_argument("--plan", default="receiver", choices=sorted(PLANS))
    add_condition_flag(ap)
    ap.add_argument("--out", type=Path, default=None, help="default docs/results/receiver[_COND]")
    ap.add_argument("--work", type=Path, default=None, help="checkpoints (runs/receiver[_COND])")
    ap.add_argument("--cache-dir", type=Path, default=Path("runs/cache"))
    ap.add_argument("--jobs", type=int, default=2, help="runs at once (1: in this process)")
    ap.add_argument("--train-until", default=None, help="HH:MM: start no run after it")
    ap.add_argument("--report-only", action="store_true", help="only re-aggregate")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s: %(message)s")
    plan = under_condition(PLANS[args.plan], args.condition)
    args.out = args.out or condition_path("docs/results/receiver", args.condition)
    dirs = Dirs(
        args.out, args.work or condition_path("runs/receiver", args.condition), args.cache_dir
    )
    args.out.mkdir(parents=True, exist_ok=True)
    try:
        if not args.report_only:
            run_experiment(plan, dirs, args.jobs, until_clock(args.train_until))
        report(plan, dirs)
    except (DeeperRadarError, OSError, ValueError) as err:
        log.error("receiver: error: %s", err)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
