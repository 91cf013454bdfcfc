"""A velocity run end to end: deeperradar-train --velocity trains its L1 term, and
deeperradar-eval reports the velocity metrics and dumps the velocities that recompute them."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from deeperradar.training.checkpoint import load_checkpoint
from deeperradar.training.cli_eval import main as eval_main
from deeperradar.training.cli_train import main as train_main
from deeperradar.training.eval.preds import ap_from_dump, read_predictions, velocity_from_dump

TINY = ["--n-train", "6", "--n-test", "5", "--width", "8", "--batch-size", "2", "--quiet"]


@pytest.fixture(scope="module")
def run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("vel-run")
    args = [*TINY, "--velocity", "--steps", "3", "--log-every", "1", "--threads", "1"]
    assert train_main([*args, "--out", str(out)]) == 0
    return out


def test_training_logs_the_velocity_term(run: Path) -> None:
    records = [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]
    assert len(records) == 3 and all(r["l1_vel"] > 0.0 for r in records)
    assert load_checkpoint(run / "checkpoint.pt").model.config.detector.velocity


def test_eval_reports_velocity_and_dumps_it(run: Path, tmp_path: Path) -> None:
    out, dump = tmp_path / "m.json", tmp_path / "p.jsonl.gz"
    ck = str(run / "checkpoint.pt")
    assert eval_main([ck, "--out", str(out), "--dump-preds", str(dump)]) == 0
    metrics = json.loads(out.read_text())
    vel = metrics["velocity"]
    assert {"ap3d_vel_0_50", "err2d_p90_50_100", "err_radial_median"} <= set(vel)
    frames = read_predictions(dump)
    assert len(frames) == 5
    assert all(f.pred.shape == (32, 8) and f.pred_velocity is not None for f in frames)
    assert velocity_from_dump(dump) == vel
    again = ap_from_dump(dump)
    for key in ("ap3d", "ap3d_0_50", "apbev"):
        assert again[key] == pytest.approx(metrics[key], abs=1e-9)
    trained = json.loads((run / "metrics.json").read_text())["test"]
    assert trained["ap3d"] == pytest.approx(metrics["ap3d"], abs=1e-9)
