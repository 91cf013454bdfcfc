"""The model runner: export directories opened and checked, frames fed zero-copy to a real
ONNX Runtime session (fixture graphs from ``export_fixture``, not the product's model)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from export_fixture import IMAGE_SHAPE, TOP_K, expected_boxes, write_fixture_export

from deeperradar.hwconfig import load_profile
from deeperradar.hwconfig.emu.adc_sources import SimulatedSource
from deeperradar.hwconfig.errors import ConfigError, ExportError, FrameError
from deeperradar.hwconfig.udp_packets import FRAME_HEADER_NBYTES, FrameHeader, indices_to_mask
from deeperradar.runtime.bundle_trust import TrustPolicy
from deeperradar.runtime.manifest import CHANNELS_FILE, MANIFEST_FILE
from deeperradar.runtime.reassembly import AssembledFrame
from deeperradar.runtime.runner import ModelRunner, SessionConfig, open_export

MINI = load_profile("mini")
UNSIGNED = TrustPolicy(allow_unsigned=True)  # fixture exports are not signed
RADIAL = load_profile("radial")
RX = (1, 4, 9)


def frame(counter: int, rx: tuple[int, ...] = RX) -> AssembledFrame:
    adc = SimulatedSource(MINI, seed=1).frame(counter, rx, tuple(range(12)))
    h = FrameHeader(counter, indices_to_mask(rx), 0xFFF, len(adc), MINI.profile_id, 1000)
    return AssembledFrame(h, bytearray(FRAME_HEADER_NBYTES) + bytearray(adc), 0, 0, 0, 1)


def wire_view(f: AssembledFrame) -> np.ndarray:
    """The frame's ADC in the wire layout (chirp, rx, sample, I/Q), computed independently."""
    raw = bytes(f.record[FRAME_HEADER_NBYTES:])
    return np.frombuffer(raw, "<i2").reshape(MINI.n_chirp, len(f.rx), MINI.n_sample, 2)


def test_radar_stack_known_answer(tmp_path: Path) -> None:
    write_fixture_export(tmp_path, MINI, RX)
    runner = ModelRunner(open_export(tmp_path, MINI, trust=UNSIGNED))
    f = frame(3)
    boxes = runner.run(f)
    assert boxes.shape == (TOP_K, 8) and boxes.dtype == np.float32
    want = expected_boxes(wire_view(f))
    np.testing.assert_allclose(boxes, want, rtol=1e-5, atol=1e-5)
    # The radar sum really depends on the frame (else the check above proves little).
    assert abs(runner.run(frame(4))[0, 0] - boxes[0, 0]) > 1e-4
    assert runner.warmup_s > 0


def test_radar_input_is_a_view_of_the_frame_buffer(tmp_path: Path) -> None:
    write_fixture_export(tmp_path, MINI, RX)
    runner = ModelRunner(open_export(tmp_path, MINI, trust=UNSIGNED))
    f = frame(0)
    feed = runner.radar_feed(f)
    assert feed.shape == (MINI.n_chirp, len(RX), MINI.n_sample, 2)
    assert np.shares_memory(feed, np.frombuffer(f.record, np.uint8))
    assert feed.flags.c_contiguous


def test_fusion_stack_takes_the_sidecar(tmp_path: Path) -> None:
    write_fixture_export(tmp_path, MINI, RX, stack="R+C+L")
    runner = ModelRunner(open_export(tmp_path, MINI, trust=UNSIGNED))
    rng = np.random.default_rng(0)
    image = rng.integers(0, 256, IMAGE_SHAPE, dtype=np.uint8)
    lidar = rng.random((4, MINI.n_angle, MINI.n_range), dtype=np.float32)
    f = frame(2)
    boxes = runner.run(f, {"image": image, "lidar_grid": lidar})
    np.testing.assert_allclose(
        boxes, expected_boxes(wire_view(f), image, lidar), rtol=1e-5, atol=1e-5
    )
    with pytest.raises(FrameError, match="the stack needs 'lidar_grid'"):
        runner.run(f, {"image": image})
    with pytest.raises(FrameError, match="'image' must be uint8"):
        runner.run(f, {"image": image[:-1], "lidar_grid": lidar})


