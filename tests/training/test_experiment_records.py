"""Experiment records written before the kept count n_R was renamed read under today's names."""

from __future__ import annotations

import json
from pathlib import Path

from deeperradar.training.experiments.records import read_json, renamed, write_json

RESULTS = Path(__file__).resolve().parents[2] / "docs" / "results"


def test_old_keys_read_as_n_r_at_any_depth() -> None:
    old = {"run": {"n_rx": 3, "seed": 0}, "mimo": {"n_rx": 5, "rx": [0, 4, 8, 12, 15]},
           "cells": [{"n_rx_star": {"lam": 3}, "n_rx_deployed": [3, 4]}],
           "metrics": {"n_rx_deploy": 7}, "n_rxs": 1, "plan": {"n_rx_points": [3, 5]}}  # fmt: skip
    assert renamed(old) == {
        "run": {"n_r": 3, "seed": 0}, "mimo": {"n_r": 5, "rx": [0, 4, 8, 12, 15]},
        "cells": [{"n_r_star": {"lam": 3}, "n_r_deployed": [3, 4]}],
        "metrics": {"n_r_deploy": 7}, "n_rxs": 1, "plan": {"n_r_points": [3, 5]},
    }  # fmt: skip
    new = renamed(old)
    assert renamed(new) == new  # a record of today is read as it is


def test_read_json_gives_todays_names(tmp_path: Path) -> None:
    write_json(tmp_path / "r.json", {"mimo": {"n_rx": 5}})
    assert read_json(tmp_path / "r.json") == {"mimo": {"n_r": 5}}
    assert read_json(tmp_path / "missing.json") is None


def test_the_committed_selection_reads_with_n_r_star() -> None:
    raw = json.loads((RESULTS / "receiver" / "selection.json").read_text())
    assert "n_rx_star" in raw  # committed before the rename, and not rewritten
    sel = read_json(RESULTS / "receiver" / "selection.json")
    assert "n_rx_star" not in sel and sel["n_r_star"].keys() == raw["n_rx_star"].keys()
