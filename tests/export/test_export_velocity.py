"""Export of a model with the velocity head: the graph's boxes carry vx, vy, the manifest
names that layout, and ONNX Runtime matches PyTorch on the velocity as on the other fields."""

from __future__ import annotations

import uuid
from pathlib import Path

import numpy as np
import onnx
import pytest

from deeperradar.export.cli import main
from deeperradar.export.exporter import held_out_frames
from deeperradar.export.graph import DeployModel, deploy_feeds, source_boxes
from deeperradar.export.verify import VELOCITY_TOL_MPS, compare_boxes, session
from deeperradar.hwconfig import can_codec as cc
from deeperradar.hwconfig.can_objects import VELOCITY_RESOLUTION_MPS, decode_objects_with_velocity
from deeperradar.runtime.can_bus import read_log
from deeperradar.runtime.config import EmulateConfig, RuntimeConfig
from deeperradar.runtime.manifest import VELOCITY_BOX_COLUMNS, Manifest
from deeperradar.runtime.session import run
from deeperradar.runtime.sinks import read_boxes
from deeperradar.training.checkpoint import load_checkpoint

FAST = ["--verify-frames", "2", "--ap-frames", "2", "--quiet"]


@pytest.fixture(scope="module")
def ckpt_v(ckpt_r_velocity: Path) -> Path:
    return ckpt_r_velocity


@pytest.fixture(scope="module")
def export_v(ckpt_v: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("exp-vel") / "r"
    assert main([str(ckpt_v), "--out", str(out), *FAST]) == 0
    return out


def test_the_graph_outputs_velocity_and_the_manifest_says_so(export_v: Path) -> None:
    manifest = Manifest.from_json((export_v / "manifest.json").read_text())
    assert manifest.has_velocity
    assert manifest.outputs[0].columns == VELOCITY_BOX_COLUMNS
    assert manifest.outputs[0].shape == (16, 10)
    model = onnx.load(str(export_v / "model.onnx"))
    (out,) = model.graph.output
    assert [d.dim_value for d in out.type.tensor_type.shape.dim] == [16, 10]
    agreement = manifest.exported_metrics["agreement"]
    assert agreement["max_velocity_diff_mps"] <= VELOCITY_TOL_MPS


def test_onnx_velocity_matches_pytorch_on_fresh_frames(export_v: Path, ckpt_v: Path) -> None:
    ckpt = load_checkpoint(ckpt_v)
    manifest = Manifest.from_json((export_v / "manifest.json").read_text())
    deploy = DeployModel(ckpt.model, manifest.active_rx).eval()
    sess = session((export_v / "model.onnx").read_bytes())
    ours, ref = [], []
    for f in held_out_frames(ckpt, "test", 4)[2:]:  # frames the exporter did not verify on
        ours.append(sess.run(None, deploy_feeds(deploy, f.iq, f.image, f.lidar))[0])
        ref.append(source_boxes(ckpt.model, manifest.active_rx, f.iq, f.image, f.lidar))
    agreement = compare_boxes(ours, ref)
    assert agreement.ok(), agreement
    assert agreement.max_velocity_diff_mps is not None
    assert agreement.max_velocity_diff_mps <= VELOCITY_TOL_MPS
    # a velocity off by more than the tolerance is a disagreement, the rest alike
    bent = [b.copy() for b in ref]
    bent[0][:, 8] += 2 * VELOCITY_TOL_MPS
    assert not compare_boxes(bent, ref).ok()


def test_an_export_without_velocity_records_no_velocity_field() -> None:
    boxes = [np.array([[0.9, 10.0, 0.0, 0.0, 1.8, 4.5, 1.5, 0.0]])]
    record = compare_boxes(boxes, boxes).to_dict()
    assert "max_velocity_diff_mps" not in record and "velocity_mps" not in record["tol"]


def test_the_runtime_sends_the_exported_velocity_on_can(export_v: Path, tmp_path: Path) -> None:
    """deeperradar-run on the export: the JSON lines' vx, vy are what the CAN log decodes."""
    boxes_out, can_log = tmp_path / "boxes.jsonl", tmp_path / "can.asc"
    report = run(
        RuntimeConfig(
            export=export_v,
            allow_unsigned=True,
            can_channel=uuid.uuid4().hex,
            udp_port=0,
            frames=2,
            boxes_out=boxes_out,
            can_objects=True,
            can_log=can_log,
            emulate=EmulateConfig(seed=0),
        )
    )
    assert report.error is None, report.error
    lines = {line["frame"]: np.asarray(line["boxes"]) for line in read_boxes(boxes_out)}
    assert lines and all(b.shape[1] == 10 for b in lines.values())
    ids = (cc.frame_id("RADAR_OBJECT_HEADER"), cc.frame_id("RADAR_OBJECT"))
    frames = [
        (m.arbitration_id, bytes(m.data)) for m in read_log(can_log) if m.arbitration_id in ids
    ]
    heads = [i for i, (fid, _) in enumerate(frames) if fid == ids[0]] + [len(frames)]
    assert len(heads) - 1 == len(lines)
    for a, b in zip(heads[:-1], heads[1:], strict=True):
        frame_id, _, _, velocity = decode_objects_with_velocity(frames[a:b])
        assert velocity is not None
        # the JSON rounds to 1e-5, the DBC to half a count
        tol = VELOCITY_RESOLUTION_MPS / 2 + 1e-5
        np.testing.assert_allclose(velocity, lines[frame_id][:, 8:], atol=tol)


def test_a_velocity_model_is_refused_in_the_older_manifest_schema(
    ckpt_v: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """Schema 2 runtimes read 8-column boxes: a velocity export in schema 2 would be misread."""
    out = tmp_path / "old"
    assert main([str(ckpt_v), "--out", str(out), "--manifest-schema", "2", *FAST]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "velocity head exports with manifest schema 3" in err[0]
    assert not out.exists()
