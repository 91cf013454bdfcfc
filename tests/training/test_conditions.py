"""Named conditions: clear is the simulator as it was, each other condition changes the sensors
it should (and only those), and its physics gives the published or formula values."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from deeperradar.hwconfig import load_profile
from deeperradar.hwconfig.errors import ConfigError
from deeperradar.training.choices import CONDITIONS as CONDITION_CHOICES
from deeperradar.training.config import DataConfig, TrainConfig
from deeperradar.training.data import SceneConfig, SyntheticDataset
from deeperradar.training.data.conditions import (
    CLEAR,
    CONDITIONS,
    Condition,
    Fog,
    Rain,
    condition,
    rain_optical_extinction_per_m,
)
from deeperradar.training.data.rain_radar import (
    mie_efficiencies,
    mie_rain,
    p838_coefficients,
    rain_volume_points,
    rayleigh_reflectivity,
    specific_attenuation_db_per_km,
    two_way_amplitude,
)
from deeperradar.training.frames import cache_key, fingerprint
from deeperradar.training.selection import frames_for

MINI = load_profile("mini")
# Mini test frames 0-2 (seed 0, default scenes) as the simulator made them on main at 6e028b2,
# before conditions existed: the boxes, and the ADC, image and LiDAR grid summarised at fixed
# cells (what a changed draw order or a stray effect would move by whole counts), and the frame
# cache's description of the small config below. Values, not digests: the ADC is float64 physics
# rounded to int16 counts, and a CPU whose sin/exp kernels round differently, or BLAS summing
# in another order on another thread count, may move a count by one.
ADC_CELLS = [(0, 0, 0), (3, 17, 2), (10, 40, 5), (20, 100, 9), (31, 63, 12), (63, 127, 15)]
BEFORE_CONDITIONS = json.loads((Path(__file__).with_name("clear_frames_6e028b2.json")).read_text())

# The cache key hashes that description and frame 0's content fingerprint; the fingerprint
# moves with such a count (2 of frame 0's ADC cells differ between 1 and 2 BLAS threads), so
# what is pinned is the description's own digest (the key without the fingerprint).
BEFORE_DESCRIPTION_KEY = "e009fc9776c23f3f"


def description_key(meta: dict[str, object]) -> str:
    """The digest of a frame set's description without its content fingerprint."""
    skip = ("key", "n_frames", "fingerprint")
    return cache_key({k: v for k, v in meta.items() if k not in skip})


def _frame(name: str, index: int = 0) -> object:
    cfg = SceneConfig(condition=condition(name))
    return SyntheticDataset(MINI, "test", seed=0, size=index + 1, config=cfg)[index]


def test_the_cli_choices_are_the_registry() -> None:
    assert CONDITION_CHOICES == tuple(CONDITIONS)
    assert {"clear", "fog", "rain", "night", "urban_clutter"} <= set(CONDITIONS)
    assert CONDITIONS["clear"].is_clear and not any(
        c.is_clear for n, c in CONDITIONS.items() if n != "clear"
    )


def test_clear_draws_the_frames_made_before_conditions() -> None:
    ds = SyntheticDataset(MINI, "test", seed=0, size=3, config=SceneConfig(condition=CLEAR))
    for i, want in enumerate(BEFORE_CONDITIONS):
        s = ds[i]
        adc = np.asarray(s.adc)
        np.testing.assert_allclose(np.asarray(s.boxes, np.float64), want["boxes"], atol=2e-6)
        assert list(adc.shape) == want["adc_shape"]
        # int16 counts: one count either way where a CPU rounds the float physics differently
        got = [[float(adc[c].real), float(adc[c].imag)] for c in ADC_CELLS]
        np.testing.assert_allclose(got, want["adc_at"], atol=1.0, rtol=0.0)
        power = float(np.sum(np.abs(adc.astype(np.complex128)) ** 2))
        assert power == pytest.approx(want["adc_power"], rel=1e-4)
        assert float(np.abs(adc).max()) == pytest.approx(want["adc_max"], abs=1.5)
        img = np.asarray(s.image, np.float64)
        assert float(img.mean()) == pytest.approx(want["image_mean"], abs=0.01)
        lid = np.asarray(s.lidar_grid, np.float64)
        assert float(lid.sum()) == pytest.approx(want["lidar_sum"], rel=1e-5)
    assert fingerprint(ds[0]) != fingerprint(_frame("rain"))  # a condition does move them


