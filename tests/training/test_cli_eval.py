"""deeperradar-eval as a user runs it: metrics JSON, a prediction dump that recomputes the AP."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from deeperradar.training.cli_eval import main as eval_main
from deeperradar.training.config import DataConfig, TrainConfig
from deeperradar.training.data import SyntheticDataset
from deeperradar.training.detector import DetectorConfig
from deeperradar.training.eval.preds import ap_from_dump, read_predictions
from deeperradar.training.loop import train
from deeperradar.training.mimo import MimoConfig
from deeperradar.training.model import ModelConfig


@pytest.fixture(scope="module")
def run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    cfg = TrainConfig(
        model=ModelConfig(
            detector=DetectorConfig(stack="R+C", width=8),
            mimo=MimoConfig(mode="learned", n_active=5),
        ),
        data=DataConfig(n_train=6, n_test=5),
        steps=3,
        batch_size=2,
    )
    out = tmp_path_factory.mktemp("run")
    train(cfg, out, out / "cache")
    return out


def test_eval_writes_metrics_and_a_dump_that_recomputes_them(run: Path, tmp_path: Path) -> None:
    out, dump = tmp_path / "m.json", tmp_path / "p.jsonl"
    assert (
        eval_main([str(run / "checkpoint.pt"), "--out", str(out), "--dump-preds", str(dump)]) == 0
    )
    metrics = json.loads(out.read_text())
    assert metrics["n_frames"] == 5 and metrics["split"] == "test"
    prov = metrics["provenance"]  # what scored it: code, versions, CPU
    assert prov["versions"]["numpy"] and prov["cpu_model"] and "commit" in prov
    frames = read_predictions(dump)
    assert len(frames) == 5 and all(f.pred.shape == (32, 8) for f in frames)
    again = ap_from_dump(dump)
    for key in ("ap3d", "ap3d_0_50", "ap3d_50_100", "apbev"):
        assert again[key] == pytest.approx(metrics[key], abs=1e-9)
    # the metrics the training run recorded are the same evaluation
    trained = json.loads((run / "metrics.json").read_text())["test"]
    assert trained["ap3d"] == pytest.approx(metrics["ap3d"], abs=1e-9)


def test_eval_scores_dontcare_by_default_and_the_old_protocol_on_ask(
    run: Path, tmp_path: Path
) -> None:
    ck = str(run / "checkpoint.pt")
    scored = {}
    for mode in ("dontcare", "miss"):
        out, dump = tmp_path / f"{mode}.json", tmp_path / f"{mode}.jsonl"
        flag = [] if mode == "dontcare" else ["--ignored", "miss"]
        assert eval_main([ck, "--out", str(out), "--dump-preds", str(dump), *flag]) == 0
        scored[mode] = json.loads(out.read_text()), dump
    dontcare, dump = scored["dontcare"]
    miss, _ = scored["miss"]
    assert dontcare["ignored"] == "dontcare" and miss["ignored"] == "miss"
    assert dontcare["ignore_flags"] is True
    spec = {"profile": "mini", "split": "test", "seed": 0, "preset": "realistic"}
    assert dontcare["dataset"] == {**spec, "radial_layouts": False, "start": 0}
    # the dump carries the simulator's flags, and reproduces either protocol's AP
    ds = SyntheticDataset("mini", "test", seed=0, size=5)
    flags = [f.ignore for f in read_predictions(dump)]
    for i, f in enumerate(flags):
        assert f is not None and f.tolist() == ds.labels(i)[1].tolist()
    hidden = sum(int(f.sum()) for f in flags if f is not None)
    assert hidden > 0 and dontcare["n_ignored"] == hidden and miss["n_ignored"] == 0
    assert dontcare["n_ignored_0_50"] + dontcare["n_ignored_50_100"] <= hidden
    assert miss["n_gt"] == dontcare["n_gt"] + hidden
    for mode, metrics in (("dontcare", dontcare), ("miss", miss)):
        again = ap_from_dump(dump, ignored=mode)
        for key in ("ap3d", "ap3d_0_50", "ap3d_50_100", "apbev", "n_gt_50_100"):
            assert again[key] == pytest.approx(metrics[key], abs=1e-9)


def test_eval_refuses_bad_checkpoints(
    run: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "m.json"
    assert eval_main([str(run / "checkpoint.pt"), "--profile", "radial", "--out", str(out)]) == 2
    assert "trained for profile 'mini'" in capsys.readouterr().err
    junk = tmp_path / "junk.pt"
    junk.write_bytes(b"\x00" * 100)
    assert eval_main([str(junk), "--out", str(out)]) == 2
    assert "not a readable checkpoint" in capsys.readouterr().err
    assert not out.exists()
