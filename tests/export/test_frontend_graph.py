"""The ONNX radar front-end against runtime.dsp and training.frontend (float32 error bounds).

Every comparison allows what the float32 chain can differ by on any CPU (tests/tolerances.py,
docs/tolerances.md), derived from a float64 reference of the frame.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import onnx
import onnxruntime as ort
import pytest
import torch
from point_targets import point_targets
from tolerances import assert_within, ra_reference

from deeperradar.export.frontend_graph import RadarFrontendGraph
from deeperradar.export.graph_passes import optimise
from deeperradar.hwconfig import load_profile
from deeperradar.hwconfig.adc import pack_frame, quantize, to_complex
from deeperradar.hwconfig.physics import simulate_adc
from deeperradar.hwconfig.profile import Profile
from deeperradar.runtime.dsp import ceiling_db, log_compress, range_azimuth
from deeperradar.training.frontend import RadarFrontend
from deeperradar.training.frontend import log_compress as torch_log_compress

pytestmark = pytest.mark.numeric  # float32 parity: CI reruns it with the ISA forced down

RX = (1, 2, 6, 9, 10, 13, 15)
FLOOR_DB = 0.0


def _frame(p: Profile, seed: int) -> np.ndarray:
    """Quantised int16 I/Q (C, N, 16, 2) of a few point targets."""
    rng = np.random.default_rng(seed)
    k = 6
    scat = point_targets(p, rng, k)
    return quantize(simulate_adc(p, scat, noise_std=3.0, rng=rng), p)


def _wire(p: Profile, iq: np.ndarray) -> np.ndarray:
    return np.frombuffer(pack_frame(iq), dtype="<i2").reshape(p.n_chirp, -1, p.n_sample, 2)


def _export(module: torch.nn.Module, wire: np.ndarray, path: Path) -> ort.InferenceSession:
    prog = torch.onnx.export(
        module,
        (torch.from_numpy(wire.copy()),),
        input_names=["radar_adc"],
        output_names=["ra"],
        opset_version=18,
        dynamo=True,
    )
    model, _ = optimise(prog.model_proto)  # the exporter's exact rewrites: what ships
    onnx.save(model, str(path))
    onnx.checker.check_model(onnx.load(str(path)), full_check=True)
    return ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])


@pytest.fixture(scope="module")
def mini_session(tmp_path_factory: pytest.TempPathFactory) -> ort.InferenceSession:
    p = load_profile("mini")
    wire = _wire(p, _frame(p, 0)[:, :, list(RX)])
    module = RadarFrontendGraph(p, RX, FLOOR_DB).eval()
    return _export(module, wire, tmp_path_factory.mktemp("fe") / "frontend.onnx")


@pytest.mark.parametrize("seed", [1, 2])
def test_onnx_frontend_matches_numpy_and_torch(
    mini_session: ort.InferenceSession, seed: int
) -> None:
    p = load_profile("mini")
    iq = _frame(p, seed)  # all 16 Rx, as the training data has them
    sub = np.ascontiguousarray(iq[:, :, list(RX)])
    (ours,) = mini_session.run(None, {"radar_adc": _wire(p, sub)})
    assert ours.shape == (1, p.n_angle, p.n_range) and ours.dtype == np.float32
    numpy_map = log_compress(range_azimuth(to_complex(sub), p, rx=list(RX)), p, FLOOR_DB)
    exact = ra_reference(p, to_complex(sub), rx=RX)
    bound, tight = exact.log_pair(FLOOR_DB), exact.content(FLOOR_DB)
    assert_within(ours[0], numpy_map, bound, "ONNX vs numpy", 1.0, tight)
    # the training twin sees all 16 Rx and the hard mask
    mask = torch.zeros(1, p.n_rx)
    mask[0, list(RX)] = 1.0
    fe = RadarFrontend(p)
    with torch.no_grad():
        lin = fe(torch.from_numpy(to_complex(iq))[None], mask)
    window = (FLOOR_DB, ceiling_db(p))
    twin = torch_log_compress(lin, *window).numpy()[0]
    assert_within(ours[0], twin, bound, "ONNX vs the torch twin", 1.0, tight)


def test_graph_input_is_the_wire_frame_of_the_active_rx(
    mini_session: ort.InferenceSession,
) -> None:
    p = load_profile("mini")
    (inp,) = mini_session.get_inputs()
    assert inp.name == "radar_adc" and inp.type == "tensor(int16)"
    assert inp.shape == [p.n_chirp, len(RX), p.n_sample, 2]


def test_torch_module_equals_its_onnx_graph(mini_session: ort.InferenceSession) -> None:
    p = load_profile("mini")
    wire = _wire(p, np.ascontiguousarray(_frame(p, 5)[:, :, list(RX)]))
    with torch.no_grad():
        eager = RadarFrontendGraph(p, RX, FLOOR_DB).eval()(torch.from_numpy(wire.copy())).numpy()
    (ours,) = mini_session.run(None, {"radar_adc": wire})
    exact = ra_reference(p, to_complex(_frame(p, 5)[:, :, list(RX)]), rx=RX)
    bound, tight = exact.log_pair(FLOOR_DB), exact.content(FLOOR_DB)
    assert_within(ours[0], eager[0], bound, "ONNX vs eager torch", 1.0, tight)


def test_no_whole_frame_gather_or_dft_op(tmp_path: Path) -> None:
    """The shape of the work: MatMuls for every linear stage, one Gather of whole Rx rows."""
    p = load_profile("mini")
    rx = (0, 5, 11)
    wire = _wire(p, np.ascontiguousarray(_frame(p, 3)[:, :, list(rx)]))
    _export(RadarFrontendGraph(p, rx, FLOOR_DB).eval(), wire, tmp_path / "fe.onnx")
    graph = onnx.shape_inference.infer_shapes(onnx.load(str(tmp_path / "fe.onnx"))).graph
    ops = [n.op_type for n in graph.node]
    assert "DFT" not in ops and "GatherElements" not in ops and "GatherND" not in ops
    assert ops.count("MatMul") >= 5  # two per DFT, the beamformer (and the DC side path)
    shapes = {v.name: [d.dim_value for d in v.type.tensor_type.shape.dim] for v in graph.value_info}
    gathers = [n for n in graph.node if n.op_type == "Gather" and shapes.get(n.input[0])]
    # the DDM gather reads rows of (re/im, Rx): the last axis is 2 * n_R
    assert any(shapes[n.input[0]][-1] == 2 * len(rx) for n in gathers)


@pytest.mark.slow  # a radial frame and export: ~10-25 s on this machine
def test_radial_graph_matches_numpy(tmp_path: Path) -> None:
    """The radial graph (C = 16 x 16, N = 32 x 16 factored DFTs) against the numpy chain."""
    p = load_profile("radial")
    rx = (0, 4, 9, 15)
    sub = np.ascontiguousarray(_frame(p, 4)[:, :, list(rx)])
    wire = _wire(p, sub)
    sess = _export(RadarFrontendGraph(p, rx, FLOOR_DB).eval(), wire, tmp_path / "radial.onnx")
    (ours,) = sess.run(None, {"radar_adc": wire})
    numpy_map = log_compress(range_azimuth(to_complex(sub), p, rx=list(rx)), p, FLOOR_DB)
    exact = ra_reference(p, to_complex(sub), rx=rx)
    bound, tight = exact.log_pair(FLOOR_DB), exact.content(FLOOR_DB)
    assert_within(ours[0], numpy_map, bound, "radial ONNX vs numpy", 1.0, tight)