def test_clear_keeps_the_cache_key_and_the_run_json() -> None:
    cfg = TrainConfig(data=DataConfig(n_train=2, n_test=2), batch_size=2)
    meta = frames_for(cfg, MINI, "test", None).meta
    assert description_key(meta) == BEFORE_DESCRIPTION_KEY
    assert meta["key"] == cache_key({k: v for k, v in meta.items() if k not in ("key", "n_frames")})
    assert '"condition"' not in cfg.to_json()  # the JSON (and resume check) of before
    assert TrainConfig.from_json(cfg.to_json()) == cfg


def test_another_condition_has_another_cache_key_and_keeps_its_name() -> None:
    base = TrainConfig(data=DataConfig(n_train=2, n_test=2), batch_size=2)
    keys = {}
    for name in ("fog", "night"):
        cfg = base.with_(data=DataConfig(n_train=2, n_test=2, condition=name))
        frames = frames_for(cfg, MINI, "test", None)
        keys[name] = description_key(frames.meta)
        assert frames.meta["data"]["condition"] == name and name in frames.meta["condition"]
        assert TrainConfig.from_json(cfg.to_json()).data.condition == name
    assert len({BEFORE_DESCRIPTION_KEY, *keys.values()}) == 3


def test_unknown_condition_and_recordings_are_refused() -> None:
    with pytest.raises(ConfigError, match="unknown condition 'snow'; known: clear, fog"):
        condition("snow")
    with pytest.raises(ConfigError, match="unknown condition"):
        DataConfig(condition="snow")
    with pytest.raises(ConfigError, match="needs the simulator"):
        DataConfig(source="radial", radial_root="r", radial_labels="l", condition="rain")
    with pytest.raises(ConfigError):
        Fog(visibility_m=5.0)
    with pytest.raises(ConfigError):
        Rain(rate_mm_h=0.0)


@pytest.mark.parametrize(
    ("name", "radar", "camera", "lidar"),
    [
        ("fog", False, True, True),
        ("rain", True, True, True),
        ("night", False, True, False),
    ],
)
def test_each_condition_changes_its_sensors_only(
    name: str, radar: bool, camera: bool, lidar: bool
) -> None:
    clear, other = _frame("clear"), _frame(name)
    np.testing.assert_array_equal(other.boxes, clear.boxes)  # the same scene
    assert (not np.array_equal(other.adc, clear.adc)) == radar
    assert (not np.array_equal(other.image, clear.image)) == camera
    assert (not np.array_equal(other.lidar_points, clear.lidar_points)) == lidar


def test_the_urban_case_is_a_denser_street() -> None:
    ds = SyntheticDataset(
        MINI, "test", seed=0, size=6, config=SceneConfig(condition=condition("urban_clutter"))
    )
    clear = SyntheticDataset(MINI, "test", seed=0, size=6)
    statics = [len(ds.scene(i).statics) for i in range(6)]
    assert sum(statics) > sum(len(clear.scene(i).statics) for i in range(6))
    assert all(n > 0 for n in statics)


def test_p838_at_77_ghz_is_the_formula() -> None:
    # Independent evaluation of P.838-3's fit at 77 GHz, horizontal (Tables 1 and 3).
    x = math.log10(77.0)
    kh = [(-5.33980, -0.10008, 1.13098), (-0.35351, 1.26970, 0.45400),
          (-0.23789, 0.86036, 0.15354), (-0.94158, 0.64552, 0.16817)]  # fmt: skip
    ah = [(-0.14318, 1.82442, -0.55187), (0.29591, 0.77564, 0.19822),
          (0.32177, 0.63773, 0.13164), (-5.37610, -0.96230, 1.47828),
          (16.1721, -3.29980, 3.43990)]  # fmt: skip
    log_k = sum(a * math.exp(-(((x - b) / c) ** 2)) for a, b, c in kh) - 0.18961 * x + 0.71147
    alpha = sum(a * math.exp(-(((x - b) / c) ** 2)) for a, b, c in ah) + 0.67849 * x - 1.95537
    k, a = p838_coefficients(77.0)
    assert k == pytest.approx(10**log_k, rel=1e-12) and a == pytest.approx(alpha, rel=1e-12)
    assert specific_attenuation_db_per_km(77.0, 25.0) == pytest.approx(k * 25.0**a, rel=1e-12)


