"""The model the demo ships: it still loads and exports with the current code, and the
documented ``deeperradar-train`` command is still what the demo's own training runs."""

from __future__ import annotations

import argparse
import json
import logging
import shlex
from pathlib import Path

import pytest

from deeperradar.demo import cli as cli_demo
from deeperradar.demo import pretrained
from deeperradar.export.exporter import ExportConfig, run_export
from deeperradar.hwconfig.profile import DEFAULT_PROFILE
from deeperradar.training.checkpoint import load_checkpoint
from deeperradar.training.cli_train import build_parser, config_from_args


def test_the_install_carries_the_shipped_model() -> None:
    """Package data (pyproject): a non-editable install, as CI's, has it too."""
    assert pretrained.available(), pretrained.SHIPPED


def _demo_defaults() -> argparse.Namespace:
    return cli_demo.build_parser().parse_args(["--train"])


def test_the_documented_command_is_the_demos_training() -> None:
    args = build_parser().parse_args([*shlex.split(pretrained.TRAIN_ARGS), "--out", "x"])
    assert config_from_args(args) == cli_demo._train_config(_demo_defaults())


def test_the_shipped_checkpoint_is_that_training_and_small() -> None:
    assert pretrained.shipped_config() == cli_demo._train_config(_demo_defaults())
    assert (pretrained.SHIPPED / pretrained.CHECKPOINT).stat().st_size < 5_000_000
    ckpt = load_checkpoint(pretrained.SHIPPED / pretrained.CHECKPOINT, DEFAULT_PROFILE)
    metrics = json.loads((pretrained.SHIPPED / pretrained.METRICS).read_text())
    assert ckpt.metrics == metrics  # the metrics beside it are the checkpoint's own
    assert metrics["steps"] == ckpt.config.steps and metrics["stack"] == "R+C"


def test_the_shipped_checkpoint_loads_and_exports(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    caplog.set_level(logging.INFO, logger="deeperradar.export.exporter")
    result = run_export(
        ExportConfig(
            checkpoint=pretrained.SHIPPED / pretrained.CHECKPOINT,
            out=tmp_path / "export",
            verify_frames=2,
            ap_frames=2,
        )
    )
    metrics = json.loads((pretrained.SHIPPED / pretrained.METRICS).read_text())
    assert result.manifest.n_rx == metrics["mimo"]["n_rx"]  # at the learned budget
    assert {p.name for p in (tmp_path / "export").iterdir()} >= {
        "model.onnx",
        "manifest.json",
        "channels.json",
    }
    said = [r.getMessage() for r in caplog.records]  # the progress a user watches
    assert any(m.startswith("export: simulating 2 held-out") for m in said), said
    assert any(m.startswith("export: ONNX Runtime against PyTorch") for m in said), said
