"""The demo's training defaults are the candidate its validation sweep chose
(docs/results/demo_defaults): the choice re-derives from the committed candidates by the
declared rule, each candidate's validation AP recomputes from its committed dump, and the
configuration the sweep trained for that candidate is exactly the demo's."""

from __future__ import annotations

import json
from pathlib import Path

from deeperradar.demo import cli as cli_demo
from deeperradar.training.experiments import demo_defaults as dd
from deeperradar.training.experiments.dumps import ap_of_dump

RESULTS = Path(__file__).resolve().parents[2] / "docs" / "results" / "demo_defaults"


def _results() -> dict:
    return json.loads((RESULTS / "results.json").read_text())


def test_the_sweep_trains_each_candidate_as_the_demo_would() -> None:
    for key, value in dd.FIXED.items():
        assert cli_demo.TRAIN_DEFAULTS[key] == value, key
    args = cli_demo.build_parser().parse_args(
        ["--train", "--steps", "1000", "--n-train", "640", "--lam", "0.05"]
    )
    assert cli_demo._train_config(args) == dd.candidate_config(dd.Candidate(1000, 640, 0.05))


def test_the_demo_defaults_are_the_chosen_candidate() -> None:
    chosen = _results()["choice"]["candidate"]
    c = dd.Candidate(chosen["steps"], chosen["n_train"], chosen["lam"])
    defaults = cli_demo.build_parser().parse_args(["--train"])
    assert cli_demo._train_config(defaults) == dd.candidate_config(c)


def test_the_choice_rederives_and_every_ap_recomputes_from_its_dump() -> None:
    res = _results()
    grid = dd.GRIDS[res["grid"]]
    assert [e["candidate"]["name"] for e in res["candidates"]] == [
        c.name for c in grid.candidates
    ]  # every declared candidate was scored
    again = dd.choose(res["candidates"], grid.tol_ap, grid.metric)
    assert again == res["choice"]
    for entry in res["candidates"]:
        got = ap_of_dump(RESULTS / entry["dump"])
        assert got["n_frames"] == grid.n_val and entry["val_protocol"] == "dontcare"
        for key in ("apbev", "apbev_0_50", "apbev_50_100", "ap3d", "n_ignored"):
            assert got[key] == entry["val"][key], (entry["candidate"]["name"], key)
    assert res["provenance"]["commit"] and res["provenance"]["torch_threads"] == 1
    assert json.loads((RESULTS / "splits.json").read_text())["disjoint"] is True
