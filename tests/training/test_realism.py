"""Radar realism: link budget known answers, presets, channel errors, ghosts, occlusion."""

from __future__ import annotations

import math

import numpy as np
import pytest

from deeperradar.hwconfig import ConfigError, load_profile
from deeperradar.training.data import SceneConfig, SyntheticDataset
from deeperradar.training.data.clutter import ClutterConfig
from deeperradar.training.data.layouts import random_scene
from deeperradar.training.data.link_budget import LinkBudget, processing_gain_db
from deeperradar.training.data.propagation import GhostParams, ghosts, occlusion
from deeperradar.training.data.radar_scene import RadarSceneConfig
from deeperradar.training.data.scenes import LayoutConfig

MINI = load_profile("mini")
RADIAL = load_profile("radial")


def test_link_budget_known_answer() -> None:
    lb = LinkBudget()
    # 12 + 11 + 11 dBm/dBi, lambda = 3.893 mm (-48.19 dB), 10 dBsm, (4 pi)^3 (32.98 dB),
    # R^4 at 10 m (40 dB), 4 dB losses -> -81.17 dBm.
    assert float(lb.received_power_dbm(MINI, 10.0, 10.0)) == pytest.approx(-81.17, abs=0.01)
    # kT at 290 K is -173.98 dBm/Hz; 4 MHz complex sampling (+66.02 dB); NF 12 dB.
    assert lb.noise_power_dbm(MINI) == pytest.approx(-95.95, abs=0.01)
    assert float(lb.snr_db(MINI, 10.0, 10.0)) == pytest.approx(14.78, abs=0.01)
    # radial samples 4x faster: 6.02 dB more noise per sample.
    assert float(lb.snr_db(MINI, 10.0, 10.0) - lb.snr_db(RADIAL, 10.0, 10.0)) == pytest.approx(
        10 * math.log10(4.0), abs=1e-9
    )
    # R^-4: -12.04 dB per range doubling.
    assert float(lb.snr_db(MINI, 20.0, 10.0) - lb.snr_db(MINI, 10.0, 10.0)) == pytest.approx(
        -12.04, abs=0.01
    )
    # 128 x 64 x 192 = 61.97 dB, less 2 x 1.76 dB for the two Hann windows.
    assert processing_gain_db(MINI) == pytest.approx(61.97 - 3.52, abs=0.02)
    with pytest.raises(ConfigError):
        lb.received_power_dbm(MINI, 0.0, 10.0)


def test_noise_follows_the_link_budget_and_sample_rate() -> None:
    cfg = RadarSceneConfig()
    for p in (MINI, RADIAL):
        snr = 20 * math.log10(cfg.reference_amplitude(p) / cfg.noise_std(p))
        assert snr == pytest.approx(float(cfg.link.snr_db(p, 10.0, 10.0)), abs=1e-9)
    assert cfg.noise_std(RADIAL) / cfg.noise_std(MINI) == pytest.approx(2.0)  # sqrt(16/4 MHz)
    clean = RadarSceneConfig.preset("clean")
    assert clean.noise_std(MINI) == pytest.approx(1e-4 * MINI.full_scale)
    # The earlier simulator was about 25 dB too clean.
    assert 20 * math.log10(cfg.noise_std(MINI) / clean.noise_std(MINI)) == pytest.approx(25, abs=1)


def test_presets_by_name() -> None:
    real, clean = SceneConfig.preset("realistic"), SceneConfig.preset("clean")
    assert real == SceneConfig()
    assert clean.radar.clutter.model == "sparse" and not clean.radar.has_array_errors
    assert clean.layout.pole_spacing_m == 0 and clean.layout.parking_probability == 0
    assert SceneConfig.preset("clean", n_cars=(2, 2)).n_cars == (2, 2)
    with pytest.raises(ConfigError, match="preset"):
        SceneConfig.preset("noisy")
    with pytest.raises(ConfigError):
        SceneConfig.preset("clean", n_wheels=4)
    with pytest.raises(ConfigError):
        ClutterConfig(model="fractal")
    with pytest.raises(ConfigError, match="clutter_floor_db"):
        RadarSceneConfig(clutter_floor_db=float("nan"))
    with pytest.raises(ConfigError, match="ghost_model"):
        RadarSceneConfig(ghost_model="spooky")
    with pytest.raises(ConfigError, match="phase_error_deg"):
        RadarSceneConfig(phase_error_deg=-1.0)


