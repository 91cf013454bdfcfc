"""deeperradar-export at (n_T, n_R): a Tx-budget checkpoint from deeperradar-train, exported,
verified on frames of only its kept Tx, with the Tx mask in channels.json and the manifest."""

from __future__ import annotations

import contextlib
import io
import json
import sys
import uuid
from pathlib import Path
from typing import Any

import can_logs
import numpy as np
import pytest

from deeperradar.export import exporter as exporter_mod
from deeperradar.export.cli import main as export_main
from deeperradar.export.exporter import ExportConfig, held_out_frames, run_export
from deeperradar.export.graph import DeployModel, deploy_feeds, source_boxes
from deeperradar.export.verify import compare_boxes, session
from deeperradar.hwconfig import ddm_code, load_profile
from deeperradar.hwconfig.adc import unpack_frame
from deeperradar.hwconfig.channels import ChannelConfig
from deeperradar.hwconfig.ddm_code import max_velocity_mps
from deeperradar.hwconfig.emu.adc_sources import SimulatedSource
from deeperradar.hwconfig.errors import ExportError
from deeperradar.runtime.config import EmulateConfig, RuntimeConfig
from deeperradar.runtime.dsp.factored import graph_constants
from deeperradar.runtime.manifest import Manifest
from deeperradar.runtime.session import run
from deeperradar.runtime.sinks import read_boxes
from deeperradar.training.checkpoint import load_checkpoint
from deeperradar.training.cli_train import main as train_main

Exported = tuple[Path, dict[str, Any]]
FAST = ["--verify-frames", "2", "--ap-frames", "2", "--quiet"]


