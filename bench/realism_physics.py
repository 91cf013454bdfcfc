"""Measured consequences of the radar physics added to the simulator, on a lone car.

A single car on an empty road (no clutter, ghosts or noise; a perfect array), rendered by
the simulator's own chain (``scene_scatterers`` -> ``simulate_adc`` -> the runtime's RA
map), and the peak power of the RA map:

- **ground bounce**: the car swept from 6 to 100 m in 0.5 m steps with the road's
  reflection coefficient 0 and the default (same draws otherwise): the power ratio with
  and without it, its percentiles, how many positions fade by more than 6 dB, and the
  two-ray factor of a lone point 0.5 m above the road for reference;
- **fluctuation**: the car at 40 m over ``--frames`` independent frames with the
  earlier diffuse scatterers and with the dominant centres: the spread of the peak power
  (std in dB, p10/p90 against the median, coefficient of variation, share of frames more
  than 10 dB under the median);
- **element pattern**: the car at 40 m at azimuths 0..24 degrees (turned with the line of
  sight, so the aspect stays), flat vs ``cos^q``, averaged over frames with the same
  draws: power relative to azimuth 0, beside the expected ``cos^(2q)``.

Called by ``bench/realism.py`` (its "physics" section); alone: python bench/realism_physics.py
"""

from __future__ import annotations

import json
from dataclasses import replace
from typing import Any

import numpy as np

from deeperradar.hwconfig import load_profile
from deeperradar.hwconfig.physics import simulate_adc
from deeperradar.hwconfig.profile import Profile
from deeperradar.runtime.dsp import range_azimuth
from deeperradar.training.data.propagation import ground_bounce
from deeperradar.training.data.radar_scene import RadarSceneConfig, car_points, scene_scatterers
from deeperradar.training.data.scenes import Scene
from deeperradar.training.data.weather import Weather

_CAR = (1.85, 4.5, 1.5)  # w, l, h
_SENSOR_HEIGHT_M = 0.75


def lone_car(x: float, y: float, yaw: float) -> Scene:
    """An empty straight road with one standing car at (x, y) heading ``yaw``."""
    w, l, h = _CAR
    box = np.array([[x, y, -_SENSOR_HEIGHT_M + h / 2, w, l, h, yaw]])
    return Scene(
        boxes=box,
        velocity=np.zeros((1, 2)),
        ego_speed_mps=0.0,
        road_right_y=-7.0,
        road_left_y=7.0,
        lane_width_m=3.5,
        lane_origin_y=-7.0,
        sensor_height_m=_SENSOR_HEIGHT_M,
        has_rails=False,
    )


def quiet(config: RadarSceneConfig) -> RadarSceneConfig:
    """``config`` without noise, clutter, ghosts or channel errors: the car alone."""
    return replace(
        config,
        noise_std_fs=0.0,
        clutter_level=0.0,
        ghost_level=0.0,
        gain_error_db=0.0,
        phase_error_deg=0.0,
        position_error_m=0.0,
    )


def car_map(profile: Profile, scene: Scene, config: RadarSceneConfig, seed: int) -> np.ndarray:
    """The RA map (n_angle, n_range) of ``scene``'s car alone."""
    rng = np.random.default_rng(seed)
    sc = scene_scatterers(scene, profile, rng, config, Weather())
    adc = simulate_adc(profile, sc, noise_std=0.0, rng=rng).astype(np.complex64)
    return range_azimuth(adc, profile)


def peak_db(profile: Profile, scene: Scene, config: RadarSceneConfig, seed: int) -> float:
    """Peak power (dB re 1 count^2) of the RA map of ``scene``'s car alone."""
    ra = car_map(profile, scene, config, seed)
    return float(20.0 * np.log10(max(float(ra.max()), 1e-12)))


def bounce_sweep(profile: Profile, config: RadarSceneConfig) -> dict[str, Any]:
    """Power vs range with and without the ground bounce (same draws at each range)."""
    ranges = np.arange(6.0, 100.0 + 1e-9, 0.5)
    flat = replace(config, ground_reflection=0.0)
    with_b = np.array(
        [peak_db(profile, lone_car(r, 0.0, 0.0), config, i) for i, r in enumerate(ranges)]
    )
    without = np.array(
        [peak_db(profile, lone_car(r, 0.0, 0.0), flat, i) for i, r in enumerate(ranges)]
    )
    ratio = with_b - without
    point = np.array([[r, 0.0, 0.5 - _SENSOR_HEIGHT_M] for r in ranges])
    f = ground_bounce(
        lone_car(10.0, 0.0, 0.0), point, profile.wavelength_m, config.ground_reflection
    )
    return {
        "reflection": config.ground_reflection,
        "ranges_m": ranges.tolist(),
        "peak_db_with": with_b.tolist(),
        "peak_db_without": without.tolist(),
        "ratio_db": ratio.tolist(),
        "ratio_pct_db": {str(p): float(np.percentile(ratio, p)) for p in (5, 50, 95)},
        "ratio_min_db": float(ratio.min()),
        "ratio_max_db": float(ratio.max()),
        "share_faded_6db": float(np.mean(ratio < -6.0)),
        "point_0p5m_factor_db": (20.0 * np.log10(np.abs(f))).tolist(),
        "point_min_max_db": [
            float(20 * np.log10(np.abs(f)).min()),
            float(20 * np.log10(np.abs(f)).max()),
        ],
    }