def test_one_radar_instance_per_dataset_seed() -> None:
    train = SyntheticDataset(MINI, "train", seed=7, size=2)
    test = SyntheticDataset(MINI, "test", seed=7, size=2)
    other = SyntheticDataset(MINI, "train", seed=8, size=2)
    assert train.array_errors is not None and test.array_errors is not None
    np.testing.assert_array_equal(train.array_errors.rx_gain, test.array_errors.rx_gain)
    assert other.array_errors is not None
    assert not np.allclose(train.array_errors.rx_gain, other.array_errors.rx_gain)
    # About the configured spread: 1 dB and 15 degrees per chain.
    g = np.concatenate([train.array_errors.tx_gain, train.array_errors.rx_gain])
    assert 0.2 < np.std(20 * np.log10(np.abs(g))) < 2.5
    assert 4 < np.degrees(np.std(np.angle(g))) < 30
    assert (
        SyntheticDataset(MINI, "train", size=1, config=SceneConfig.preset("clean")).array_errors
        is None
    )


@pytest.mark.parametrize("kind", ["highway", "varied"])
def test_ghost_amplitudes_follow_path_loss(kind: str) -> None:
    layout = LayoutConfig(n_cars=(0, 0), kind=kind)
    scene = random_scene(np.random.default_rng(0), layout, 0.4, 103.0)
    rail = scene.guardrail_y[1] + float(scene.road_offset(20.0))  # where it passes x = 20 m
    pts = np.array([[20.0, rail - 3.0, 0.0]])
    amp = np.array([1.0 + 0j])
    cfg = RadarSceneConfig()
    params = GhostParams(cfg.ghost_model, cfg.rail_reflection, cfg.ego_rcs_m2)
    (mirror, a_m, _), (double, a_d, _) = ghosts(
        scene, pts, amp, np.zeros((1, 2)), np.array([10.0]), params
    )
    r, r_m = np.linalg.norm(pts[0]), np.linalg.norm(mirror[0])
    assert mirror[0, 1] == pytest.approx(rail + 3.0)
    assert abs(a_m[0]) == pytest.approx(0.5**2 * (r / r_m) ** 2)
    assert np.allclose(double[0], 2 * pts[0])
    assert abs(a_d[0]) == pytest.approx(math.sqrt(10.0 * 5.0) / (4 * math.pi * r**2))
    fixed = GhostParams(model="fixed")
    (_, a_m, _), (_, a_d, _) = ghosts(scene, pts, amp, np.zeros((1, 2)), np.array([10.0]), fixed)
    assert abs(a_m[0]) == pytest.approx(0.3) and abs(a_d[0]) == pytest.approx(0.25)


def test_occlusion_loss_per_shadowing_car() -> None:
    boxes = np.array([[10.0, 0.0, 0.0, 2.0, 4.5, 1.6, 0.0], [20.0, 0.0, 0.0, 2.0, 4.5, 1.6, 0.0]])
    pts = np.array([[30.0, 0.0, 0.0], [15.0, 0.0, 0.0], [30.0, 10.0, 0.0], [18.0, 0.0, 0.0]])
    owner = np.array([-1, -1, -1, 1])
    db = 20 * np.log10(occlusion(pts, owner, boxes, 20.0))
    np.testing.assert_allclose(db, [-40.0, -20.0, 0.0, -20.0], atol=1e-9)


