"""deeperradar-export --int8: gated against the fp32 graph, refused whole, reported as INT8."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import onnx
import pytest
from onnx import numpy_helper

from deeperradar.export import exporter as exporter_mod
from deeperradar.export.cli import main
from deeperradar.export.exporter import ExportConfig, run_export
from deeperradar.export.quantize import quantize_int8
from deeperradar.hwconfig.errors import ExportError
from deeperradar.runtime.manifest import Manifest

FAST = ["--verify-frames", "2", "--ap-frames", "4", "--calib-frames", "2", "--quiet"]
# Enough evidence for an INT8 verdict from the tiny checkpoint: 8 frames, and a threshold
# its (barely trained) scores reach (19 fp32 boxes >= 0.05 when this was written).
VERDICT = ["--verify-frames", "2", "--ap-frames", "8", "--calib-frames", "2", "--quiet",
           "--int8-min-score", "0.05"]  # fmt: skip
HEAT_BIAS = "detector.head.heat_out.bias"


def _scores_raised(model: onnx.ModelProto, calibration: list, config: object = None) -> bytes:
    """The real INT8 graph with its heat bias raised by 8: every peak becomes a detection."""
    q = onnx.load_from_string(quantize_int8(model, calibration))
    (bias,) = [t for t in q.graph.initializer if t.name == HEAT_BIAS]
    bias.CopyFrom(numpy_helper.from_array(numpy_helper.to_array(bias) + np.float32(8.0), HEAT_BIAS))
    return q.SerializeToString()


def test_an_int8_graph_that_invents_boxes_is_refused_and_nothing_written(
    ckpt_r: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Fault injection into a real quantised graph, run in ONNX Runtime and gated."""
    out = tmp_path / "exp"
    monkeypatch.setattr(exporter_mod, "quantize_int8", _scores_raised)
    cfg = ExportConfig(ckpt_r, out, int8=True, verify_frames=2, ap_frames=4, calib_frames=2)
    with pytest.raises(ExportError, match=r"INT8 graph is refused .*matched-box precision 0\.000"):
        run_export(cfg)
    assert list(tmp_path.iterdir()) == []  # no export directory, no temp directory


@pytest.mark.slow  # ~15 s: the refusal itself is tested above, this is its one line
def test_the_cli_names_what_the_int8_gate_refused(
    ckpt_r: Path,
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
) -> None:
    monkeypatch.setattr(exporter_mod, "quantize_int8", _scores_raised)
    out = tmp_path / "exp"
    assert main([str(ckpt_r), "--out", str(out), "--int8", *FAST]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "INT8 graph is refused" in err and "precision" in err
    assert not out.exists()


def test_an_int8_export_reports_int8_figures(
    ckpt_r: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "exp"
    assert main([str(ckpt_r), "--out", str(out), "--int8", *VERDICT]) == 0
    summary = json.loads(capsys.readouterr().out)
    manifest = Manifest.from_json((out / "manifest.json").read_text())
    m = manifest.exported_metrics
    assert manifest.precision == summary["precision"] == "int8"
    # what the summary and the manifest call the agreement and the AP are the INT8 graph's
    assert summary["agreement"] == m["agreement"] and "recall" in m["agreement"]
    assert summary["ap3d_onnx"] == m["ap_onnx"]["ap3d"] == m["agreement"]["ap"]["ap3d_int8"]
    assert "ap_onnx_fp32" not in m and "ms_per_frame_fp32" not in m
    assert m["fp32_reference"]["agreement"]["unmatched"] == 0  # the graph INT8 was gated on
    assert m["agreement"]["gate"]["min_score"] == 0.05 and m["ap_gap_int8"] <= 1.0
    assert m["agreement"]["frames"] >= 8 and m["agreement"]["fp32_boxes"] >= 8  # not vacuous
    ops = {n.op_type for n in onnx.load(str(out / "model.onnx")).graph.node}
    assert "QLinearConv" in ops or "QuantizeLinear" in ops


def test_a_bad_gate_threshold_is_one_line(
    ckpt_r: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "exp"
    assert main([str(ckpt_r), "--out", str(out), "--int8", "--int8-min-score", "1.5"]) == 2
    err = capsys.readouterr().err.strip()
    assert err == "deeperradar-export: error: the INT8 gate's min_score must be in [0, 1], got 1.5"
    assert not out.exists()
