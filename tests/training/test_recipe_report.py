"""The recipe report: runs -> per-run folders with their dumps, intervals and the paired table."""

from __future__ import annotations

import json
from pathlib import Path

from deeperradar.training.cli_eval import main as eval_main
from deeperradar.training.cli_train import main as train_main
from deeperradar.training.eval.preds import ap_from_dump
from deeperradar.training.experiments.recipe_report import main as report_main

TINY = ["--n-train", "8", "--n-val", "4", "--n-test", "6", "--width", "8", "--batch-size", "2"]
TINY += ["--steps", "4", "--val-every", "2", "--keep-best", "--quiet"]


def test_two_runs_give_a_paired_table_recomputable_from_the_dumps(tmp_path: Path) -> None:
    cache = tmp_path / "cache"
    runs = {"h": ["--mode", "heuristic", "--n-rx", "3"], "l": ["--mode", "learned", "--n-rx", "3"]}
    for name, mode in runs.items():
        out = tmp_path / name
        assert train_main([*TINY, *mode, "--out", str(out), "--cache-dir", str(cache)]) == 0
        args = [str(out / "checkpoint.pt"), "--split", "test", "--cache-dir", str(cache)]
        args += ["--out", str(out / "test.json"), "--dump-preds", str(out / "test.jsonl.gz")]
        assert eval_main(args) == 0
        log = [json.loads(ln) for ln in (out / "access.jsonl").read_text().splitlines()]
        assert [e["event"] for e in log if e.get("split") == "test"] == ["read", "read"]
    report = tmp_path / "report"
    assert report_main([str(tmp_path / "h"), str(tmp_path / "l"), "--out", str(report)]) == 0
    doc = json.loads((report / "results.json").read_text())
    names = sorted(r["name"] for r in doc["runs"])
    assert names == ["RC-heuristic-3-s0", "RC-learned-3-s0"]
    assert [p["learned"] for p in doc["pairs"]] == ["RC-learned-3-s0"]
    for r in doc["runs"]:
        again = ap_from_dump(report / "runs" / r["name"] / "test.jsonl.gz")
        assert r["test"]["ap3d"]["ap"] == again["ap3d"]  # the table is the dump's AP
        assert (report / "runs" / r["name"] / "run.json").is_file()
    assert "Learned - heuristic" in (report / "table.md").read_text()
    assert (report / "curves.png").stat().st_size > 1000
