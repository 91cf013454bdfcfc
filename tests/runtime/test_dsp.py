"""Known-answer tests of the numpy reference DSP chain (runtime.dsp)."""

from __future__ import annotations

import numpy as np
import pytest

from deeperradar.hwconfig import load_profile
from deeperradar.hwconfig.errors import ConfigError, FrameError
from deeperradar.hwconfig.geometry import steering_matrix
from deeperradar.hwconfig.physics import Scatterers, simulate_adc
from deeperradar.hwconfig.profile import Profile
from deeperradar.runtime.dsp import (
    beamform,
    ddm_decode,
    doppler_power,
    fft_window,
    gap_tx0_bins,
    log_compress,
    range_azimuth,
    range_azimuth_masked,
    range_doppler,
    set_fft_workers,
)

pytestmark = pytest.mark.numeric  # float32 parity: CI reruns it with the ISA forced down

# Rx subsets spread over the array (chips 0..3), so even 3 Rx keep a wide aperture.
SUBSETS: dict[int, list[int] | None] = {
    3: [0, 6, 13],
    7: [0, 2, 5, 7, 9, 12, 15],
    16: None,
}


@pytest.fixture(scope="module")
def mini() -> Profile:
    return load_profile("mini")


@pytest.fixture(scope="module")
def radial() -> Profile:
    return load_profile("radial")


def target(
    p: Profile, range_bin: float, theta: float, dop_bin: float, amp: float = 100.0
) -> Scatterers:
    """One point target at a range bin, azimuth (rad) and Doppler bin (Tx0)."""
    return Scatterers(
        range_m=np.array([range_bin * p.range_bin_m]),
        azimuth_rad=np.array([theta]),
        velocity_mps=np.array([dop_bin * p.velocity_bin_mps]),
        amplitude=np.array([amp]),
    )


def nearest_angle(p: Profile, theta: float) -> int:
    return int(np.argmin(np.abs(p.angles - theta)))


@pytest.mark.parametrize("n_r", [3, 7, 16])
@pytest.mark.parametrize("name", ["mini", "radial"])
def test_point_target_peaks_at_its_range_and_angle(name: str, n_r: int) -> None:
    p = load_profile(name)
    rx = SUBSETS[n_r]
    theta = np.deg2rad(11.3)  # off the grid
    rbin = 0.31 * p.n_range + 0.4  # off the grid
    sc = target(p, rbin, theta, dop_bin=-3.3)
    adc = simulate_adc(p, sc, rx=rx, noise_std=1.0, rng=np.random.default_rng(1))
    ra = range_azimuth(adc, p, rx=rx)
    assert ra.shape == (p.n_angle, p.n_range) and ra.dtype == np.float32
    a, i = np.unravel_index(int(np.argmax(ra)), ra.shape)
    assert abs(int(i) - rbin) <= 1.0
    assert abs(int(a) - nearest_angle(p, theta)) <= 1


def test_negative_azimuth_is_to_the_right(mini: Profile) -> None:
    theta = mini.angles[10]  # on the grid, right of boresight
    adc = simulate_adc(mini, target(mini, 30, theta, 2))
    ra = range_azimuth(adc, mini)
    assert np.unravel_index(int(np.argmax(ra)), ra.shape) == (10, 30)


def test_peak_scale_is_the_same_for_every_n_r(mini: Profile) -> None:
    """On-grid, noise-free target: the normalisation D / sum(m) makes the peaks equal."""
    sc = target(mini, 20, mini.angles[40], 5)
    peaks = []
    for rx in SUBSETS.values():
        ra = range_azimuth(simulate_adc(mini, sc, rx=rx), mini, rx=rx)
        peaks.append(ra[40, 20])
    np.testing.assert_allclose(peaks, peaks[-1], rtol=1e-4)


