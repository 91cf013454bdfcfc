"""The receiver experiment end to end on a tiny plan: the test split is read only after every
choice is written, each run's test AP is its dump's AP, and a rerun trains nothing again."""

from __future__ import annotations

import gzip
import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from deeperradar.training import selection, splits
from deeperradar.training.experiments import receiver, receiver_plan
from deeperradar.training.experiments.dumps import ap_of_dump, compact, score_frames, write_dump
from deeperradar.training.experiments.receiver_plan import Plan
from deeperradar.training.splits import SplitPlan

TINY = Plan(
    SplitPlan(n_train=8, n_val=4, n_test=4),
    width=8,
    max_steps=2,
    step_every=1,
    weight_decays=(0.0,),
    lambdas=(1e-2, 1e-1),
    key_seeds=(0,),
    budget_seeds=(),
    other_seeds=(),
    stack_seeds=(),
    n_r_points=(3,),
    n_train_eval=4,
    n_boot=20,
)


@pytest.fixture()
def reads(monkeypatch: pytest.MonkeyPatch) -> list[tuple[str, str]]:
    """Every frame read by anyone (the loop included), and every choice, in order."""
    events: list[tuple[str, str]] = []
    real_frames_for = selection.frames_for
    real_dataset_for = selection.dataset_for
    real_save = receiver.save_selection

    def frames_for(config: Any, profile: Any, split: str, *args: Any, **kw: Any) -> Any:
        events.append(("read", split))
        return real_frames_for(config, profile, split, *args, **kw)

    def dataset_for(config: Any, profile: Any, split: str, *args: Any, **kw: Any) -> Any:
        events.append(("read", split))  # the simulator itself, e.g. for the ignore flags
        return real_dataset_for(config, profile, split, *args, **kw)

    def save(dirs: Any, sel: dict[str, Any], what: str) -> None:
        events.append(("chose", what))
        real_save(dirs, sel, what)

    # everyone's reads, the loop's included (it reads through splits.load_split)
    monkeypatch.setattr(selection, "frames_for", frames_for)
    monkeypatch.setattr(selection, "dataset_for", dataset_for)
    monkeypatch.setattr(receiver, "save_selection", save)
    yield events
    splits.seal_test()
    splits.set_access_log(None)


def test_test_split_is_read_only_after_every_choice(
    tmp_path: Path, reads: list[tuple[str, str]]
) -> None:
    dirs = receiver.Dirs(tmp_path / "out", tmp_path / "work", tmp_path / "cache")
    splits.seal_test()
    receiver.run_experiment(TINY, dirs, jobs=1, until=None)
    chose = [i for i, e in enumerate(reads) if e[0] == "chose"]
    assert [reads[i][1] for i in chose] == ["training", "lambdas", "n_r_star"]
    tests = [i for i, e in enumerate(reads) if e == ("read", "test")]
    assert tests and min(tests) > chose[-1]  # not one test read before the last choice
    trains = [i for i, e in enumerate(reads) if e == ("read", "train")]
    assert min(trains) < chose[0]  # (the order is really observed)
    log = splits.read_access_log(dirs.access_log)
    first_test = next(i for i, e in enumerate(log) if e.get("split") == "test")
    assert all(e.get("split") != "test" for e in log[:first_test])
    assert log[first_test - 1]["event"] == "unseal-test"
    assert all(e["purpose"] == "final" for e in log if e.get("split") == "test")

    sel = json.loads(dirs.selection.read_text())
    assert sel["provenance"]["commit"] and sel["provenance"]["versions"]["torch"]
    val_boxes = splits.load_split(
        receiver.train_config(receiver.Run("R+C", "budget", None, 0), TINY, 1, 0.0, 1),
        receiver_plan.plan_profile(TINY), "val", "report", dirs.cache,
    ).boxes  # fmt: skip
    n_val_boxes = sum(len(b) for b in val_boxes)
    assert sel["training"]["steps"] in (1, 2) and len(sel["lambdas"]["lambdas"]) == 2
    curve = sel["training"]["curves"][0]
    assert [p["step"] for p in curve] == [1, 2]
    assert all(p["checkpoint_step"] == p["step"] for p in curve)  # each step's own model
    assert sorted(sel["trained"]) == ["RC-heuristic-16-s0", "RC-heuristic-3-s0", "RC-learned-3-s0"]
    for name in sel["trained"]:
        rec = json.loads((dirs.out / "runs" / name / "run.json").read_text())
        dump = dirs.out / "runs" / name / "test.jsonl.gz"
        assert gzip.decompress(dump.read_bytes())  # a real gzip file
        assert ap_of_dump(dump)["ap3d"] == rec["test"]["ap3d"]
        assert rec["test_protocol"] == "dontcare"  # the simulator flags unobservable cars
        first = json.loads(gzip.decompress(dump.read_bytes()).splitlines()[0])
        assert len(first["ignore"]) == len(first["gt"])
        assert {"val", "train", "test", "mimo", "train_metrics"} <= set(rec)
        assert rec["val_protocol"] == "dontcare"  # a new plan's default: as on test
        assert rec["val"]["n_ignored"] + rec["val"]["n_gt"] == n_val_boxes
        assert rec["config"]["steps"] == sel["training"]["steps"]  # one training length
    manifest = json.loads((dirs.out / "splits.json").read_text())
    assert manifest["disjoint"] is True and manifest["provenance"]["cpu_model"]

    # A rerun reads every run back: no training, no new choice.
    reads.clear()
    receiver.run_experiment(TINY, dirs, jobs=1, until=None)
    assert ("chose", "training") not in reads and ("chose", "lambdas") not in reads


