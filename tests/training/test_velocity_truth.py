"""Velocity ground truth: a car moving at a known velocity past a moving radar shows, in the
simulated ADC, the Doppler its box's radial velocity says; the dataset carries both that
radial velocity and the 2D velocity over ground (``Sample.velocity``, ``.ground_velocity``)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from deeperradar.hwconfig import load_profile
from deeperradar.hwconfig.physics import simulate_adc
from deeperradar.runtime.dsp import doppler_power, gap_tx0_bins, range_doppler
from deeperradar.training.data import SyntheticDataset
from deeperradar.training.data.radar_scene import RadarSceneConfig, scene_returns
from deeperradar.training.data.scenes import Scene
from deeperradar.training.data.synthetic import box_velocities
from deeperradar.training.data.weather import Weather

MINI = load_profile("mini")


def _one_car(x: float, y: float, yaw: float, speed: float, ego: float) -> Scene:
    box = np.array([[x, y, -0.3, 1.8, 4.5, 1.5, yaw]])
    return Scene(
        boxes=box,
        velocity=speed * np.array([[np.cos(yaw), np.sin(yaw)]]),
        ego_speed_mps=ego,
        road_right_y=-8.0,
        road_left_y=8.0,
        lane_width_m=3.5,
        lane_origin_y=-8.0,
        sensor_height_m=0.75,
    )


def _doppler_of_echo(scene: Scene) -> float:
    """The radial velocity at the Doppler peak of the car's echo (the Tx0 bin the gap test
    finds at the strongest range-Doppler cell), signed over +-n_chirp/2 bins."""
    cfg = replace(RadarSceneConfig.preset("clean"), clutter_level=0.0, ghost_level=0.0)
    cars = scene_returns(scene, MINI, np.random.default_rng(3), cfg, Weather())["cars"]
    rd = range_doppler(simulate_adc(MINI, cars), MINI)  # (C, N, R) noise-free
    power = doppler_power(rd)  # (C, N)
    tx0 = gap_tx0_bins(power, MINI)  # (N, W)
    at_tx0 = np.take_along_axis(power.T, tx0, axis=1)  # (N, W) power at each Tx0 candidate
    i, q = np.unravel_index(int(np.argmax(at_tx0)), at_tx0.shape)
    b = int(tx0[i, q])
    signed = b - MINI.n_chirp if b >= MINI.n_chirp // 2 else b
    return signed * MINI.velocity_bin_mps


@pytest.mark.parametrize(
    ("x", "y", "yaw", "speed", "ego"),
    [
        (30.0, 5.0, 0.3, 8.0, 10.0),  # slower than the ego: closing, v_r < 0
        (40.0, -4.0, 0.0, 14.0, 6.0),  # faster than the ego: receding, v_r > 0
        (25.0, 2.0, np.pi, 5.0, 4.0),  # oncoming
        (35.0, -6.0, 0.0, 0.0, 0.0),  # parked, radar at rest: no Doppler
    ],
)
def test_a_moving_car_shows_the_doppler_of_its_radial_velocity(
    x: float, y: float, yaw: float, speed: float, ego: float
) -> None:
    scene = _one_car(x, y, yaw, speed, ego)
    v_r = float(box_velocities(scene)[0])
    rel = scene.velocity[0] - np.array([ego, 0.0])
    los = np.array([x, y]) / np.linalg.norm([x, y, -0.3])
    assert v_r == pytest.approx(float(los @ rel), abs=1e-12)  # the formula, by hand
    # Bound: half a Doppler bin (the peak's quantisation) plus the spread of the line of
    # sight over the car: its scatterers lie up to half a diagonal off the centre, which
    # turns the relative velocity's cross-range part by that angle.
    half_diag = 0.5 * np.hypot(4.5, 1.8)
    u = los / np.linalg.norm(los)
    v_cross = abs(float(u[0] * rel[1] - u[1] * rel[0]))
    bound = 0.5 * MINI.velocity_bin_mps + v_cross * half_diag / np.hypot(x, y)
    assert abs(_doppler_of_echo(scene) - v_r) <= bound


def test_the_sign_convention_is_receding_positive() -> None:
    """A car 1 m/s faster than the ego straight ahead recedes: +1 m/s, Doppler bin +2.1."""
    scene = _one_car(30.0, 0.0, 0.0, 11.0, 10.0)
    v_r = float(box_velocities(scene)[0])
    assert v_r == pytest.approx(30.0 / np.hypot(30.0, 0.3), abs=1e-12)
    assert _doppler_of_echo(scene) > 0.0


def test_samples_carry_both_velocities_consistently() -> None:
    ds = SyntheticDataset(MINI, "test", seed=0, size=3)
    for i in range(3):
        s, scene = ds[i], ds.scene(i)
        assert s.ground_velocity is not None
        assert s.ground_velocity.shape == (len(s.boxes), 2)
        np.testing.assert_array_equal(s.ground_velocity, scene.velocity.astype(np.float32))
        assert s.ego_speed_mps == scene.ego_speed_mps
        rel = s.ground_velocity.astype(np.float64) - [s.ego_speed_mps, 0.0]
        centre = s.boxes[:, :3].astype(np.float64)
        los = centre[:, :2] / np.linalg.norm(centre, axis=1, keepdims=True)
        # float32 boxes and velocities against the float64 truth: a few float32 ulps of
        # |v| <= 30 m/s
        np.testing.assert_allclose(s.velocity, np.einsum("mi,mi->m", los, rel), atol=3e-5)