def test_ddm_separates_the_twelve_tx(mini: Profile) -> None:
    """Each Tx lands on (f_D + o_t) mod n_chirp at the tone amplitude; empty slots stay dark."""
    f_d, rbin, amp = 7, 25, 50.0
    adc = simulate_adc(mini, target(mini, rbin, 0.0, f_d, amp), rx=[3])
    spec = np.abs(range_doppler(adc, mini, rx=[3])[:, rbin, 0])  # (n_chirp,)
    expected = (f_d + mini.tx_offsets) % mini.n_chirp
    # Tx at broadside add in phase on one Rx; each Tx alone is a unit-gain tone.
    np.testing.assert_allclose(spec[expected], amp, rtol=1e-3)
    w = mini.slot_width
    empty = [((f_d // w + e) % mini.n_slots) * w + f_d % w for e in mini.empty_slots]
    assert np.all(spec[empty] < 1e-3 * amp)
    for t in (0, 4, 11):  # one Tx at a time
        one = simulate_adc(mini, target(mini, rbin, 0.3, f_d, amp), rx=[3], tx=[t])
        s1 = np.abs(range_doppler(one, mini, rx=[3])[:, rbin, 0])
        assert int(np.argmax(s1)) == expected[t]


def test_decoded_snapshot_beamforms_to_full_coherent_gain(mini: Profile) -> None:
    """At the true Tx0 bin, S x at the true angle equals amplitude * D."""
    a_idx, rbin, f_d, amp = 20, 33, 9, 10.0
    adc = simulate_adc(mini, target(mini, rbin, mini.angles[a_idx], f_d, amp))
    rd = range_doppler(adc, mini)
    bins = gap_tx0_bins(doppler_power(rd), mini)
    x = ddm_decode(rd, mini.tx_offsets, bins)  # (n_range, W, T, R)
    y = beamform(x, steering_matrix(mini))  # (n_range, W, A)
    q = f_d % mini.slot_width
    assert abs(y[rbin, q, a_idx]) == pytest.approx(amp * mini.n_virtual, rel=1e-3)
    assert int(np.argmax(np.abs(y[rbin, q]))) == a_idx


@pytest.mark.parametrize("f_d", [0, 3, 4, 17, 30, 63, -1, -6])
def test_gap_method_picks_the_true_tx0_bin(mini: Profile, f_d: int) -> None:
    rbin = 40
    adc = simulate_adc(mini, target(mini, rbin, 0.2, f_d), rx=[0, 5, 9])
    bins = gap_tx0_bins(doppler_power(range_doppler(adc, mini, rx=[0, 5, 9])), mini)
    assert bins.shape == (mini.n_range, mini.slot_width)
    assert bins[rbin, f_d % mini.slot_width] == f_d % mini.n_chirp


def test_gap_method_decodes_both_sides_of_a_slot_edge(mini: Profile) -> None:
    """A Doppler of 3.5 bins spills over bins 3 (slot 0) and 4 (slot 1): both are Tx0 bins."""
    rbin, w = 12, mini.slot_width
    adc = simulate_adc(mini, target(mini, rbin, -0.1, w - 0.5))
    bins = gap_tx0_bins(doppler_power(range_doppler(adc, mini)), mini)
    assert bins[rbin, w - 1] == w - 1
    assert bins[rbin, 0] == w


def test_full_and_gap_peak_at_the_same_bin(mini: Profile) -> None:
    adc = simulate_adc(
        mini, target(mini, 50, np.deg2rad(-7.0), 6), noise_std=1.0, rng=np.random.default_rng(2)
    )
    ra_gap = range_azimuth(adc, mini, method="gap")
    ra_full = range_azimuth(adc, mini, method="full")
    assert np.argmax(ra_gap) == np.argmax(ra_full)
    # the gap map is the sharper one (peak-to-mean)
    assert ra_gap.max() / ra_gap.mean() > ra_full.max() / ra_full.mean()


@pytest.mark.parametrize("method", ["gap", "full"])
def test_rx_subset_equals_masking_the_full_array(mini: Profile, method: str) -> None:
    rx = [1, 4, 9, 14]
    sc = target(mini, 44, np.deg2rad(5.0), -2)
    adc = simulate_adc(mini, sc, noise_std=2.0, rng=np.random.default_rng(3))
    sub = range_azimuth(adc[:, :, rx], mini, rx=rx, method=method)
    mask = np.zeros(mini.n_rx)
    mask[rx] = 1.0
    masked = range_azimuth_masked(adc, mini, mask, method=method)
    np.testing.assert_allclose(sub, masked, rtol=1e-5, atol=1e-6 * float(sub.max()))


def test_documented_normalisation(mini: Profile) -> None:
    """RA = (n_rx / n_R) * mean_c |S_sub x| for a subset; a uniform soft mask is a no-op."""
    rx = [2, 8, 13]
    adc = simulate_adc(mini, target(mini, 10, 0.1, 1), noise_std=1.0, rng=np.random.default_rng(4))
    rd = range_doppler(adc[:, :, rx], mini, rx=rx)
    x = ddm_decode(rd, mini.tx_offsets, gap_tx0_bins(doppler_power(rd), mini))
    raw = np.abs(beamform(x, steering_matrix(mini, rx=rx))).mean(axis=1).T  # (A, n_range)
    ra = range_azimuth(adc[:, :, rx], mini, rx=rx)
    np.testing.assert_allclose(ra, raw * mini.n_rx / len(rx), rtol=1e-5)
    full = range_azimuth(adc, mini)
    half = range_azimuth_masked(adc, mini, np.full(mini.n_rx, 0.5))
    np.testing.assert_allclose(half, full, rtol=1e-5, atol=1e-6 * float(full.max()))


@pytest.mark.parametrize("window", ["hann", "hamming", "rect"])
def test_range_doppler_is_the_windowed_2d_dft_after_dc_removal(mini: Profile, window: str) -> None:
    """Known answer, written out plainly: DC removal per (chirp, Rx), both windows, both DFTs."""
    rng = np.random.default_rng(5)
    shape = (mini.n_chirp, mini.n_sample, 2)
    adc = (rng.standard_normal(shape) + 1j * rng.standard_normal(shape)).astype(np.complex64)
    adc += np.complex64(3 - 2j) + np.linspace(0, 1, mini.n_chirp)[:, None, None]  # drifting DC
    x = adc.astype(np.complex128)
    x = x - x.mean(axis=1, keepdims=True)
    x = x * fft_window(window, mini.n_chirp)[:, None, None]
    x = x * fft_window(window, mini.n_sample)[None, :, None]
    ref = np.fft.fft(np.fft.fft(x, axis=1), axis=0)  # (Doppler, range, Rx)
    got = range_doppler(adc, mini, rx=[0, 1], window=window)
    assert got.shape == (mini.n_chirp, mini.n_range, 2) and got.dtype == np.complex64
    np.testing.assert_allclose(got, ref, rtol=0, atol=2e-5 * float(np.abs(ref).max()))


def test_fft_threads_change_no_number(mini: Profile) -> None:
    adc = simulate_adc(mini, target(mini, 21, 0.15, 4), noise_std=1.0, rng=np.random.default_rng(6))
    one = range_azimuth(adc, mini)
    set_fft_workers(2)
    try:
        two = range_azimuth(adc, mini)
    finally:
        set_fft_workers(1)
    np.testing.assert_array_equal(one, two)
    with pytest.raises(ConfigError, match="workers"):
        set_fft_workers(0)


def test_windows_and_rect_override(mini: Profile) -> None:
    w = fft_window("hann", 8)
    assert w.dtype == np.float32 and w.sum() == pytest.approx(1.0)
    assert w[0] == 0.0 and w[4] == pytest.approx(w.max())  # periodic Hann
    adc = simulate_adc(mini, target(mini, 30, mini.angles[32], 3))
    ra = range_azimuth(adc, mini, window="rect")
    assert np.unravel_index(int(np.argmax(ra)), ra.shape) == (32, 30)


def test_log_compress_fixed_scale(mini: Profile) -> None:
    top = float(mini.full_scale * mini.n_virtual)
    ra = np.array([[0.0, 1e-2, 1.0, top, 10 * top]], dtype=np.float32)
    out = log_compress(ra, mini, floor_db=-40.0)
    assert out.dtype == np.float32
    np.testing.assert_allclose(out[0, [0, 1, 3, 4]], [0.0, 0.0, 1.0, 1.0], atol=1e-6)
    assert 0.0 < out[0, 2] < 1.0
    with pytest.raises(ConfigError):
        log_compress(ra, mini, floor_db=500.0)


def test_bad_inputs_are_rejected_with_what_was_expected(mini: Profile) -> None:
    good = np.zeros((mini.n_chirp, mini.n_sample, 3), np.complex64)
    with pytest.raises(FrameError, match=r"\(64, 128, 3\)"):
        range_azimuth(good[:, :10], mini, rx=[0, 1, 2])
    with pytest.raises(FrameError, match="complex64"):
        range_azimuth(good.astype(np.complex128), mini, rx=[0, 1, 2])
    with pytest.raises(FrameError, match="with 4 Rx"):
        range_azimuth(good, mini, rx=[0, 1, 2, 3])
    with pytest.raises(FrameError, match="numpy array"):
        range_azimuth(good.tolist(), mini, rx=[0, 1, 2])  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match="ascending"):
        range_azimuth(good, mini, rx=[2, 1, 0])
    with pytest.raises(ConfigError, match="method"):
        range_azimuth(good, mini, rx=[0, 1, 2], method="music")
    with pytest.raises(ConfigError, match="window"):
        range_azimuth(good, mini, rx=[0, 1, 2], window="kaiser")
    full = np.zeros((mini.n_chirp, mini.n_sample, mini.n_rx), np.complex64)
    with pytest.raises(ConfigError, match="shape"):
        range_azimuth_masked(full, mini, np.ones(3))
    with pytest.raises(ConfigError, match=r"\[0, 1\]"):
        range_azimuth_masked(full, mini, np.full(mini.n_rx, 1.5))
    with pytest.raises(ConfigError, match="all zero"):
        range_azimuth_masked(full, mini, np.zeros(mini.n_rx))
    with pytest.raises(FrameError):
        range_azimuth_masked(good, mini, np.ones(mini.n_rx))


def test_gap_method_keeps_the_stronger_of_two_targets_sharing_q(mini: Profile) -> None:
    """Documented limitation: same range bin, same q, different slots -> one Tx0 bin wins."""
    w, rbin = mini.slot_width, 30
    strong, weak = 1, 1 + 8 * w  # q = 1 for both, slots 0 and 8
    sc = Scatterers.concat(
        [target(mini, rbin, 0.1, strong, 100.0), target(mini, rbin, -0.2, weak, 20.0)]
    )
    bins = gap_tx0_bins(doppler_power(range_doppler(simulate_adc(mini, sc), mini)), mini)
    assert bins[rbin, 1] == strong
