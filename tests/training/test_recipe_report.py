"""The recipe report: runs -> per-run folders with their dumps, intervals and the paired table."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from deeperradar.hwconfig.errors import DataError
from deeperradar.training.cli_eval import main as eval_main
from deeperradar.training.cli_train import main as train_main
from deeperradar.training.eval.ap import evaluate
from deeperradar.training.eval.preds import ap_from_dump, read_predictions
from deeperradar.training.experiments.recipe_report import main as report_main
from deeperradar.training.experiments.recipe_report import pooled

TINY = ["--n-train", "8", "--n-val", "4", "--n-test", "6", "--width", "8", "--batch-size", "2"]
TINY += ["--steps", "4", "--val-every", "2", "--keep-best", "--quiet"]


def test_two_runs_give_a_paired_table_recomputable_from_the_dumps(tmp_path: Path) -> None:
    cache = tmp_path / "cache"
    runs = {"h": ["--mode", "heuristic", "--n-r", "3"], "l": ["--mode", "learned", "--n-r", "3"]}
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
        frames = read_predictions(report / "runs" / r["name"] / "test.jsonl.gz")
        miss = evaluate([f.pred for f in frames], [f.gt for f in frames], ignored="miss")
        assert r["test_miss"]["ap3d"] == miss["ap3d"]  # misses counted: every box a target
        assert (report / "runs" / r["name"] / "run.json").is_file()
    assert "Learned - heuristic" in (report / "table.md").read_text()
    by_name = {r["name"]: r for r in doc["runs"]}
    assert by_name["RC-heuristic-3-s0"]["agreement"] is None  # a fixed layout samples nothing
    agree = by_name["RC-learned-3-s0"]["agreement"]
    assert 0.0 <= agree["end_of_learning"] <= agree["max"] <= 1.0
    (pair,) = [p for p in doc["pooled"]["pairs"] if p["kind"] == "learned - heuristic"]
    by = {r["name"]: r["test"]["ap3d"]["ap"] for r in doc["runs"]}
    assert pair["ap3d"]["point"] == by["RC-learned-3-s0"] - by["RC-heuristic-3-s0"]
    assert (report / "curves.png").stat().st_size > 1000


def _dumps(seed: int, jitter: float, n_frames: int = 40):  # type: ignore[no-untyped-def]
    """A detector's dump on fixed ground truth: true boxes shifted by ``jitter`` metres."""
    truth = np.random.default_rng(7)
    gts = [np.column_stack([truth.uniform(5, 60, 3), truth.uniform(-10, 10, 3), np.zeros(3),
                            np.full(3, 1.8), np.full(3, 4.5), np.full(3, 1.5), np.zeros(3)])
           for _ in range(n_frames)]  # fmt: skip
    rng = np.random.default_rng(seed)
    preds = []
    for g in gts:
        p = g.copy()
        p[:, :2] += rng.normal(0.0, jitter, (len(g), 2))
        preds.append(np.column_stack([rng.uniform(0.2, 1.0, len(g)), p]))
    return preds, gts, [np.zeros(len(g), bool) for g in gts]


def test_pooled_cells_and_pairs_are_means_over_seeds_with_intervals() -> None:
    rows, dumps = [], {}
    for seed in (0, 1, 2):
        for mode, jitter in (("learned", 0.2), ("heuristic", 0.9)):
            name = f"RC-{mode}-3-s{seed}"
            rows.append({"name": name, "stack": "R+C", "mode": mode, "n_r": 3, "seed": seed})
            dumps[name] = _dumps(10 * seed + (mode == "learned"), jitter)
    pool = pooled(rows, dumps)
    ap = {n: evaluate(p, g, ignore=i)["ap3d"] for n, (p, g, i) in dumps.items()}
    learned = next(c for c in pool["cells"] if c["mode"] == "learned")
    assert learned["seeds"] == [0, 1, 2]
    want = np.mean([ap[f"RC-learned-3-s{s}"] for s in (0, 1, 2)])
    assert learned["ap3d"]["point"] == pytest.approx(want)
    (pair,) = [p for p in pool["pairs"] if p["kind"] == "learned - heuristic"]
    diff = np.mean([ap[f"RC-learned-3-s{s}"] - ap[f"RC-heuristic-3-s{s}"] for s in (0, 1, 2)])
    assert pair["ap3d"]["point"] == pytest.approx(diff) and diff > 10.0
    lo, hi = pair["ap3d"]["ci95"]
    assert 0.0 < lo <= hi and pair["ap3d"]["n_seeds"] == 3  # the better detector, resolved
    rows.append({"name": "RC-heuristic-3-s9", "stack": "R+C", "mode": "heuristic", "n_r": 3,
                 "seed": 9})  # fmt: skip
    dumps["RC-heuristic-3-s9"] = _dumps(9, 0.5, n_frames=39)
    with pytest.raises(DataError, match="different test sets"):
        pooled(rows, dumps)