def test_calibrated_steering_undoes_the_channel_errors() -> None:
    from deeperradar.hwconfig.physics import Scatterers, simulate_adc
    from deeperradar.runtime.dsp import range_azimuth

    ds = SyntheticDataset(MINI, "test", seed=3, size=1)
    theta = float(MINI.angles[40])
    target = Scatterers(
        np.array([30 * MINI.range_bin_m]), np.array([theta]), np.array([0.0]), np.array([100.0])
    )
    clean = range_azimuth(simulate_adc(MINI, target), MINI)  # (A, R) the perfect array
    adc = simulate_adc(MINI, target, errors=ds.array_errors)
    ideal = range_azimuth(adc, MINI)  # steering with the drawn geometry only
    calib = range_azimuth(adc, MINI, steering=ds.calibrated_steering())
    np.testing.assert_allclose(calib, clean, rtol=1e-3, atol=1e-3 * clean.max())

    def sidelobe_db(ra: np.ndarray) -> float:
        cut = ra[:, 30]
        far = np.abs(np.arange(len(cut)) - 40) > 3
        return float(20 * np.log10(cut[far].max() / cut.max()))

    # The uncalibrated array loses peak and raises the sidelobes.
    assert ideal[:, 30].max() < calib[:, 30].max()
    assert sidelobe_db(ideal) > sidelobe_db(calib) + 1.0
    with pytest.raises(ConfigError, match="steering"):
        range_azimuth(adc, MINI, steering=np.ones((3, 3), np.complex64))


def test_torch_frontend_takes_the_calibrated_steering() -> None:
    torch = pytest.importorskip("torch")
    from deeperradar.runtime.dsp import range_azimuth
    from deeperradar.training.frontend import RadarFrontend

    ds = SyntheticDataset(MINI, "test", seed=3, size=1, config=SceneConfig(n_cars=(2, 2)))
    adc = ds[0].adc
    s = ds.calibrated_steering()
    ref = range_azimuth(adc, MINI, steering=s)
    out = RadarFrontend(MINI, steering=s)(torch.from_numpy(adc)).numpy()
    np.testing.assert_allclose(out, ref, rtol=2e-3, atol=2e-3 * ref.max())


def test_os_cfar_known_answers() -> None:
    from deeperradar.training.data.realism import CfarConfig, cfar_detect, os_cfar_alpha

    # Exponential noise power: the rank-k statistic of n cells exceeds alpha x itself with
    # probability pfa; alpha grows as pfa shrinks.
    assert os_cfar_alpha(140, 105, 1e-4) > os_cfar_alpha(140, 105, 1e-2) > 0
    rng = np.random.default_rng(0)
    noise = np.abs(rng.standard_normal((128, 512)) + 1j * rng.standard_normal((128, 512)))
    ra = noise.astype(np.float32)  # Rayleigh magnitude: exponential power
    fa = cfar_detect(ra, CfarConfig(pfa=1e-3)).mean()
    assert 0.5e-3 < fa < 1.5e-3  # the design rate, within sampling error (~65 of 65536 cells)
    ra[40, 200] = 12.0  # a 21.6 dB target
    ra[42, 205] = 10.0  # a second one inside the first one's training window
    det = cfar_detect(ra)
    assert det[40, 200] and det[42, 205]


@pytest.mark.slow
def test_detection_falls_with_range_on_realistic_data_only() -> None:
    from deeperradar.training.data.realism import car_metrics, frame_maps

    def rates(preset: str) -> tuple[float, float]:
        cfg = SceneConfig.preset(preset, n_cars=(4, 6), modalities=("radar",))
        ds = SyntheticDataset(MINI, "test", seed=1, size=16, config=cfg)
        rows = [c for i in range(16) for c in car_metrics(frame_maps(ds, i), MINI)]
        near = [c["detected"] for c in rows if c["range_m"] < 40]
        far = [c["detected"] for c in rows if c["range_m"] >= 60]
        return float(np.mean(near)), float(np.mean(far))

    clean_near, clean_far = rates("clean")
    real_near, real_far = rates("realistic")
    assert clean_far > 0.9 and clean_near > 0.9
    assert real_near > 0.9 and real_far < real_near - 0.1