def test_frame_with_the_wrong_rx_refused(tmp_path: Path) -> None:
    write_fixture_export(tmp_path, MINI, RX)
    runner = ModelRunner(open_export(tmp_path, MINI, trust=UNSIGNED))
    with pytest.raises(
        FrameError, match=r"carries Rx \[1, 4\], the model was exported for Rx \[1, 4, 9\]"
    ):
        runner.run(frame(0, rx=(1, 4)))
    with pytest.raises(FrameError, match="exported for Rx"):
        runner.run(frame(0, rx=(1, 4, 10)))


def test_tampered_onnx_refused(tmp_path: Path) -> None:
    write_fixture_export(tmp_path, MINI, RX)
    model = tmp_path / "model.onnx"
    raw = bytearray(model.read_bytes())
    raw[-1] ^= 1
    model.write_bytes(bytes(raw))
    with pytest.raises(ExportError, match="changed or replaced after export"):
        open_export(tmp_path, MINI, trust=UNSIGNED)


def test_export_for_another_profile_refused(tmp_path: Path) -> None:
    write_fixture_export(tmp_path, MINI, RX)
    with pytest.raises(ExportError, match="export is for profile 'mini', the radar runs 'radial'"):
        open_export(tmp_path, RADIAL, trust=UNSIGNED)


def test_channels_file_must_match_the_manifest(tmp_path: Path) -> None:
    write_fixture_export(tmp_path, MINI, RX)
    other = write_fixture_export(tmp_path / "other", MINI, (1, 4, 10))
    (tmp_path / CHANNELS_FILE).write_text(other.channels.to_json())
    with pytest.raises(ExportError, match="is not the manifest's channel configuration"):
        open_export(tmp_path, MINI, trust=UNSIGNED)


def test_missing_files_refused(tmp_path: Path) -> None:
    with pytest.raises(ExportError, match="does not exist"):
        open_export(tmp_path / "nope", MINI, trust=UNSIGNED)
    write_fixture_export(tmp_path, MINI, RX)
    (tmp_path / "model.onnx").unlink()
    with pytest.raises(ExportError, match="cannot read the export's model"):
        open_export(tmp_path, MINI, trust=UNSIGNED)
    (tmp_path / MANIFEST_FILE).write_text("{}")
    with pytest.raises(ExportError, match="missing keys"):
        open_export(tmp_path, MINI, trust=UNSIGNED)


def test_graph_that_disagrees_with_its_manifest_refused(tmp_path: Path) -> None:
    write_fixture_export(tmp_path, MINI, RX)
    # A graph for 4 Rx under a manifest that (with a matching hash) says 3.
    write_fixture_export(tmp_path / "four", MINI, (1, 4, 9, 12))
    model = (tmp_path / "four" / "model.onnx").read_bytes()
    (tmp_path / "model.onnx").write_bytes(model)
    manifest = json.loads((tmp_path / MANIFEST_FILE).read_text())
    manifest["onnx"]["sha256"] = json.loads((tmp_path / "four" / MANIFEST_FILE).read_text())[
        "onnx"
    ]["sha256"]
    (tmp_path / MANIFEST_FILE).write_text(json.dumps(manifest))
    with pytest.raises(ExportError, match="signature differs from the manifest"):
        ModelRunner(open_export(tmp_path, MINI, trust=UNSIGNED))


def test_session_config_checked_and_applied() -> None:
    with pytest.raises(ConfigError, match="intra_op_threads"):
        SessionConfig(intra_op_threads=0)
    opts = SessionConfig(intra_op_threads=2).session_options()
    assert (opts.intra_op_num_threads, opts.inter_op_num_threads) == (2, 1)
    assert opts.get_session_config_entry("session.intra_op.allow_spinning") == "0"
