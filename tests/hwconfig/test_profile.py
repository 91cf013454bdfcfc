"""Profiles: loading, every derived quantity against a hand calculation, validation, hash."""

from __future__ import annotations

import dataclasses
import math
import tomllib
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from deeperradar.hwconfig import ConfigError, load_profile, shipped_profiles
from deeperradar.hwconfig.profile import PROFILE_DIR, Profile, profile_from_dict

C = 299_792_458.0


def raw(name: str) -> dict[str, Any]:
    return tomllib.loads((PROFILE_DIR / f"{name}.toml").read_text())


def test_shipped_profiles_load_by_name_and_by_path(tmp_path: Path) -> None:
    assert shipped_profiles() == ["mini", "radial"]
    by_name = load_profile("radial")
    by_path = load_profile(PROFILE_DIR / "radial.toml")
    assert by_name == by_path
    copy = tmp_path / "mine.toml"
    copy.write_text((PROFILE_DIR / "mini.toml").read_text())
    assert load_profile(str(copy)) == load_profile("mini")


def test_radial_derived_quantities_by_hand() -> None:
    p = load_profile("radial")
    assert (p.n_tx, p.n_rx, p.n_virtual, p.n_range) == (12, 16, 192, 512)
    dr = 103.0 / 512  # 0.201171875 m
    assert p.range_bin_m == pytest.approx(dr)
    bw = C / (2 * dr)  # 745.1 MHz
    assert p.bandwidth_hz == pytest.approx(bw)
    assert p.ramp_time_s == pytest.approx(512 / 16e6)  # 32 us
    assert p.slope_hz_per_s == pytest.approx(bw / 32e-6)
    assert p.start_freq_hz == pytest.approx(77e9 - bw / 2)
    lam = C / 77e9
    assert p.wavelength_m == pytest.approx(lam)
    assert p.design_wavelength_m == pytest.approx(C / 76.8e9)
    dv = lam / (2 * 256 * 64e-6)  # 0.1188 m/s
    assert p.velocity_bin_mps == pytest.approx(dv)
    assert p.slot_velocity_mps == pytest.approx(dv * 16 / 2)
    assert p.max_velocity_mps == pytest.approx(dv * 256 / 2)
    assert p.frame_period_s == pytest.approx(0.2)
    assert p.slot_width == 16
    np.testing.assert_array_equal(p.tx_offsets, [0, *range(80, 256, 16)])
    assert p.empty_slots == (1, 2, 3, 4)
    assert p.profile_id == 1


def test_mini_derived_quantities_by_hand() -> None:
    p = load_profile("mini")
    assert (p.n_sample, p.n_chirp, p.n_angle, p.slot_width) == (128, 64, 64, 4)
    dr = 103.0 / 128
    assert p.range_bin_m == pytest.approx(dr)
    assert p.bandwidth_hz == pytest.approx(C / (2 * dr))
    assert p.ramp_time_s == pytest.approx(128 / 4e6)
    assert p.velocity_bin_mps == pytest.approx(C / 77e9 / (2 * 64 * 64e-6))
    np.testing.assert_array_equal(p.tx_offsets, [0, *range(20, 64, 4)])
    assert p.frame_period_s == pytest.approx(0.1)
    assert p.profile_id == 2


@pytest.mark.parametrize("name", ["radial", "mini"])
def test_grids(name: str) -> None:
    p = load_profile(name)
    assert p.angles.shape == (p.n_angle,)
    assert np.all(np.diff(p.angles) > 0)
    assert p.angles[0] == pytest.approx(-math.radians(32.0))
    assert p.angles[-1] == pytest.approx(math.radians(32.0))
    np.testing.assert_allclose(
        np.diff(np.sin(p.angles)), 2 * math.sin(math.radians(32)) / (p.n_angle - 1)
    )
    np.testing.assert_allclose(p.range_bins, np.arange(p.n_range) * p.range_bin_m)


@pytest.mark.parametrize(
    ("section", "field", "value"),
    [
        ("chirp", "n_chirp", 100),  # not a multiple of 16 slots
        ("chirp", "carrier_hz", -77e9),
        ("chirp", "chirp_period_s", 1e-6),  # shorter than the sampling window
        ("chirp", "frame_rate_hz", 1000.0),  # chirps do not fit the frame
        ("grid", "window", "kaiser"),
        ("grid", "fov_deg", 95.0),
        ("ddm", "tx_slots", [0, 5, 5, 7, 8, 9, 10, 11, 12, 13, 14, 15]),
        ("ddm", "tx_slots", [1, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15]),
        ("array", "rx_bit", [0] * 16),
        ("array", "tx_el", [0, 0]),
        ("adc", "full_scale", 40000),
    ],
)
def test_validation_names_the_bad_field(section: str, field: str, value: object) -> None:
    d = raw("mini")
    d[section][field] = value
    with pytest.raises(ConfigError, match=field):
        profile_from_dict(d)


def test_structure_errors() -> None:
    d = raw("mini")
    del d["chirp"]["n_sample"]
    with pytest.raises(ConfigError, match="n_sample"):
        profile_from_dict(d)
    d = raw("mini")
    d["chirp"]["n_samples"] = 3
    with pytest.raises(ConfigError, match="n_samples"):
        profile_from_dict(d)
    d = raw("mini")
    d["array"]["rx_az"] = [1.5] * 16
    with pytest.raises(ConfigError, match="rx_az"):
        profile_from_dict(d)
    with pytest.raises(ConfigError, match="unknown profile"):
        load_profile("nonesuch")
    with pytest.raises(ConfigError, match="profile_id"):
        dataclasses.replace(load_profile("mini"), profile_id=300)


def test_profile_is_frozen() -> None:
    p = load_profile("mini")
    with pytest.raises(dataclasses.FrozenInstanceError):
        p.n_chirp = 32  # type: ignore[misc]


def test_hash_is_stable_and_ignores_the_description() -> None:
    # Pinned: manifests carry this hash; a change here means the radar changed.
    assert load_profile("radial").hash == "9f21137c68057a7d"
    assert load_profile("mini").hash == "efb87ff1e26b04c6"
    p = load_profile("mini")
    assert dataclasses.replace(p, description="other words").hash == p.hash
    assert dataclasses.replace(p, n_angle=65).hash != p.hash
    assert isinstance(p, Profile) and p.to_dict()["n_chirp"] == 64


def test_a_profile_handed_down_is_used_as_it_is() -> None:
    from deeperradar.hwconfig.profile import profile_for

    mini = load_profile("mini")
    assert profile_for("mini", mini) is mini  # not loaded again
    assert profile_for(PROFILE_DIR / "mini.toml", mini) is mini
    assert profile_for("mini") == mini  # nothing handed down: loaded here
    with pytest.raises(ConfigError, match="names profile 'radial', but the profile handed"):
        profile_for("radial", mini)
