"""deeperradar-eval of a Tx-subset checkpoint: frames of its own Tx set by default."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from deeperradar.training.checkpoint import load_checkpoint
from deeperradar.training.cli_eval import build_parser
from deeperradar.training.cli_eval import main as eval_main
from deeperradar.training.config import DataConfig, TrainConfig
from deeperradar.training.detector import DetectorConfig
from deeperradar.training.loop import train
from deeperradar.training.mimo import MimoConfig
from deeperradar.training.model import ModelConfig


@pytest.fixture(scope="module")
def run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    cfg = TrainConfig(
        model=ModelConfig(
            detector=DetectorConfig(stack="R", width=8),
            mimo_tx=MimoConfig(mode="learned", n_active=3, kappa_min=1.0),
        ),
        data=DataConfig(n_train=2, n_test=2),
        steps=1,
        batch_size=2,
    )
    out = tmp_path_factory.mktemp("txrun")
    train(cfg, out, out / "cache")
    return out


def test_eval_uses_frames_of_the_checkpoints_own_tx(run: Path, tmp_path: Path) -> None:
    ck = run / "checkpoint.pt"
    kept = load_checkpoint(ck).model.selected_tx()
    assert len(kept) == 3
    own, every = tmp_path / "own.json", tmp_path / "all.json"
    assert eval_main([str(ck), "--out", str(own)]) == 0
    assert eval_main([str(ck), "--out", str(every), "--tx-frames", "all"]) == 0
    own_m, every_m = json.loads(own.read_text()), json.loads(every.read_text())
    assert own_m["tx"] == kept and every_m["tx"] is None
    assert own_m["n_frames"] == every_m["n_frames"] == 2
    # the frame caches beside the checkpoint: the all-Tx one training built, and the kept one
    metas = [json.loads(p.read_text()) for p in (run / "cache").glob("frames-*/meta.json")]
    tests = sorted(str(m.get("tx")) for m in metas if m["split"] == "test")
    assert tests == sorted([str(kept), "None"])


def test_eval_help_says_which_frames() -> None:
    text = build_parser().format_help()
    assert "--tx-frames {kept,all}" in text and "kept Tx" in text
