"""The model the demo ships: it still loads and exports with the current code, and the
documented ``deeperradar-train`` command is still what the demo's own training runs."""

from __future__ import annotations

import argparse
import json
import logging
import shlex
from pathlib import Path

import numpy as np
import onnx
import pytest
from onnx import numpy_helper

from deeperradar.demo import cli as cli_demo
from deeperradar.demo import pretrained
from deeperradar.export.exporter import ExportConfig, run_export
from deeperradar.hwconfig import load_profile
from deeperradar.hwconfig.emu.adc_sources import ReplaySource
from deeperradar.hwconfig.profile import DEFAULT_PROFILE
from deeperradar.runtime.manifest import Manifest
from deeperradar.runtime.sensor_replay import SensorReplay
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
    _is_the_shipped_export(tmp_path / "export")


SHIPPED_EXPORT = pretrained.SHIPPED / "export"
# What an export measures on the machine that runs it, not what it is: the AP frames asked
# for, the timing, and the .onnx sha256 (the model's metadata embeds both).
MEASURED = ("verify_frames", "ap_frames", "agreement", "ap_torch", "ap_onnx_fp32", "ap_gap_fp32",
            "ms_per_frame_fp32", "ap_onnx")  # fmt: skip


def _graph(path: Path) -> onnx.ModelProto:
    model = onnx.load(str(path))
    del model.metadata_props[:]  # the embedded manifest: compared as manifest.json
    return model


def _at_most_one_ulp_apart(a: np.ndarray, b: np.ndarray) -> bool:
    """Equal, or (floats) within one unit in the last place: a constant folded from
    trigonometry (the steering) may round differently where numpy's kernels differ by CPU."""
    if a.dtype != b.dtype or a.shape != b.shape:
        return False
    if not np.issubdtype(a.dtype, np.floating):
        return bool(np.array_equal(a, b))
    ulp = np.spacing(np.maximum(np.abs(a), np.abs(b)))
    return bool(np.all(np.abs(a - b) <= ulp))


def _is_the_shipped_export(fresh: Path) -> None:
    """``fresh`` (deeperradar-export of the shipped checkpoint, now) is the shipped export."""
    shipped = Manifest.from_json((SHIPPED_EXPORT / "manifest.json").read_text())
    shipped.check_onnx((SHIPPED_EXPORT / "model.onnx").read_bytes())  # the sha, the metadata
    ours = json.loads((fresh / "manifest.json").read_text())
    theirs = json.loads((SHIPPED_EXPORT / "manifest.json").read_text())
    for doc in (ours, theirs):
        doc["onnx"].pop("sha256")
        for key in MEASURED:
            doc["exported_metrics"].pop(key)
    assert ours == theirs
    assert (fresh / "channels.json").read_text() == (SHIPPED_EXPORT / "channels.json").read_text()
    a, b = _graph(fresh / "model.onnx"), _graph(SHIPPED_EXPORT / "model.onnx")
    assert [(n.op_type, list(n.input), list(n.output)) for n in a.graph.node] == [
        (n.op_type, list(n.input), list(n.output)) for n in b.graph.node
    ]
    ta = {t.name: numpy_helper.to_array(t) for t in a.graph.initializer}
    tb = {t.name: numpy_helper.to_array(t) for t in b.graph.initializer}
    assert ta.keys() == tb.keys()
    differ = [k for k in ta if not _at_most_one_ulp_apart(ta[k], tb[k])]
    assert not differ, differ


def test_the_ulp_comparison_is_not_vacuous() -> None:
    a = np.array([1.0, -0.5, 1e-3], dtype=np.float32)
    assert _at_most_one_ulp_apart(a, np.nextafter(a, np.float32(2)))
    assert not _at_most_one_ulp_apart(a, a + 2 * np.spacing(a))
    assert not _at_most_one_ulp_apart(np.array([3]), np.array([4]))


def test_the_shipped_replay_is_what_the_lean_install_streams() -> None:
    """demo/shipped_model/replay: a few of the demo's test frames (all 16 Rx) and their camera,
    so the shipped R+C export runs on the lean install (.ci/lean_runtime.sh)."""
    replay = pretrained.SHIPPED / "replay"
    profile = load_profile(DEFAULT_PROFILE)
    assert len(ReplaySource(replay, profile)) == 2
    assert SensorReplay(replay).frames == 2
    manifest = Manifest.from_json((SHIPPED_EXPORT / "manifest.json").read_text())
    manifest.check_profile(profile)  # the export and the replay are of one profile
