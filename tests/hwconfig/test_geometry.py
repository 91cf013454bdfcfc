"""Geometry: the TI cascade virtual array, steering matrices, chip bit mapping."""

from __future__ import annotations

import numpy as np
import pytest

from deeperradar.hwconfig import ConfigError, load_profile
from deeperradar.hwconfig.geometry import (
    azimuth_line_array,
    rx_chip_bits,
    rx_positions_m,
    steering_matrix,
    tx_chip_bits,
    tx_positions_m,
    validate_rx,
    virtual_index,
    virtual_positions_m,
)
from deeperradar.hwconfig.profile import Profile


@pytest.fixture(scope="module")
def p() -> Profile:
    return load_profile("mini")


def test_positions_in_metres(p: Profile) -> None:
    half = 299_792_458.0 / 76.8e9 / 2
    assert tx_positions_m(p)[3, 0] == pytest.approx(32 * half)
    assert tx_positions_m(p)[0, 1] == pytest.approx(6 * half)
    assert rx_positions_m(p)[4, 0] == pytest.approx(50 * half)
    assert np.all(rx_positions_m(p)[:, 1] == 0)


def test_86_element_virtual_line_array(p: Profile) -> None:
    line = azimuth_line_array(p)
    assert len(line) == 86
    np.testing.assert_array_equal(line, np.arange(86))  # filled, lambda/2 spaced


def test_virtual_positions_are_tx_major(p: Profile) -> None:
    v = virtual_positions_m(p)
    assert v.shape == (192, 2)
    t, r = 4, 9
    np.testing.assert_allclose(
        v[virtual_index(p, t, r)], tx_positions_m(p)[t] + rx_positions_m(p)[r]
    )


def test_steering_columns_match_the_geometry_formula(p: Profile) -> None:
    s = steering_matrix(p)
    assert s.shape == (p.n_angle, 192) and s.dtype == np.complex64
    half = p.design_wavelength_m / 2
    for t, r in [(0, 0), (3, 4), (11, 15), (7, 12)]:
        pv = (p.tx_az[t] + p.rx_az[r]) * half
        expected = np.exp(-2j * np.pi * pv * np.sin(p.angles) / p.wavelength_m)
        np.testing.assert_allclose(s[:, t * 16 + r], expected, atol=2e-6)


def test_steering_on_a_custom_grid(p: Profile) -> None:
    s = steering_matrix(p, angles=np.array([0.0, 0.25]))
    assert s.shape == (2, 192)
    np.testing.assert_allclose(s[0], 1.0)


def test_subset_columns_are_columns_of_the_full_matrix(p: Profile) -> None:
    full = steering_matrix(p)
    rx = [1, 6, 12, 15]
    sub = steering_matrix(p, rx=rx)
    assert sub.shape == (p.n_angle, 12 * len(rx))
    cols = [t * 16 + r for t in range(12) for r in rx]
    np.testing.assert_array_equal(sub, full[:, cols])


def test_chip_bit_mapping(p: Profile) -> None:
    assert rx_chip_bits(p, [0, 5, 10, 15]) == [0b0001, 0b0010, 0b0100, 0b1000]
    assert rx_chip_bits(p, list(range(16))) == [0xF] * 4
    assert rx_chip_bits(p, [4, 5]) == [0, 0b11, 0, 0]
    assert tx_chip_bits(p, list(range(12))) == [0b111] * 4
    assert tx_chip_bits(p, [0, 11]) == [0b001, 0, 0, 0b100]
    with pytest.raises(ConfigError):
        tx_chip_bits(p, [12])


def test_validate_rx(p: Profile) -> None:
    assert validate_rx(p, None) == list(range(16))
    assert validate_rx(p, np.array([2, 7])) == [2, 7]
    for bad, what in [([], "empty"), ([16], "0..15"), ([3, 3], "distinct"), ([5, 1], "ascending")]:
        with pytest.raises(ConfigError, match=what):
            validate_rx(p, bad)