def fluctuation(profile: Profile, config: RadarSceneConfig, n_frames: int) -> dict[str, Any]:
    """Spread of the car's peak power over independent frames, diffuse vs dominant."""
    scene = lone_car(40.0, 1.5, 0.2)
    out: dict[str, Any] = {}
    for model in ("diffuse", "dominant"):
        cfg = replace(config, scatter_model=model)
        maps = [car_map(profile, scene, cfg, s) ** 2 for s in range(n_frames)]
        db = np.array([10.0 * np.log10(m.max()) for m in maps])
        lin = 10.0 ** (db / 10.0)
        # The model's own draws: the car's summed scatterer RCS and its 3 brightest points.
        drawn = [car_points(scene, np.random.default_rng(s), cfg)[1] for s in range(n_frames)]
        total = np.array([d.sum() for d in drawn])
        top3 = np.array([np.sort(d)[-3:].sum() / d.sum() for d in drawn])
        med = float(np.median(db))
        out[model] = {
            "std_db": float(np.std(db)),
            "p10_db": float(np.percentile(db, 10) - med),
            "p90_db": float(np.percentile(db, 90) - med),
            "cv_power": float(np.std(lin) / np.mean(lin)),
            "share_10db_under_median": float(np.mean(db < med - 10.0)),
            "mean_power_db": float(10 * np.log10(np.mean(lin))),
            "rcs_sum_cv": float(np.std(total) / np.mean(total)),
            "rcs_top3_share": float(np.median(top3)),
        }
    out["n_frames"] = n_frames
    out["car_rcs_spread_db"] = config.car_rcs_spread_db
    return out


def azimuth_sweep(profile: Profile, config: RadarSceneConfig, n_frames: int) -> dict[str, Any]:
    """Mean power vs azimuth relative to azimuth 0, flat elements vs ``cos^q``."""
    az = np.radians(np.arange(0.0, 24.1, 3.0))
    out: dict[str, Any] = {"azimuth_deg": np.degrees(az).tolist(), "q": config.element_pattern_q}
    for name, q in (("flat", 0.0), ("pattern", config.element_pattern_q)):
        cfg = replace(config, element_pattern_q=q, ground_reflection=0.0)
        mean = []
        for a in az:
            scene = lone_car(40.0 * np.cos(a), 40.0 * np.sin(a), float(a))
            lin = [10 ** (peak_db(profile, scene, cfg, s) / 10) for s in range(n_frames)]
            mean.append(10 * np.log10(np.mean(lin)))
        out[name] = (np.array(mean) - mean[0]).tolist()
    out["pattern_minus_flat"] = (np.array(out["pattern"]) - np.array(out["flat"])).tolist()
    out["expected_db"] = (20.0 * config.element_pattern_q * np.log10(np.cos(az))).tolist()
    return out


def measure(profile: Profile, n_frames: int = 200) -> dict[str, Any]:
    """The three effects on ``profile`` under the default radar settings."""
    cfg = quiet(RadarSceneConfig())
    return {
        "profile": profile.name,
        "ground_bounce": bounce_sweep(profile, cfg),
        "fluctuation": fluctuation(profile, cfg, n_frames),
        "element_pattern": azimuth_sweep(profile, cfg, max(n_frames // 10, 8)),
    }


def markdown(res: dict[str, Any]) -> list[str]:
    """Markdown lines of the physics section."""
    gb, fl, ep = res["ground_bounce"], res["fluctuation"], res["element_pattern"]
    pct = gb["ratio_pct_db"]
    lines = [
        f"### Physics on a lone car (`{res['profile']}`, no noise or clutter)",
        "",
        f"**Ground bounce** (reflection {gb['reflection']}): car peak power with / without it, "
        f"6-100 m in 0.5 m steps: p5 {pct['5']:+.1f} dB, median {pct['50']:+.1f} dB, p95 "
        f"{pct['95']:+.1f} dB, min {gb['ratio_min_db']:+.1f} dB, max {gb['ratio_max_db']:+.1f} dB; "
        f"{gb['share_faded_6db']:.0%} of the positions fade by more than 6 dB. A lone point "
        f"0.5 m above the road swings between {gb['point_min_max_db'][0]:+.1f} and "
        f"{gb['point_min_max_db'][1]:+.1f} dB (the car's extent in height fills the nulls).",
        "",
        f"**Fluctuation** of the car's peak power over {fl['n_frames']} frames at 40 m "
        f"(per-car RCS spread {fl['car_rcs_spread_db']} dB in both):",
        "",
        "| scatterers | std (dB) | p10 / p90 vs median (dB) | CV of power "
        "| frames > 10 dB under median | CV of summed scatterer RCS | RCS in 3 brightest points |",
        "|---|---|---|---|---|---|---|",
    ]
    for model in ("diffuse", "dominant"):
        f = fl[model]
        lines.append(
            f"| {model} | {f['std_db']:.1f} | {f['p10_db']:+.1f} / {f['p90_db']:+.1f} | "
            f"{f['cv_power']:.2f} | {f['share_10db_under_median']:.1%} | "
            f"{f['rcs_sum_cv']:.2f} | {f['rcs_top3_share']:.0%} |"
        )
    lines += [
        "",
        f"**Element pattern** (cos^{ep['q']:g} per element, Tx and Rx): car power vs azimuth "
        "at 40 m relative to 0 deg (mean over frames with the same draws):",
        "",
        "| azimuth (deg) | " + " | ".join(f"{a:.0f}" for a in ep["azimuth_deg"]) + " |",
        "|---|" + "---|" * len(ep["azimuth_deg"]),
    ]
    for key in ("flat", "pattern", "pattern_minus_flat", "expected_db"):
        lines.append(f"| {key} | " + " | ".join(f"{v:+.1f}" for v in ep[key]) + " |")
    return lines


if __name__ == "__main__":
    r = measure(load_profile("mini"), 100)
    print("\n".join(markdown(r)))
    print(json.dumps({k: v for k, v in r["fluctuation"].items()}, indent=1))
