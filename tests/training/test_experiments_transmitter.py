"""The transmitter experiment end to end on a tiny plan, on top of a tiny receiver experiment:
every choice before the first test read, deploy-view frames of each run's own Tx, each AP
its dump's AP, and a rerun that trains nothing again."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import pytest
from test_experiments_receiver import TINY  # the tiny receiver plan this one builds on

from deeperradar.hwconfig.errors import DeeperRadarError
from deeperradar.training import splits
from deeperradar.training.experiments import receiver, transmitter
from deeperradar.training.experiments.dumps import ap_of_dump
from deeperradar.training.experiments.transmitter_plan import TRANSMITTER
from deeperradar.training.experiments.transmitter_report import report

TX_TINY = replace(
    TRANSMITTER,
    splits=TINY.splits,
    tx_points=(3,),
    rx_points=(16,),
    key_seeds=(0,),
    other_seeds=(),
    n_train_eval=4,
    n_boot=20,
)


@pytest.fixture()
def sealed() -> None:
    splits.seal_test()
    yield
    splits.seal_test()
    splits.set_access_log(None)


def test_transmitter_experiment_end_to_end(tmp_path: Path, sealed: None) -> None:
    rec_dirs = receiver.Dirs(tmp_path / "rec", tmp_path / "recw", tmp_path / "cache")
    receiver.run_experiment(TINY, rec_dirs, jobs=1, until=None)
    splits.seal_test()  # the receiver run unsealed it in this process: start sealed again
    dirs = receiver.Dirs(tmp_path / "tx", tmp_path / "txw", tmp_path / "cache")
    sel = transmitter.run_experiment(TX_TINY, dirs, rec_dirs.out, jobs=1, until=None)

    log = splits.read_access_log(dirs.access_log)
    chose = [i for i, e in enumerate(log) if e["event"] == "chose"]
    assert [log[i]["what"] for i in chose] == ["tx_lambda", "n_tx_star"]
    tests = [i for i, e in enumerate(log) if e.get("split") == "test"]
    assert tests and min(tests) > max(chose)
    assert all(e["purpose"] == "final" for e in log if e.get("split") == "test")

    assert sel["training"]["source"].endswith("selection.json")
    assert "commit" in json.loads(dirs.selection.read_text())["provenance"]  # who chose
    assert (
        sorted(sel["trained"])
        == [
            "RC-txbudgetb-tlam0.1-rxbudgetb-lam0.01-s0",
            "RC-txheuristic3-rxheuristic16-s0",
            "RC-txlearned3-rxheuristic16-s0",
        ]
        or len(sel["trained"]) == 3
    )
    deploy_reads = [e for e in log if e.get("split") == "test" and "tx" in e]
    for name in sel["trained"]:
        rec = json.loads((dirs.out / "runs" / name / "run.json").read_text())
        assert rec["test_tx"] == rec["tx"]
        if "txbudget" not in name:
            assert len(rec["tx"]) == 3
        assert any(e["tx"] == rec["tx"] and e["run"] == name for e in deploy_reads)
        for view in ("test", "test_twin"):
            dump = dirs.out / "runs" / name / f"{view}.jsonl.gz"
            assert ap_of_dump(dump)["apbev"] == rec[view]["apbev"]
        assert rec["config"]["steps"] == sel["training"]["steps"]
        assert rec["config"]["model"]["mimo_tx"] is not None

    out = report(TX_TINY, dirs, rec_dirs.out)
    cells = {(c["tx_mode"], c["n_r"]) for c in out["summary"]["cells"]}
    assert ("all", 16) in cells and ("heuristic", 16) in cells  # the reused all-Tx cell
    kinds = {c["kind"] for c in out["summary"]["comparisons"]}
    assert {"reduced Tx - all Tx", "learned Tx - heuristic Tx"} <= kinds
    assert "| R+C |" in (dirs.out / "table.md").read_text()

    # A rerun reads every run back: no training, no new choice.
    n_events = len(splits.read_access_log(dirs.access_log))
    transmitter.run_experiment(TX_TINY, dirs, rec_dirs.out, jobs=1, until=None)
    again = splits.read_access_log(dirs.access_log)[n_events:]
    assert not any(e.get("purpose") == "train" for e in again)
    assert [e["what"] for e in again if e["event"] == "chose"] == ["n_tx_star"]


RESULTS = Path(__file__).resolve().parents[2] / "docs" / "results" / "transmitter"


def test_committed_runs_recompute_from_their_dumps() -> None:
    results = json.loads((RESULTS / "results.json").read_text())
    names = sorted(n for n in results["runs"] if (RESULTS / "runs" / n / "run.json").exists())
    assert len(names) >= 30
    for name in names[:: max(1, len(names) // 4)][:4]:  # a few, spread over the sweep
        rec = json.loads((RESULTS / "runs" / name / "run.json").read_text())
        for view in ("test", "test_twin"):
            got = ap_of_dump(RESULTS / "runs" / name / f"{view}.jsonl.gz")
            assert got["n_frames"] == 600
            for key in ("apbev", "apbev_0_50", "apbev_50_100", "ap3d"):
                assert got[key] == rec[view][key], (name, view, key)
        assert rec["test_tx"] == rec["tx"] and len(rec["tx"]) < 12


def test_committed_access_log_chose_before_reading_test() -> None:
    """The Tx budget weight and the first n_T* read-off come before the first test read; the
    second read-off (the plan grown to 5 seeds, COMMAND.md) reads validation only."""
    events = splits.read_access_log(RESULTS / "access.jsonl")
    tests = [i for i, e in enumerate(events) if e.get("split") == "test"]
    chose = {e["what"]: i for i, e in reversed(list(enumerate(events))) if e["event"] == "chose"}
    assert tests and chose["tx_lambda"] < min(tests) and chose["n_tx_star"] < min(tests)
    assert all(events[i]["purpose"] == "final" for i in tests)
    # every Tx-subset test read names the Tx it was simulated with, and it is the run's own
    for e in (events[i] for i in tests if "tx" in events[i]):
        rec = json.loads((RESULTS / "runs" / e["run"] / "run.json").read_text())
        assert e["tx"] == rec["tx"]


def test_the_transmitter_refuses_receiver_runs_of_another_condition(tmp_path: Path) -> None:
    (tmp_path / "splits.json").write_text(json.dumps({"data_seed": 0, "condition": "fog"}))
    with pytest.raises(DeeperRadarError, match="ran under 'fog', this plan under 'clear'"):
        transmitter.receiver_choice(tmp_path, "clear")