def test_road_patches_follow_constant_gamma() -> None:
    from deeperradar.training.data.clutter import DirectionGrid, road_patches

    scene = random_scene(np.random.default_rng(1), LayoutConfig.bare(), 0.4, 103.0)
    cfg = ClutterConfig()
    grid = DirectionGrid(MINI, cfg.elevation_step_deg)
    rcs = []
    for seed in range(20):
        rcs.append(road_patches(scene, MINI, np.random.default_rng(seed), cfg, grid))
    pos = np.concatenate([r.pos for r in rcs])
    sig = np.concatenate([r.rcs for r in rcs])
    ground = np.hypot(pos[:, 0], pos[:, 1])
    paved = (pos[:, 1] >= scene.paved_right_y) & (pos[:, 1] <= scene.road_left_y)
    # sigma0 A = gamma sin(grazing) * rho * d_az * step; the mean of the exponential draws.
    step = max(MINI.range_bin_m, cfg.patch_min_m)
    d_az = grid.step_sin  # close to the axis, d(sin) = d(az)
    for lo in (10.0, 40.0):
        sel = paved & (ground > lo) & (ground < lo + 10) & (np.abs(pos[:, 1] / ground) < 0.1)
        h = scene.sensor_height_m
        want = 10 ** (cfg.road_gamma_db / 10) * h * d_az * step  # gamma * (h / rho) * rho ...
        assert np.mean(sig[sel]) == pytest.approx(want, rel=0.15), lo
    # Every patch direction is on the grid: a handful of directions, many patches.
    n_dir = len(np.unique(np.stack([rcs[0].azimuth, rcs[0].elevation]), axis=1)[0])
    assert n_dir < len(rcs[0].rcs) / 4


def test_clutter_fills_the_near_map_and_rails_are_continuous() -> None:
    from deeperradar.runtime.dsp import range_azimuth
    from deeperradar.training.data.realism import frame_maps

    cfg = SceneConfig(n_cars=(0, 0), modalities=("radar",), layout=LayoutConfig.bare())
    ds = SyntheticDataset(MINI, "test", seed=2, size=1, config=cfg)
    maps = frame_maps(ds, 0)
    above = maps.rest > np.percentile(maps.noise, 99)  # (A, R) clutter over the noise
    near = (MINI.range_bins > 5) & (MINI.range_bins < 30)
    assert above[:, near].mean() > 0.3
    # The right rail: at every range bin from 10 to 40 m some cell near its azimuth is lit
    # (further out its weak line return sinks into the noise between the posts).
    y_rail = ds.scene(0).guardrail_y[0]
    for ri in np.flatnonzero((MINI.range_bins > 10) & (MINI.range_bins < 40)):
        az = np.arcsin(y_rail / MINI.range_bins[ri])
        ai = int(np.argmin(np.abs(MINI.angles - az)))
        assert above[max(ai - 2, 0) : ai + 3, ri].any(), MINI.range_bins[ri]
    assert range_azimuth(ds[0].adc, MINI).shape == maps.full.shape


def test_roadside_objects_are_seen_by_camera_and_lidar_but_not_labelled() -> None:
    from dataclasses import replace

    from deeperradar.training.data.camera import CameraConfig, project_points, render_image
    from deeperradar.training.data.lidar import LidarConfig, scan_lidar
    from deeperradar.training.data.scenes import POLE, Statics
    from deeperradar.training.data.weather import Weather

    layout = LayoutConfig(n_cars=(0, 0), parking_probability=0.0)
    scene = random_scene(np.random.default_rng(3), layout, 0.4, 103.0)
    y_pole = scene.guardrail_y[0] - 1.0 + float(scene.road_offset(20.0))
    pole = np.array([[20.0, y_pole, float(scene.ground_at(20.0)) + 4.0, 0.3, 0.3, 8.0, 0]])
    only_pole = replace(scene, statics=Statics(pole, np.array([POLE])))
    bare = replace(scene, statics=Statics.empty())
    cam = CameraConfig()
    with_pole = render_image(only_pole, cam, Weather(), np.random.default_rng(0)).astype(int)
    without = render_image(bare, cam, Weather(), np.random.default_rng(0)).astype(int)
    uv, _ = project_points(pole[:, :3], cam)  # (1, 2)
    u, v = uv[0]
    assert np.abs(with_pole[int(v), int(u)] - without[int(v), int(u)]).sum() > 30
    pts = scan_lidar(only_pole, LidarConfig(), Weather(), np.random.default_rng(0))
    near_pole = np.hypot(pts[:, 0] - 20.0, pts[:, 1] - pole[0, 1]) < 0.5
    assert near_pole.sum() >= 3 and len(scene.boxes) == 0  # scanned, never a box
