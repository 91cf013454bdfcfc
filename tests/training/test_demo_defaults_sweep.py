"""The demo's defaults chosen on validation: the rule picks by validation AP alone, the test
split is read only after the choice is written (and then only hashed), every candidate's
validation AP is its dump's AP, and a rerun trains nothing again."""

from __future__ import annotations

import json
from typing import Any

import pytest

from deeperradar.training import splits
from deeperradar.training.experiments import demo_defaults as dd
from deeperradar.training.experiments.dumps import ap_of_dump


def _rec(steps: int, n_train: int, lam: float, ap: float) -> dict[str, Any]:
    c = dd.Candidate(steps, n_train, lam)
    return {"candidate": {"steps": steps, "n_train": n_train, "lam": lam, "name": c.name},
            "val": {"apbev": ap}}  # fmt: skip


def test_the_rule_takes_the_cheapest_within_the_tolerance_of_the_best() -> None:
    recs = [_rec(1000, 640, 0.02, 30.0), _rec(500, 640, 0.05, 28.5), _rec(500, 320, 0.02, 27.0)]
    pick = dd.choose(recs, tol=2.0, metric="apbev")
    assert pick["candidate"]["name"] == "steps500-n640-lam0.05"  # 28.5 ties 30; 27 does not
    assert pick["ties"] == ["steps1000-n640-lam0.02", "steps500-n640-lam0.05"]
    recs.append(_rec(500, 640, 0.02, 29.0))  # equal cost: the higher validation AP
    assert dd.choose(recs, 2.0, "apbev")["candidate"]["name"] == "steps500-n640-lam0.02"
    assert dd.choose(recs, 0.5, "apbev")["candidate"]["name"] == "steps1000-n640-lam0.02"


@pytest.fixture(scope="module")
def smoke(tmp_path_factory: pytest.TempPathFactory) -> Any:
    tmp = tmp_path_factory.mktemp("demo_defaults")
    dirs = dd.Dirs(tmp / "out", tmp / "work", tmp / "cache")
    splits.seal_test()
    yield dirs, dd.run("smoke", dirs)
    splits.seal_test()
    splits.set_access_log(None)


def test_the_sweep_reads_test_only_after_the_choice(smoke: Any) -> None:
    dirs, res = smoke
    log = splits.read_access_log(dirs.access_log)
    chose = next(i for i, e in enumerate(log) if e["event"] == "chose")
    tests = [i for i, e in enumerate(log) if e.get("split") == "test"]
    assert tests and min(tests) > chose  # only the manifest, after the choice
    assert all(log[i]["purpose"] == "final" and log[i]["run"] == "manifest" for i in tests)
    assert {e["split"] for e in log[:chose] if e["event"] == "read"} == {"train", "val"}
    assert json.loads((dirs.out / "splits.json").read_text())["disjoint"] is True
    assert res["choice"]["candidate"]["name"] in {c.name for c in dd.GRIDS["smoke"].candidates}
    assert res["provenance"]["commit"] and "rule" in res["choice"]


def test_each_candidates_validation_ap_is_its_dumps(smoke: Any) -> None:
    dirs, res = smoke
    for entry in res["candidates"]:
        rec = json.loads(dirs.record(dd.Candidate(**_fields(entry))).read_text())
        got = ap_of_dump(dirs.out / entry["dump"])
        assert got["apbev"] == rec["val"]["apbev"] == entry["val"]["apbev"]
        assert got["n_ignored"] == rec["val"]["n_ignored"]  # DontCare, as on test
        assert rec["val_protocol"] == "dontcare"
    # a rerun reads every candidate back: nothing trains again
    before = [p.stat().st_mtime_ns for p in sorted(dirs.work.glob("*/checkpoint.pt"))]
    dd.run("smoke", dirs)
    assert [p.stat().st_mtime_ns for p in sorted(dirs.work.glob("*/checkpoint.pt"))] == before


def _fields(entry: dict[str, Any]) -> dict[str, Any]:
    c = entry["candidate"]
    return {"steps": c["steps"], "n_train": c["n_train"], "lam": c["lam"]}