def test_rain_attenuates_both_ways() -> None:
    rain, lam = Rain(25.0), MINI.wavelength_m
    f_ghz = 299_792_458.0 / lam / 1e9
    gamma = specific_attenuation_db_per_km(f_ghz, 25.0)
    amp = two_way_amplitude(np.array([0.0, 100.0]), lam, rain)
    assert amp[0] == 1.0
    assert 20 * math.log10(amp[1]) == pytest.approx(-2 * gamma * 0.1, rel=1e-12)


def test_mie_goes_to_rayleigh_for_small_drops_and_under_it_at_77_ghz() -> None:
    m = complex(1.5, 0.01)
    q_ext, q_back = mie_efficiencies(0.01, m)
    k_sq = abs((m * m - 1) / (m * m + 2)) ** 2
    assert q_back == pytest.approx(4 * 0.01**4 * k_sq, rel=1e-3)  # Rayleigh backscatter
    lam = MINI.wavelength_m
    eta, att = mie_rain(lam, 25.0)
    assert 0.01 < eta / rayleigh_reflectivity(lam, 25.0) < 0.5  # big drops: Mie under Rayleigh
    # Mie extinction of Marshall-Palmer rain lands near P.838 (within 50 %)
    assert att == pytest.approx(specific_attenuation_db_per_km(77.0, 25.0), rel=0.5)


def test_rain_volume_clutter_falls_as_r_squared_per_cell() -> None:
    rng = np.random.default_rng(0)
    pos, rcs = rain_volume_points(rng, Rain(25.0), MINI.wavelength_m, 100.0, 1.0, 0.3, 200_000)
    r = np.linalg.norm(pos, axis=1)
    power = rcs / r**4
    near = power[(r > 10) & (r < 20)].sum()
    far = power[(r > 40) & (r < 80)].sum()
    # volume ~ R^2 dR, echo ~ R^-4: a shell holds (1/R1 - 1/R2); 1 400 drops in the near one
    # leave a 0.12 dB standard error of the ratio
    expected = 10 * math.log10((1 / 40 - 1 / 80) / (1 / 10 - 1 / 20))
    assert 10 * math.log10(far / near) == pytest.approx(expected, abs=0.4)


def test_fog_and_rain_reach_the_optics_through_visibility() -> None:
    fog = Condition("f", fog=Fog(80.0)).weather(CLEAR.weather(SceneConfig().weather))
    assert fog.visibility_m == pytest.approx(80.0, rel=1e-9)
    rain = Condition("r", rain=Rain(25.0)).weather(SceneConfig().weather)
    assert rain.optical_extinction_per_m == pytest.approx(
        rain_optical_extinction_per_m(25.0), rel=1e-9
    )
    # Carbonneau: 1.076 R^0.67 dB/km
    assert rain_optical_extinction_per_m(25.0) * 1e3 * 10 * math.log10(math.e) == pytest.approx(
        1.076 * 25.0**0.67, rel=1e-12
    )


def test_rescore_spec_names_a_condition_other_than_clear() -> None:
    from deeperradar.training.eval.rescore import DumpDataset, dataset_spec

    clear = dataset_spec(TrainConfig(data=DataConfig(n_train=2), batch_size=2), "test")
    assert clear is not None and "condition" not in clear.to_json()  # the spec of before
    fog = dataset_spec(
        TrainConfig(data=DataConfig(n_train=2, condition="fog"), batch_size=2), "test"
    )
    assert fog is not None and fog.to_json()["condition"] == "fog"
    assert DumpDataset(**fog.to_json()) == fog
