"""Known answers of the radar physics added to the scenes: two-ray ground bounce, the
element pattern, dominant scattering centres and their fluctuation."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from deeperradar.hwconfig import load_profile
from deeperradar.hwconfig.errors import ConfigError
from deeperradar.training.data.propagation import ground_bounce
from deeperradar.training.data.radar_scene import (
    RadarSceneConfig,
    _Part,
    _to_scatterers,
    car_points,
)
from deeperradar.training.data.scenes import Scene

MINI = load_profile("mini")


def _scene(boxes: np.ndarray, height: float = 0.75) -> Scene:
    return Scene(
        boxes=boxes,
        velocity=np.zeros((len(boxes), 2)),
        ego_speed_mps=0.0,
        road_right_y=-5.0,
        road_left_y=5.0,
        lane_width_m=3.5,
        lane_origin_y=-5.0,
        sensor_height_m=height,
    )


def test_ground_bounce_peaks_and_nulls_where_the_path_difference_says() -> None:
    lam, rho, h_r, h_t = 0.004, 0.6, 0.75, 0.5
    scene = _scene(np.zeros((0, 7)), h_r)
    # Path difference sqrt(R^2 + (h_t + h_r)^2) - sqrt(R^2 + (h_t - h_r)^2) ~ 2 h_r h_t / R.
    r_half = 2 * h_r * h_t / (lam / 2)  # lambda/2 more: the reflected wave (phase pi) adds
    r_full = 2 * h_r * h_t / lam  # a whole wavelength: it cancels
    pts = np.array([[r_half, 0.0, h_t - h_r], [r_full, 0.0, h_t - h_r]])
    f = ground_bounce(scene, pts, lam, rho)
    assert np.abs(f) == pytest.approx([(1 + rho) ** 2, (1 - rho) ** 2], rel=2e-3)
    np.testing.assert_array_equal(ground_bounce(scene, pts, lam, 0.0), [1.0, 1.0])


def test_element_pattern_scales_amplitude_with_cos_q_of_azimuth() -> None:
    az = np.radians([0.0, 20.0, 30.0])
    pos = 40.0 * np.stack([np.cos(az), np.sin(az), np.zeros(3)], axis=1)
    part = _Part(pos, np.ones(3, dtype=np.complex128), np.zeros(3))
    flat = _to_scatterers(MINI, [part], RadarSceneConfig(element_pattern_q=0.0))
    shaped = _to_scatterers(MINI, [part], RadarSceneConfig(element_pattern_q=2.0))
    ratio = np.abs(shaped.amplitude) / np.abs(flat.amplitude)
    np.testing.assert_allclose(ratio, np.cos(az) ** 2, rtol=1e-9)


def test_dominant_centres_hold_their_share_and_fluctuate_more() -> None:
    boxes = np.array([[30.0, 2.0, 0.0, 1.8, 4.5, 1.5, 0.3]])
    scene = _scene(boxes)
    dom = RadarSceneConfig(car_rcs_spread_db=0.0)
    diffuse = replace(dom, scatter_model="diffuse")
    totals: dict[str, list[float]] = {"dominant": [], "diffuse": []}
    peak_share = []
    for seed in range(400):
        for name, cfg in (("dominant", dom), ("diffuse", diffuse)):
            _, rcs, owner = car_points(scene, np.random.default_rng(seed), cfg)
            assert np.all(owner == 0)
            totals[name].append(float(rcs.sum()))
            if name == "dominant":
                peak_share.append(float(np.sort(rcs)[-3:].sum() / rcs.sum()))
    # The three brightest points hold most of a car's return (the diffuse ~ 20 % share).
    assert np.median(peak_share) > 0.7
    cv = {k: np.std(v) / np.mean(v) for k, v in totals.items()}
    assert cv["dominant"] > 1.3 * cv["diffuse"]
    # Mean RCS is the car's: the share and the unit-mean fluctuations keep it.
    assert np.mean(totals["dominant"]) == pytest.approx(np.mean(totals["diffuse"]), rel=0.15)


def test_physics_knobs_are_checked() -> None:
    with pytest.raises(ConfigError):
        RadarSceneConfig(ground_reflection=1.5)
    with pytest.raises(ConfigError):
        RadarSceneConfig(n_dominant=(0, 2))
    with pytest.raises(ConfigError):
        RadarSceneConfig(scatter_model="specular")
    with pytest.raises(ConfigError):
        RadarSceneConfig(element_pattern_q=-1.0)