@pytest.fixture(scope="module")
def tx_ckpt(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A tiny R checkpoint with a Tx budget (initial n_T 3) and an Rx budget (n_R 5)."""
    out = tmp_path_factory.mktemp("txbudget")
    flags = ["--stack", "R", "--width", "8", "--mode", "budget", "--n-r", "5"]
    flags += ["--tx-mode", "budget", "--n-tx", "3", "--n-train", "4", "--n-test", "4"]
    flags += ["--steps", "2", "--batch-size", "2", "--out", str(out), "--quiet"]
    assert train_main(flags) == 0
    return out / "checkpoint.pt"


@pytest.fixture(scope="module")
def exported(tx_ckpt: Path, tmp_path_factory: pytest.TempPathFactory) -> Exported:
    """The export as a user runs it, and the summary line it prints."""
    out = tmp_path_factory.mktemp("txexport") / "exp"
    printed = io.StringIO()
    with contextlib.redirect_stdout(printed):
        assert export_main([str(tx_ckpt), "--out", str(out), *FAST]) == 0
    return out, json.loads(printed.getvalue())


def test_export_carries_the_kept_tx(tx_ckpt: Path, exported: Exported) -> None:
    out, summary = exported
    ckpt = load_checkpoint(tx_ckpt)
    kept = ckpt.model.selected_tx()
    assert 1 <= len(kept) < 12
    p = ckpt.profile
    channels = ChannelConfig.from_json((out / "channels.json").read_text())
    assert list(channels.tx) == kept
    raw = json.loads((out / "channels.json").read_text())
    assert raw["tx_mask"] == sum(1 << t for t in kept)  # TX_EN_MASK as the radar gets it
    manifest = Manifest.from_json((out / "manifest.json").read_text())
    assert list(manifest.channels.tx) == kept
    assert manifest.steering.shape == (p.n_angle, len(kept) * len(manifest.active_rx))
    record = manifest.exported_metrics["tx_choice"]
    v = max_velocity_mps(p, kept)
    assert record["tx"] == kept and record["n_tx"] == len(kept) and record["how"] == "budget"
    assert record["max_velocity_mps"] == pytest.approx(v)
    assert summary["tx"] == kept and summary["n_tx"] == len(kept)
    assert summary["max_velocity_mps"] == pytest.approx(v)
    assert manifest.exported_metrics["agreement"]["unmatched"] == 0
    # the manifest's own Tx block (schema 2 on), which the runtime checks against the profile
    assert manifest.schema_version == 3 and manifest.max_velocity_mps == pytest.approx(v)
    block = json.loads((out / "manifest.json").read_text())["tx"]
    assert block["active_tx"] == kept and block["n_tx"] == len(kept)
    assert block["n_virtual"] == len(kept) * len(manifest.active_rx)
    manifest.check_profile(p)


def test_onnx_matches_the_torch_twin_on_frames_of_the_kept_tx(
    tx_ckpt: Path, exported: Exported
) -> None:
    """Independently of the exporter's check, on held-out frames it did not verify on."""
    out, _ = exported
    ckpt = load_checkpoint(tx_ckpt)
    manifest = Manifest.from_json((out / "manifest.json").read_text())
    rx, tx = manifest.active_rx, tuple(manifest.channels.tx)
    deploy = DeployModel(ckpt.model, rx, tx).eval()
    sess = session((out / "model.onnx").read_bytes())
    frames = held_out_frames(ckpt, "test", 4, tx)[2:]
    ours = [sess.run(None, deploy_feeds(deploy, f.iq, f.image, f.lidar))[0] for f in frames]
    ref = [source_boxes(ckpt.model, rx, f.iq, f.image, f.lidar, tx) for f in frames]
    agreement = compare_boxes(ours, ref)
    assert agreement.ok(), agreement
    # the reference decodes as the deployed radar: decoding these frames as all-Tx training
    # frames (the profile's own gap) is another radar map, hence other boxes
    wrong = [source_boxes(ckpt.model, rx, f.iq, f.image, f.lidar) for f in frames]
    assert max(float(np.abs(a - b).max()) for a, b in zip(ref, wrong, strict=True)) > 1e-3


def test_explicit_tx_and_a_repeating_set(
    tx_ckpt: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "exp"
    assert export_main([str(tx_ckpt), "--out", str(out), "--tx", "0,4", *FAST]) == 2
    err = capsys.readouterr().err.strip()
    assert "Traceback" not in err and len(err.splitlines()) == 1
    assert "Tx [0, 4] occupy DDM slots" in err and "repeats" in err
    assert not out.exists()


def test_the_export_refuses_a_reference_that_decodes_every_tx(
    tx_ckpt: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Fault injection: a torch reference that ignores which Tx transmitted must not pass."""
    real = exporter_mod.source_boxes

    def every_tx(*args: Any) -> np.ndarray:
        return real(*args[:5])  # type: ignore[no-any-return]  # no tx: the training decoding

    monkeypatch.setattr(exporter_mod, "source_boxes", every_tx)
    out = tmp_path / "exp"
    with pytest.raises(ExportError, match="disagrees with PyTorch"):
        run_export(ExportConfig(tx_ckpt, out, verify_frames=2, ap_frames=2))
    assert not out.exists()


def test_one_export_checks_its_tx_list_once(
    tx_ckpt: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The Tx list is checked where the export chooses it; every later stage (channels, deploy
    graph, torch reference, per frame) takes the checked list as it is."""
    real = ddm_code.check_decodable
    calls: list[object] = []

    def counting(profile: Any, tx: Any = None) -> list[int]:
        calls.append(tx)
        return real(profile, tx)

    for name, mod in list(sys.modules.items()):  # every module that holds the checker
        if name.startswith("deeperradar") and getattr(mod, "check_decodable", None) is real:
            monkeypatch.setattr(mod, "check_decodable", counting)
    graph_constants.cache_clear()  # a cached graph must not hide a check
    result = run_export(ExportConfig(tx_ckpt, tmp_path / "exp", verify_frames=2, ap_frames=2))
    kept = load_checkpoint(tx_ckpt).model.selected_tx()
    assert result.tx_choice is not None and list(result.tx_choice.tx) == kept
    assert len(calls) == 1, calls


@pytest.mark.slow  # one more full export
def test_a_checkpoint_without_a_tx_design_exports_an_explicit_tx_list(
    ckpt_r: Path, tmp_path: Path
) -> None:
    result = run_export(ExportConfig(ckpt_r, tmp_path / "exp", tx=(7, 0, 3), verify_frames=2))
    assert result.tx_choice is not None and result.tx_choice.how == "explicit"
    channels = json.loads((tmp_path / "exp" / "channels.json").read_text())
    assert channels["tx"] == [0, 3, 7] and channels["tx_mask"] == 0b10001001
    assert result.metrics["agreement"]["unmatched"] == 0


@pytest.mark.slow  # an INT8 export: calibration and gate
def test_an_int8_export_calibrates_on_frames_of_the_kept_tx(
    tx_ckpt: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    seen: list[tuple[int, ...] | None] = []
    real = exporter_mod.held_out_frames

    def spy(ckpt: Any, split: str, count: int, tx: tuple[int, ...] | None = None) -> Any:
        seen.append(tx)
        return real(ckpt, split, count, tx)

    monkeypatch.setattr(exporter_mod, "held_out_frames", spy)
    cfg = ExportConfig(tx_ckpt, tmp_path / "exp", int8=True, verify_frames=2, ap_frames=4)
    result = run_export(cfg)
    kept = tuple(load_checkpoint(tx_ckpt).model.selected_tx())
    assert result.manifest.precision == "int8" and tuple(result.manifest.channels.tx) == kept
    assert seen == [kept, kept]  # the verification frames, then the calibration frames


def test_the_export_runs_against_the_emulated_radar(exported: Exported, tmp_path: Path) -> None:
    """The runtime pushes the export's TX_EN_MASK, the emulator echoes it, every frame comes
    from those Tx only, and the boxes are the exported graph's on them."""
    out, _ = exported
    manifest = Manifest.from_json((out / "manifest.json").read_text())
    rx, tx = manifest.active_rx, tuple(manifest.channels.tx)
    log = tmp_path / "can.asc"
    report = run(
        RuntimeConfig(
            export=out,
            allow_unsigned=True,
            can_channel=uuid.uuid4().hex,
            udp_port=0,
            frames=3,
            boxes_out=tmp_path / "boxes.jsonl",
            can_log=log,
            emulate=EmulateConfig(seed=0),
        )
    )
    assert report.error is None, report.error
    assert report.stats.dropped == 0 and report.summary["model"]["frames_refused"] == {}
    assert report.summary["config"]["tx"] == list(tx)
    pushed = can_logs.pushed(log, "TX_EN_MASK")
    echoed = set(can_logs.reported_while_running(log, "TX_ACTIVE_MASK"))
    assert pushed == [manifest.channels.tx_mask] and echoed == {manifest.channels.tx_mask}
    source = SimulatedSource(load_profile("mini"), seed=0)  # the emulator's scenes, only tx
    sess = session((out / "model.onnx").read_bytes())
    lines = read_boxes(tmp_path / "boxes.jsonl")
    assert len(lines) == report.stats.delivered >= 3
    for line in lines:
        iq = unpack_frame(source.frame(line["frame"], rx, tx), load_profile("mini"), len(rx))
        wire = np.ascontiguousarray(iq.transpose(0, 2, 1, 3))  # (C, R, N, 2) the graph's input
        want = sess.run(None, {"radar_adc": wire})[0]
        np.testing.assert_allclose(np.asarray(line["boxes"]).reshape(-1, 8), want, atol=2e-5)
