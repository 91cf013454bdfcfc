"""Known answers for the chain with a Tx subset: the radar transmits only the enabled Tx."""

from __future__ import annotations

import numpy as np
import pytest

from deeperradar.hwconfig import load_profile
from deeperradar.hwconfig.ddm_code import empty_slots
from deeperradar.hwconfig.errors import ConfigError
from deeperradar.hwconfig.geometry import steering_matrix, virtual_positions_m
from deeperradar.hwconfig.physics import Scatterers, simulate_adc
from deeperradar.hwconfig.profile import Profile
from deeperradar.runtime.dsp import (
    doppler_power,
    gap_tx0_bins,
    range_azimuth,
    range_azimuth_masked,
    range_doppler,
)

pytestmark = pytest.mark.numeric  # float32 parity: CI reruns it with the ISA forced down

# Tx subsets: Tx0 kept or not, azimuth-only or with the elevated Tx 0..2, 1..11 of them
TX_SUBSETS = [[0], [3, 10], [0, 3, 7], [4, 5, 6, 7], [1, 2, 5, 8, 11], list(range(12))]
RX = [0, 2, 5, 7, 9, 12, 15]


@pytest.fixture(scope="module")
def mini() -> Profile:
    return load_profile("mini")


def target(p: Profile, range_bin: float, theta: float, dop_bin: float) -> Scatterers:
    return Scatterers(
        range_m=np.array([range_bin * p.range_bin_m]),
        azimuth_rad=np.array([theta]),
        velocity_mps=np.array([dop_bin * p.velocity_bin_mps]),
        amplitude=np.array([100.0]),
    )


def test_virtual_positions_of_a_subset_match_the_geometry_tables(mini: Profile) -> None:
    half_wave = 299_792_458.0 / 76.8e9 / 2  # the tables are in half-wavelengths at 76.8 GHz
    tx_az = [11, 10, 9, 32, 28, 24, 20, 16, 12, 8, 4, 0]  # DESIGN 3.1
    rx_az = [11, 12, 13, 14, 50, 51, 52, 53, 46, 47, 48, 49, 0, 1, 2, 3]
    tx_el = [6, 4, 1, 0, 0, 0, 0, 0, 0, 0, 0, 0]
    tx, rx = [1, 4, 10], [0, 5, 13]
    got = virtual_positions_m(mini, rx=rx, tx=tx)
    want = [[(tx_az[t] + rx_az[r]) * half_wave, tx_el[t] * half_wave] for t in tx for r in rx]
    np.testing.assert_allclose(got, want, rtol=1e-12)
    assert steering_matrix(mini, rx=rx, tx=tx).shape == (mini.n_angle, 9)


@pytest.mark.parametrize("tx", TX_SUBSETS, ids=lambda t: f"tx{len(t)}")
def test_point_target_through_a_tx_subset_peaks_at_its_range_and_azimuth(
    mini: Profile, tx: list[int]
) -> None:
    theta, r_bin = np.deg2rad(12.0), 40
    # Doppler bin 37: Tx0's copy in slot 9, so the gap test must find it in a far slot
    adc = simulate_adc(mini, target(mini, r_bin, theta, 37.0), rx=RX, tx=tx)
    ra = range_azimuth(adc, mini, rx=RX, tx=tx)
    a, r = np.unravel_index(np.argmax(ra), ra.shape)
    assert r == r_bin
    assert a == int(np.argmin(np.abs(mini.angles - theta)))


def test_gap_test_finds_tx0_when_tx0_is_off(mini: Profile) -> None:
    tx = [2, 6, 9]  # slots 6, 10, 13
    adc = simulate_adc(mini, target(mini, 30, 0.1, 37.0), rx=RX, tx=tx)
    rd = range_doppler(adc, mini, rx=RX)
    bins = gap_tx0_bins(doppler_power(rd), mini, empty_slots(mini, tx))
    assert bins[30, 37 % mini.slot_width] == 37
    # the profile's own gap (slots 1..4 after Tx0) is fooled: slots 0..4 all hold noise now
    # for several candidates, so it cannot be used for this Tx set
    fooled = gap_tx0_bins(doppler_power(rd), mini)
    assert fooled[30, 37 % mini.slot_width] != 37


def test_a_repeating_tx_set_leaves_two_candidates_equal(mini: Profile) -> None:
    tx = [0, 4]  # slots 0 and 8: the pattern repeats every 8 slots
    adc = simulate_adc(mini, target(mini, 30, 0.1, 5.0), rx=RX, tx=tx)
    power = doppler_power(range_doppler(adc, mini, rx=RX))[:, 30]  # (n_chirp,)
    w, n_s = mini.slot_width, mini.n_slots
    gap = [sum(power[((s + e) % n_s) * w + 1] for e in empty_slots(mini, tx)) for s in range(n_s)]
    assert gap[1] == pytest.approx(gap[9], rel=1e-5)  # Tx0 in slot 1 or 9: indistinguishable
    assert gap[1] < 1e-3 * max(gap)
    with pytest.raises(ConfigError, match="repeats every 8"):
        range_azimuth(adc, mini, rx=RX, tx=tx)


@pytest.mark.parametrize("tx", TX_SUBSETS[1:5], ids=lambda t: f"tx{len(t)}")
def test_deployed_subset_equals_the_training_mask_on_all_tx_data(
    mini: Profile, tx: list[int]
) -> None:
    """The radar transmitting only ``tx`` gives the map the training twin computes for the
    0/1 Tx mask on data where every Tx transmitted (one target: the gap choices agree)."""
    scene = target(mini, 50, -0.2, 21.0)
    deployed = range_azimuth(simulate_adc(mini, scene, rx=RX, tx=tx), mini, rx=RX, tx=tx)
    m_rx = np.zeros(mini.n_rx)
    m_rx[RX] = 1.0
    m_tx = np.zeros(mini.n_tx)
    m_tx[tx] = 1.0
    trained = range_azimuth_masked(simulate_adc(mini, scene), mini, m_rx, tx_mask=m_tx)
    np.testing.assert_allclose(deployed, trained, rtol=2e-4, atol=1e-3 * deployed.max())


def test_peak_stays_on_one_scale_for_every_subset(mini: Profile) -> None:
    scene = target(mini, 50, 0.0, 21.0)
    peaks = [
        range_azimuth(simulate_adc(mini, scene, rx=RX, tx=tx), mini, rx=RX, tx=tx).max()
        for tx in TX_SUBSETS
    ]
    np.testing.assert_allclose(peaks, peaks[-1], rtol=0.05)


def test_soft_tx_mask_is_checked(mini: Profile) -> None:
    adc = simulate_adc(mini, target(mini, 50, 0.0, 21.0))
    with pytest.raises(ConfigError, match=r"tx_mask must have shape \(12,\)"):
        range_azimuth_masked(adc, mini, np.ones(16), tx_mask=np.ones(11))
    with pytest.raises(ConfigError, match="all zero"):
        range_azimuth_masked(adc, mini, np.ones(16), tx_mask=np.zeros(12))
