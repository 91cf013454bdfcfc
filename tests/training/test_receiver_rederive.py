"""The receiver experiment's committed choices re-derive from its committed inputs, with the
experiment's own rules; a choice that does not is refused, not rewritten."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest

from deeperradar.hwconfig.errors import DataError
from deeperradar.training.experiments import receiver, receiver_rederive
from deeperradar.training.experiments.receiver_plan import PLANS
from deeperradar.training.experiments.records import renamed

RESULTS = Path(__file__).resolve().parents[2] / "docs" / "results" / "receiver"
PLAN = PLANS["receiver"]


def _copy(tmp_path: Path) -> receiver.Dirs:
    out = tmp_path / "receiver"
    for path in RESULTS.glob("runs/*/run.json"):
        dest = out / path.relative_to(RESULTS)
        dest.parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(path, dest)
    shutil.copyfile(RESULTS / "selection.json", out / "selection.json")
    return receiver.Dirs(out, tmp_path / "work", tmp_path / "cache")


def test_the_committed_selection_rederives_to_itself() -> None:
    # committed before n_R was renamed ("n_rx_star"): read under today's names
    committed = renamed(json.loads((RESULTS / "selection.json").read_text()))
    again = receiver_rederive.selection(PLAN, receiver.Dirs(RESULTS, Path("w"), Path("c")))
    assert {k: v for k, v in again.items() if k != "provenance"} == {
        k: v for k, v in committed.items() if k != "provenance"
    }
    assert committed["plan"]["val_protocol"] == "miss"  # what that sweep's validation ran
    assert committed["provenance"]["written_by"] == receiver_rederive.WRITTEN_BY
    assert committed["provenance"]["commit"] and committed["provenance"]["cpu_model"]
    assert len(committed["trained"]) == 67 and committed["not_trained"] == []


def test_a_choice_the_inputs_do_not_give_is_refused(tmp_path: Path) -> None:
    dirs = _copy(tmp_path)
    sel = json.loads(dirs.selection.read_text())
    sel["n_rx_star"]["R+C learned"]["n_rx_star"] = 5  # validation gives 3
    dirs.selection.write_text(json.dumps(sel))
    with pytest.raises(DataError, match=r"differs .* in \['n_r_star'\]"):
        receiver_rederive.selection(PLAN, dirs)
    sel = json.loads((RESULTS / "selection.json").read_text())
    run = dirs.out / "runs" / "RC-learned-3-s0" / "run.json"
    rec = json.loads(run.read_text())
    rec["val"]["apbev"] += 20.0  # a validation record that no longer gives the same n_R*
    run.write_text(json.dumps(rec))
    dirs.selection.write_text(json.dumps(sel))
    with pytest.raises(DataError, match="n_r_star"):
        receiver_rederive.selection(PLAN, dirs)


def test_manifest_differences_are_named_field_by_field() -> None:
    old = json.loads((RESULTS / "splits.json").read_text())
    new = json.loads(json.dumps(old)) | {"provenance": {"commit": "x"}}
    assert receiver_rederive.field_differences(old, new) == []  # provenance aside
    new["test"]["cache_key"] = "0123456789abcdef"
    new["val"]["digest"] = "fedcba9876543210"
    assert receiver_rederive.field_differences(old, new) == ["test.cache_key", "val.digest"]
