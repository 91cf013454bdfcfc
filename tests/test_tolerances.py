"""The bound helper itself: it holds for the float32 chain, and it catches what it must.

A bound that every implementation passes proves nothing unless a wrong implementation fails it:
here a wrong window, one receiver's phase off by 2 degrees and a 0.5 dB gain error in the map
each break the bound on the cells that carry the targets, while the float32 chain keeps well
inside it.
"""

from __future__ import annotations

import numpy as np
import pytest
from point_targets import point_targets
from tolerances import U32, Bound, assert_within, gamma, ra_reference

from deeperradar.hwconfig import load_profile
from deeperradar.hwconfig.adc import quantize, to_complex
from deeperradar.hwconfig.physics import simulate_adc
from deeperradar.hwconfig.profile import Profile
from deeperradar.runtime.dsp import log_compress, range_azimuth

RX = (1, 2, 6, 9, 10, 13, 15)
pytestmark = pytest.mark.numeric


def _adc(p: Profile, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    k = 6
    scat = point_targets(p, rng, k)
    iq = quantize(simulate_adc(p, scat, rx=list(RX), noise_std=3.0, rng=rng), p)
    return to_complex(iq)


def test_gamma_is_the_textbook_bound() -> None:
    assert gamma(1) == pytest.approx(U32 / (1 - U32))
    assert gamma(1000) == pytest.approx(1000 * U32, rel=1e-4)
    with pytest.raises(ValueError, match="too long"):
        gamma(2**24)


def test_the_float32_chain_keeps_inside_its_bound() -> None:
    p = load_profile("mini")
    adc = _adc(p)
    exact = ra_reference(p, adc, rx=RX)
    ours = range_azimuth(adc, p, rx=list(RX))
    ratio = assert_within(ours, exact.ra, Bound(exact.delta, "RA chain"), "numpy", exact.ra.max())
    assert 0.0 < ratio < 0.1  # float32 does round, and far inside the worst case


@pytest.mark.parametrize("defect", ["window", "phase", "gain"])
def test_a_wrong_chain_breaks_the_bound(defect: str) -> None:
    p = load_profile("mini")
    adc = _adc(p, seed=1)
    exact = ra_reference(p, adc, rx=RX)
    bound, tight = exact.log_pair(0.0), exact.content(0.0)
    good = log_compress(range_azimuth(adc, p, rx=list(RX)), p, 0.0)
    assert_within(good, exact.log_exact(0.0), bound, "good chain", 1.0, tight)
    if defect == "window":
        bad = range_azimuth(adc, p, rx=list(RX), window="hamming")
    elif defect == "phase":
        off = adc.copy()
        off[:, :, 3] *= np.exp(1j * np.deg2rad(2.0))  # one receiver, 2 degrees
        bad = range_azimuth(off, p, rx=list(RX))
    else:
        bad = range_azimuth(adc, p, rx=list(RX)) * np.float32(10 ** (0.5 / 20))
    with pytest.raises(AssertionError, match="exceed the bound"):
        assert_within(log_compress(bad, p, 0.0), exact.log_exact(0.0), bound, defect, 1.0, tight)


def test_a_vacuous_bound_is_refused() -> None:
    x = np.zeros(100)
    with pytest.raises(AssertionError, match="vacuous"):
        assert_within(x, x, Bound(np.full(100, 0.5), "too wide"), "wide", 1.0)
    with pytest.raises(AssertionError, match="not finite"):
        assert_within(x, x, Bound(np.full(100, np.inf), "infinite"), "inf", 1.0)
