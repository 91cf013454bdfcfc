"""Tiny training checkpoints for the export tests, made once per test session."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import replace
from pathlib import Path

import pytest

from deeperradar.training.config import DataConfig, TrainConfig
from deeperradar.training.detector import DetectorConfig
from deeperradar.training.loop import train
from deeperradar.training.mimo import MimoConfig
from deeperradar.training.model import ModelConfig

MakeCheckpoint = Callable[[str], Path]


def tiny_config(stack: str) -> TrainConfig:
    """2 steps on 4 simulated `mini` frames (8 held out: enough for an INT8 verdict), a
    narrow detector: seconds on one core."""
    return TrainConfig(
        profile="mini",
        model=ModelConfig(
            detector=DetectorConfig(stack=stack, width=8, top_k=16),
            mimo=MimoConfig(mode="budget", n_active=5.0),
        ),
        data=DataConfig(n_train=4, n_test=8),
        steps=2,
        batch_size=2,
        checkpoint_every=2,
        log_every=1,
    )


@pytest.fixture(scope="session")
def make_checkpoint(tmp_path_factory: pytest.TempPathFactory) -> MakeCheckpoint:
    """``make_checkpoint(stack)`` -> path of a tiny trained checkpoint (cached per stack)."""
    root = tmp_path_factory.mktemp("ckpt")
    made: dict[str, Path] = {}

    def make(stack: str) -> Path:
        if stack not in made:
            out = root / stack.replace("+", "_")
            result = train(tiny_config(stack), out, cache_dir=root / "cache", evaluate_at_end=False)
            made[stack] = result.checkpoint
        return made[stack]

    return make


@pytest.fixture(scope="session")
def ckpt_r(make_checkpoint: MakeCheckpoint) -> Path:
    return make_checkpoint("R")


@pytest.fixture(scope="session")
def ckpt_r_velocity(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A tiny R checkpoint with the velocity head."""
    cfg = tiny_config("R")
    det = replace(cfg.model.detector, velocity=True)
    cfg = replace(cfg, model=replace(cfg.model, detector=det))
    root = tmp_path_factory.mktemp("ckpt-vel")
    return train(cfg, root / "run", cache_dir=root / "cache", evaluate_at_end=False).checkpoint