def test_a_dump_holds_exactly_what_was_scored(tmp_path: Path) -> None:
    rng = np.random.default_rng(0)
    gts = [np.array([[10.0 + i, 1.0, 0.7, 1.8, 4.4, 1.5, 0.1]]) for i in range(6)]
    preds = [
        np.vstack([np.r_[rng.uniform(0.3, 1.0), g[0] + rng.normal(0, 0.1, 7)], np.r_[0.01, g[0]]])
        for g in gts
    ]  # one near hit per frame and one box below the score floor
    frames, metrics = score_frames(preds, gts)
    assert all(len(f.pred) == 1 for f in frames)  # the 0.01 box is cut
    p, _ = compact(preds[0], gts[0])
    assert np.array_equal(p, np.round(p, 3))
    path = tmp_path / "d.jsonl.gz"
    assert write_dump(path, frames) == 6
    assert ap_of_dump(path) == metrics
    # With a car flagged unobservable, the dump keeps the flag and its AP honours it.
    flags = [np.array([i == 0]) for i in range(6)]
    frames, flagged = score_frames(preds, gts, flags)
    write_dump(path, frames)
    assert ap_of_dump(path) == flagged and flagged["n_ignored"] == 1 and flagged["n_gt"] == 5


DOCS_RESULTS = Path(__file__).resolve().parents[2] / "docs" / "results"
RESULTS = DOCS_RESULTS / "receiver"
COMMITTED = [RESULTS, DOCS_RESULTS / "receiver_long"]  # the sweep, and its longer-trained check


@pytest.mark.parametrize("results_dir", COMMITTED, ids=lambda p: p.name)
def test_committed_runs_recompute_from_their_dumps(results_dir: Path) -> None:
    results = json.loads((results_dir / "results.json").read_text())
    runs = results["runs"]
    assert results["n_runs_recomputed_from_dumps"] == len(runs)
    names = sorted(runs)
    for name in names[:: max(1, len(names) // 4)][:4]:  # a few, spread over the sweep
        got = ap_of_dump(results_dir / "runs" / name / "test.jsonl.gz")
        assert got["n_frames"] == results["selection"]["plan"]["splits"]["n_test"] >= 500
        for key in ("apbev", "apbev_0_50", "apbev_50_100", "ap3d"):
            assert got[key] == runs[name]["test"][key], (name, key)


@pytest.mark.parametrize("results_dir", COMMITTED, ids=lambda p: p.name)
def test_committed_access_log_reads_test_only_after_every_choice(results_dir: Path) -> None:
    events = splits.read_access_log(results_dir / "access.jsonl")
    tests = [i for i, e in enumerate(events) if e.get("split") == "test"]
    chose = [i for i, e in enumerate(events) if e["event"] == "chose"]
    # the committed log names the choice as it was made, before n_R was renamed
    assert {events[i]["what"] for i in chose} == {"training", "lambdas", "n_rx_star"}
    assert tests and min(tests) > max(chose)
    assert all(events[i]["purpose"] == "final" for i in tests)


def test_a_plan_under_a_condition_trains_every_run_on_its_frames() -> None:
    fog = receiver_plan.under_condition(TINY, "fog")
    run = receiver_plan.Run("R+C", "heuristic", 3, 0)
    assert receiver_plan.train_config(run, fog, 4, 0.0, 2).data.condition == "fog"
    assert receiver_plan.train_config(run, TINY, 4, 0.0, 2).data.condition == "clear"
    assert str(receiver_plan.condition_path("runs/receiver", "fog")) == "runs/receiver_fog"
    assert str(receiver_plan.condition_path("runs/receiver", "clear")) == "runs/receiver"
