"""The torch front-end against the numpy reference runtime.dsp (DESIGN 3.3), within the float32
bound of the chain on each frame (tests/tolerances.py)."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from point_targets import point_targets
from tolerances import Bound, assert_within, ra_reference, rd_reference

from deeperradar.hwconfig import load_profile
from deeperradar.hwconfig.errors import ConfigError, FrameError
from deeperradar.hwconfig.physics import Scatterers, simulate_adc
from deeperradar.hwconfig.profile import Profile
from deeperradar.runtime.dsp import range_azimuth, range_azimuth_masked
from deeperradar.runtime.dsp import range_doppler as np_range_doppler
from deeperradar.training.frontend import FrontendConfig, RadarFrontend, log_compress
from deeperradar.training.mimo import MimoConfig, MimoDesign

pytestmark = pytest.mark.numeric  # float32 parity: CI reruns it with the ISA forced down


def _frame(profile_name: str, seed: int = 0) -> tuple[object, np.ndarray]:
    p = load_profile(profile_name)
    rng = np.random.default_rng(seed)
    k = 5
    scat = point_targets(p, rng, k)
    return p, simulate_adc(p, scat, noise_std=3.0, rng=rng)


def _close(
    a: np.ndarray, b: np.ndarray, p: Profile, adc: np.ndarray, rx: list[int] | None, **kw: object
) -> None:
    # both chains round in float32: the bound of the chain on this frame (tests/tolerances.py)
    exact = ra_reference(p, adc, rx=None if rx is None else tuple(rx), **kw)
    scale = float(exact.ra.max())
    assert_within(a, b, exact.linear_pair(), "torch twin vs numpy", scale, exact.content(0.0))


MINI_SUBSETS = [None, [0, 4, 8, 12], [1, 2, 3, 5, 7, 11, 13, 14, 15]]


@pytest.mark.parametrize("method", ["gap", "full"])
@pytest.mark.parametrize("rx", MINI_SUBSETS)
def test_mini_matches_numpy_for_rx_subsets(method: str, rx: list[int] | None) -> None:
    p, adc = _frame("mini")
    fe = RadarFrontend(p, FrontendConfig(method=method))
    mask = torch.ones(p.n_rx)
    if rx is not None:
        mask = torch.zeros(p.n_rx)
        mask[rx] = 1.0
    with torch.no_grad():
        ours = fe(torch.from_numpy(adc), mask).numpy()  # (A, N)
    sub = adc if rx is None else np.ascontiguousarray(adc[:, :, rx])
    ref = range_azimuth(sub, p, rx=rx, method=method)
    assert ours.shape == ref.shape == (p.n_angle, p.n_range)
    _close(ours, ref, p, sub, rx, method=method)


def test_radial_matches_numpy_gap() -> None:
    p, adc = _frame("radial", seed=1)
    fe = RadarFrontend(p)
    rx = [0, 2, 5, 9, 12, 15]
    mask = torch.zeros(p.n_rx)
    mask[rx] = 1.0
    with torch.no_grad():
        ours = fe(torch.from_numpy(adc), mask).numpy()
    sub = np.ascontiguousarray(adc[:, :, rx])
    _close(ours, range_azimuth(sub, p, rx=rx), p, sub, rx)


def test_radial_matches_numpy_full() -> None:
    p, adc = _frame("radial", seed=2)
    fe = RadarFrontend(p, FrontendConfig(method="full"))
    with torch.no_grad():
        ours = fe(torch.from_numpy(adc)).numpy()
    _close(ours, range_azimuth(adc, p, method="full"), p, adc, None, method="full")


@pytest.mark.parametrize("method", ["gap", "full"])
def test_soft_mask_matches_numpy_masked(method: str) -> None:
    p, adc = _frame("mini", seed=3)
    m = np.random.default_rng(0).uniform(0.05, 1.0, p.n_rx).astype(np.float32)
    fe = RadarFrontend(p, FrontendConfig(method=method))
    with torch.no_grad():
        ours = fe(torch.from_numpy(adc), torch.from_numpy(m)).numpy()
    _close(
        ours, range_azimuth_masked(adc, p, m, method=method), p, adc, None, weights=m, method=method
    )


def test_range_doppler_matches_numpy() -> None:
    p, adc = _frame("mini", seed=4)
    fe = RadarFrontend(p)
    with torch.no_grad():
        ours = fe.range_doppler(torch.from_numpy(adc)[None])[0].numpy()  # (C, N, R)
    ref = np_range_doppler(adc, p)  # the same (Doppler, range, Rx) layout
    exact, d_rd = rd_reference(p, adc.astype(np.complex128), tuple(range(p.n_rx)))
    scale = float(np.abs(exact).max())
    bound = Bound(np.broadcast_to(2.0 * d_rd, exact.shape), "2 x the float32 RD bound")
    tight = np.abs(exact) >= scale * 10 ** (-30 / 20)
    assert_within(ours.real, ref.real, bound, "RD (re)", scale, tight)
    assert_within(ours.imag, ref.imag, bound, "RD (im)", scale, tight)


def test_point_target_peaks_in_its_bin_for_every_n_rx() -> None:
    p = load_profile("mini")
    ia, ir = 41, 57
    scat = Scatterers(
        np.array([p.range_bins[ir]]), np.array([p.angles[ia]]), np.array([2.0]), np.array([50.0])
    )
    adc = torch.from_numpy(simulate_adc(p, scat))
    fe = RadarFrontend(p)
    for n in (2, 3, 5, 9, 16):
        mask = torch.zeros(p.n_rx)
        mask[np.linspace(0, p.n_rx - 1, n).astype(int)] = 1.0
        with torch.no_grad():
            ra = fe(adc, mask)
        assert np.unravel_index(int(ra.argmax()), ra.shape) == (ia, ir)


def test_gradient_reaches_the_design_module_through_the_mask() -> None:
    p, adc = _frame("mini", seed=5)
    fe = RadarFrontend(p)
    design = MimoDesign(p.rx_az, MimoConfig(mode="budget", n_active=6.5))
    with torch.no_grad():
        rd = fe.range_doppler(torch.from_numpy(adc)[None].expand(2, -1, -1, -1))
    m = design.sample(2)  # (2, R)
    ra = fe.ra_from_rd(rd, m)  # (2, A, N)
    loss = log_compress(ra, 0.0, 140.0).mean()
    loss.backward()
    assert design.log_alpha.grad is not None and float(design.log_alpha.grad.abs().sum()) > 0
    assert design.w_logit.grad is not None and float(design.w_logit.grad.abs()) > 0
    # and a plain mask tensor gets a finite, non-zero gradient
    mask = torch.full((1, p.n_rx), 0.5, requires_grad=True)
    fe.ra_from_rd(rd[:1], mask).sum().backward()
    assert mask.grad is not None and torch.isfinite(mask.grad).all()
    assert float(mask.grad.abs().sum()) > 0


def test_input_validation() -> None:
    p = load_profile("mini")
    fe = RadarFrontend(p)
    with pytest.raises(FrameError):
        fe(torch.zeros(p.n_chirp, p.n_sample, 3, dtype=torch.complex64))
    with pytest.raises(ConfigError):
        fe(torch.zeros(p.n_chirp, p.n_sample, p.n_rx, dtype=torch.complex64), torch.ones(3))
    with pytest.raises(ConfigError):
        FrontendConfig(method="nope")
