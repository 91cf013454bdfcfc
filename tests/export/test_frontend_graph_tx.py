"""The ONNX front-end with a Tx subset against ``range_azimuth(..., tx=)`` (float32 tolerance).

The ADC is simulated with only the enabled Tx transmitting, as the radar does under
``TX_EN_MASK``; the graph must decode it with the gap those Tx leave free, the slots they
keep and the Tx x Rx steering, normalised by D / (n_T n_R).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import onnxruntime as ort
import pytest
import torch
from point_targets import point_targets
from tolerances import assert_within, ra_reference

from deeperradar.export.frontend_graph import RadarFrontendGraph
from deeperradar.hwconfig import load_profile
from deeperradar.hwconfig.adc import pack_frame, quantize, to_complex
from deeperradar.hwconfig.errors import ConfigError
from deeperradar.hwconfig.physics import simulate_adc
from deeperradar.hwconfig.profile import Profile
from deeperradar.runtime.dsp import log_compress, range_azimuth

pytestmark = pytest.mark.numeric  # float32 parity: CI reruns it with the ISA forced down

RX = (1, 2, 6, 9, 10, 13, 15)
FLOOR_DB = 0.0
# Tx0 on or off, a single Tx, elevated Tx 1..2, and all twelve
TX_SUBSETS = [(0,), (3, 10), (1, 2, 5, 8, 11), (4, 5, 6, 7, 8, 9), (0, 3, 7), tuple(range(12))]


def _frame(p: Profile, tx: tuple[int, ...], seed: int) -> np.ndarray:
    """Quantised int16 I/Q (C, N, len(RX), 2) of a few point targets, only ``tx`` on."""
    rng = np.random.default_rng(seed)
    k = 5
    scat = point_targets(p, rng, k)
    adc = simulate_adc(p, scat, rx=list(RX), tx=list(tx), noise_std=3.0, rng=rng)
    return quantize(adc, p)


def _wire(p: Profile, iq: np.ndarray) -> np.ndarray:
    return np.frombuffer(pack_frame(iq), dtype="<i2").reshape(p.n_chirp, -1, p.n_sample, 2)


def _reference(p: Profile, iq: np.ndarray, tx: tuple[int, ...]) -> np.ndarray:
    return log_compress(range_azimuth(to_complex(iq), p, rx=list(RX), tx=list(tx)), p, FLOOR_DB)


def _assert_bounded(p: Profile, ours: np.ndarray, iq: np.ndarray, tx: tuple[int, ...]) -> None:
    """The graph's map within the float32 bound of the chain on this frame (tests/tolerances.py)."""
    exact = ra_reference(p, to_complex(iq), rx=RX, tx=tx)
    bound, tight = exact.log_pair(FLOOR_DB), exact.content(FLOOR_DB)
    assert_within(ours, _reference(p, iq, tx), bound, f"graph vs numpy, Tx {tx}", 1.0, tight)


@pytest.mark.parametrize("tx", TX_SUBSETS, ids=lambda t: "tx" + "-".join(map(str, t)))
def test_graph_equals_the_numpy_chain_for_a_tx_subset(tx: tuple[int, ...]) -> None:
    p = load_profile("mini")
    iq = _frame(p, tx, seed=len(tx))
    module = RadarFrontendGraph(p, RX, FLOOR_DB, tx=tx).eval()
    assert module.steering.shape == (len(tx) * 2 * len(RX), 2 * p.n_angle)
    with torch.no_grad():
        ours = module(torch.from_numpy(_wire(p, iq).copy())).numpy()
    _assert_bounded(p, ours[0], iq, tx)


def test_all_tx_given_explicitly_is_the_default_graph() -> None:
    p = load_profile("mini")
    iq = _frame(p, tuple(range(12)), seed=3)
    wire = torch.from_numpy(_wire(p, iq).copy())
    with torch.no_grad():
        default = RadarFrontendGraph(p, RX, FLOOR_DB).eval()(wire).numpy()
        listed = RadarFrontendGraph(p, RX, FLOOR_DB, tx=tuple(range(12))).eval()(wire).numpy()
    np.testing.assert_array_equal(default, listed)


def test_the_subset_graph_is_not_the_all_tx_graph() -> None:
    """Decoding a Tx0-off frame with the all-Tx graph gives another map: the Tx set matters."""
    p = load_profile("mini")
    tx = (2, 6, 9)
    iq = _frame(p, tx, seed=4)
    wire = torch.from_numpy(_wire(p, iq).copy())
    with torch.no_grad():
        right = RadarFrontendGraph(p, RX, FLOOR_DB, tx=tx).eval()(wire).numpy()
        wrong = RadarFrontendGraph(p, RX, FLOOR_DB).eval()(wire).numpy()
    assert np.abs(right - wrong).max() > 0.05


def test_onnx_runtime_runs_a_subset_without_tx0(tmp_path: Path) -> None:
    p = load_profile("mini")
    tx = (1, 2, 5, 8, 11)
    iq = _frame(p, tx, seed=8)
    wire = _wire(p, iq)
    prog = torch.onnx.export(
        RadarFrontendGraph(p, RX, FLOOR_DB, tx=tx).eval(),
        (torch.from_numpy(wire.copy()),),
        input_names=["radar_adc"],
        output_names=["ra"],
        opset_version=18,
        dynamo=True,
    )
    prog.save(str(tmp_path / "fe.onnx"))
    sess = ort.InferenceSession(str(tmp_path / "fe.onnx"), providers=["CPUExecutionProvider"])
    (ours,) = sess.run(None, {"radar_adc": wire})
    _assert_bounded(p, ours[0], iq, tx)


def test_a_repeating_tx_set_is_refused() -> None:
    p = load_profile("mini")
    with pytest.raises(ConfigError, match="repeats every 8"):
        RadarFrontendGraph(p, RX, FLOOR_DB, tx=(0, 4))  # slots 0 and 8
