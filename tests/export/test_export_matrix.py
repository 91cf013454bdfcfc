"""Export for every n_R in 2..16 and every stack, and INT8 (slow: one export each)."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import onnx
import pytest

from deeperradar.export.exporter import ExportConfig, run_export
from deeperradar.hwconfig import load_profile
from deeperradar.runtime.manifest import STACKS, Manifest

MakeCheckpoint = Callable[[str], Path]  # the conftest fixture


def _check(out: Path, n_r: int, stack: str) -> Manifest:
    manifest = Manifest.from_json((out / "manifest.json").read_text())
    data = (out / "model.onnx").read_bytes()
    manifest.check_onnx(data)
    p = load_profile("mini")
    manifest.check_profile(p)
    assert manifest.stack == stack and manifest.n_r == n_r
    m = manifest.exported_metrics
    m = m.get("fp32_reference", m)  # an INT8 export keeps the fp32 graph's figures apart
    assert m["agreement"]["max_score_diff"] <= 1e-4
    assert m["agreement"]["max_centre_diff_m"] <= 0.01
    assert m["ap_gap_fp32"] <= 0.1
    names = [i.name for i in onnx.load_from_string(data).graph.input]
    assert names == [spec.name for spec in manifest.inputs]
    return manifest


@pytest.mark.slow
@pytest.mark.parametrize("n_r", range(2, 17))
def test_every_n_r(ckpt_r: Path, tmp_path: Path, n_r: int) -> None:
    out = tmp_path / "exp"
    run_export(ExportConfig(ckpt_r, out, n_r=n_r, verify_frames=2, ap_frames=2))
    manifest = _check(out, n_r, "R")
    assert manifest.steering.shape == (64, 12 * n_r)
    assert manifest.inputs[0].shape == (64, n_r, 128, 2)


@pytest.mark.slow
@pytest.mark.parametrize("stack", STACKS)
def test_every_stack(make_checkpoint: MakeCheckpoint, tmp_path: Path, stack: str) -> None:
    out = tmp_path / "exp"
    result = run_export(ExportConfig(make_checkpoint(stack), out, verify_frames=2, ap_frames=2))
    _check(out, result.choice.n_r, stack)


@pytest.mark.slow
def test_int8(ckpt_r: Path, tmp_path: Path) -> None:
    out = tmp_path / "exp"
    cfg = ExportConfig(ckpt_r, out, n_r=7, int8=True, verify_frames=2, ap_frames=2, calib_frames=2)
    run_export(cfg)
    manifest = _check(out, 7, "R")
    assert manifest.precision == "int8"
    ops = {n.op_type for n in onnx.load(str(out / "model.onnx")).graph.node}
    assert {"QLinearConv", "QuantizeLinear", "DequantizeLinear"} <= ops
    m = manifest.exported_metrics
    assert {"ap_onnx", "ap_gap_int8", "ms_per_frame_int8", "fp32_reference"} <= set(m)
    assert m["agreement"]["recall"] >= 0.95 and m["ap_gap_int8"] <= 1.0
