"""Realism of the named conditions (``training.data.conditions``): each effect's size measured on
simulated frames, beside the published figure or formula it follows.

- Radar rain attenuation: a lone car at 100 m (no noise, clutter or ghosts), its RA peak in
  rain against clear, at 4, 25 and 50 mm/h, against ITU-R P.838-3's two-way loss.
- Rain backscatter: eta by Mie (Marshall-Palmer drops) against the Rayleigh form, the Mie
  extinction against P.838, and the measured fall of the rain-only map's power per range
  decade (volume clutter: -20 dB per decade before attenuation).
- Wet road: the ground bounce's reflection coefficient and the road's backscatter, dry / wet.
- Per condition on ``--frames`` mini test frames (seed 0): LiDAR points per scan, the
  farthest car return, points within 4 m (false returns); camera mean level, RMS contrast
  and the noise of a flat patch; radar ADC power; with the LiDAR's analytic range of a
  10 % target in the condition's visibility (the Beer-Lambert range equation of
  ``lidar.scan_lidar``).

Writes bench/results/realism_conditions.{json,md}.
Usage: python bench/realism_conditions.py [--frames 12] [--out bench/results]
"""

from __future__ import annotations

import argparse
import math
import sys
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from realism_physics import lone_car, quiet  # noqa: E402
from record import provenance, write_results  # noqa: E402

from deeperradar.hwconfig import load_profile  # noqa: E402
from deeperradar.hwconfig.profile import Profile  # noqa: E402
from deeperradar.runtime.dsp import range_azimuth  # noqa: E402
from deeperradar.training.data import SceneConfig, SyntheticDataset  # noqa: E402
from deeperradar.training.data.conditions import CONDITIONS, Condition, Rain, WetRoad  # noqa: E402
from deeperradar.training.data.lidar import _REF_REFLECTIVITY, LidarConfig  # noqa: E402
from deeperradar.training.data.radar_scene import RadarSceneConfig, simulate_radar  # noqa: E402
from deeperradar.training.data.rain_radar import (  # noqa: E402
    mie_rain,
    rayleigh_reflectivity,
    specific_attenuation_db_per_km,
    wet_reflection,
)
from deeperradar.training.data.scenes import Scene  # noqa: E402
from deeperradar.training.data.weather import Weather  # noqa: E402

RATES = (4.0, 25.0, 50.0)


def _ra(profile: Profile, scene: Scene, cfg: RadarSceneConfig, cond: Condition, seed: int) -> Any:
    rng, rng_c = np.random.default_rng(seed), np.random.default_rng(seed + 1)
    adc, _ = simulate_radar(scene, profile, rng, cfg, Weather(), None, None, cond, rng_c)
    return range_azimuth(adc, profile)


def rain_attenuation(profile: Profile, seeds: int = 6, at_m: float = 80.0) -> list[dict[str, Any]]:
    """Measured two-way loss of a car at ``at_m`` in rain (its RA peak within 3 m of its
    range, against the clear frame's with the same draws), against P.838-3."""
    f_ghz = 299_792_458.0 / profile.wavelength_m / 1e9
    cfg, car = quiet(RadarSceneConfig()), lone_car(at_m, 0.0, 0.0)
    cell = np.abs(profile.range_bins - at_m) < 3.0

    def peak(cond: Condition, seed: int) -> float:
        return float(_ra(profile, car, cfg, cond, seed)[:, cell].max())

    rows = []
    for rate in RATES:
        rain = Condition("rain", rain=Rain(rate))
        loss = [20 * math.log10(peak(rain, s) / peak(Condition("c"), s)) for s in range(seeds)]
        gamma = specific_attenuation_db_per_km(f_ghz, rate)
        eta_mie, att_mie = mie_rain(profile.wavelength_m, rate)
        eta_rayleigh = rayleigh_reflectivity(profile.wavelength_m, rate)
        rows.append(
            {
                "rate_mm_h": rate,
                "range_m": at_m,
                "p838_db_per_km": gamma,
                "p838_two_way_db": -2 * gamma * at_m / 1e3,
                "measured_db": float(np.median(loss)),
                "mie_db_per_km": att_mie,
                "eta_mie_db": 10 * math.log10(eta_mie),
                "eta_rayleigh_db": 10 * math.log10(eta_rayleigh),
            }
        )
    return rows


def rain_clutter_slope(profile: Profile, seeds: int = 6) -> dict[str, Any]:
    """Power of the rain-only map vs range: the fitted slope per decade, 10-80 m."""
    empty = replace(lone_car(50.0, 0.0, 0.0), boxes=np.zeros((0, 7)), velocity=np.zeros((0, 2)))
    cfg = quiet(replace(RadarSceneConfig(), if_highpass_m=0.0))
    cond = Condition("rain", rain=Rain(25.0))
    prof = np.mean([(_ra(profile, empty, cfg, cond, s) ** 2).mean(axis=0) for s in range(seeds)], 0)
    r = profile.range_bins
    sel = (r > 10) & (r < 80)
    slope = float(np.polyfit(np.log10(r[sel]), 10 * np.log10(prof[sel]), 1)[0])
    return {"rate_mm_h": 25.0, "measured_db_per_decade": slope, "expected_db_per_decade": -20.0}


def lidar_range(visibility_m: float, config: LidarConfig) -> float:
    """Range of a 10 % target at normal incidence where rho T(r) / r^2 meets the threshold."""
    beta = 3.912 / visibility_m
    r = np.linspace(0.5, config.max_range_m, 20_000)
    ok = (
        _REF_REFLECTIVITY * np.exp(-2 * beta * r) / r**2
        >= _REF_REFLECTIVITY / config.max_range_m**2
    )
    return float(r[ok].max())


def per_condition(profile: Profile, n: int) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for name, cond in CONDITIONS.items():
        ds = SyntheticDataset(profile, "test", seed=0, size=n, config=SceneConfig(condition=cond))
        pts, far, near, mean, contrast, flat, adc = [], [], [], [], [], [], []
        for i in range(n):
            s = ds[i]
            p = s.lidar_points
            rng_p = np.linalg.norm(p[:, :3], axis=1)
            pts.append(len(p))
            near.append(int((rng_p < 4.0).sum()))
            on_car = p[:, 2] > -0.45
            far.append(float(rng_p[on_car].max()) if on_car.any() else 0.0)
            grey = s.image.astype(np.float64).mean(axis=2)
            mean.append(grey.mean())
            contrast.append(grey.std() / max(grey.mean(), 1e-9))
            flat.append(float(np.std(np.diff(grey[:8, :], axis=1)) / math.sqrt(2)))  # sky rows
            adc.append(float(np.mean(np.abs(s.adc) ** 2)))
        weather = ds.config.weather_config()
        out[name] = {
            "visibility_m": weather.visibility_m,
            "lidar_range_10pct_m": lidar_range(weather.visibility_m, ds.config.lidar),
            "lidar_points": float(np.mean(pts)),
            "lidar_far_car_m": float(np.median(far)),
            "lidar_points_within_4m": float(np.mean(near)),
            "camera_mean": float(np.mean(mean)),
            "camera_rms_contrast": float(np.mean(contrast)),
            "camera_sky_noise": float(np.mean(flat)),
            "radar_adc_power_db": 10 * math.log10(float(np.mean(adc))),
        }
    return out


def markdown(res: dict[str, Any]) -> str:
    lines = [
        "# Realism of the named conditions",
        "",
        "## Radar in rain (ITU-R P.838-3 at the carrier)",
        "",
    ]
    lines += [
        "| rain mm/h | P.838 dB/km | Mie (Marshall-Palmer) dB/km | P.838 two-way, car at 80 m "
        "| measured, car at 80 m | eta Mie dB(m^2/m^3) | eta Rayleigh |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in res["rain"]:
        lines.append(
            f"| {r['rate_mm_h']:g} | {r['p838_db_per_km']:.2f} | {r['mie_db_per_km']:.2f} | "
            f"{r['p838_two_way_db']:.2f} dB | {r['measured_db']:.2f} dB | "
            f"{r['eta_mie_db']:.1f} | {r['eta_rayleigh_db']:.1f} |"
        )
    c = res["rain_clutter"]
    w = res["wet_road"]
    lines += [
        "",
        f"Rain clutter (25 mm/h) power per range cell: {c['measured_db_per_decade']:.1f} dB "
        f"per decade measured, {c['expected_db_per_decade']:.0f} expected for volume clutter "
        "(plus the attenuation). The measured loss of the car is a little under P.838's: the "
        "rain's own echo in the car's cell fills part of it in.",
        f"Wet road: ground-bounce reflection {w['ground_reflection_dry']:.2f} dry, "
        f"{w['ground_reflection_wet']:.2f} wet (Fresnel, water against asphalt at 3 deg); road "
        f"backscatter {w['road_gamma_change_db']:+.0f} dB.",
        "",
        "## Per condition (mini test frames, seed 0)",
        "",
        "| condition | visibility m | LiDAR range, 10 % target (model) | LiDAR points "
        "| farthest return above ground m | points < 4 m | camera mean | RMS contrast "
        "| sky noise (DN) | radar ADC power dB |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for name, m in res["conditions"].items():
        cells = [
            name,
            f"{m['visibility_m']:.0f}",
            f"{m['lidar_range_10pct_m']:.0f} m",
            f"{m['lidar_points']:.0f}",
            f"{m['lidar_far_car_m']:.0f}",
            f"{m['lidar_points_within_4m']:.0f}",
            f"{m['camera_mean']:.0f}",
            f"{m['camera_rms_contrast']:.2f}",
            f"{m['camera_sky_noise']:.1f}",
            f"{m['radar_adc_power_db']:.1f}",
        ]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=12)
    ap.add_argument("--out", type=Path, default=Path(__file__).resolve().parent / "results")
    args = ap.parse_args()
    profile = load_profile("mini")
    rc = RadarSceneConfig()
    res: dict[str, Any] = {
        "provenance": provenance(threads="numpy defaults"),
        "profile": profile.name,
        "frames": args.frames,
        "rain": rain_attenuation(profile),
        "rain_clutter": rain_clutter_slope(profile),
        "wet_road": {
            "ground_reflection_dry": rc.ground_reflection,
            "ground_reflection_wet": wet_reflection(rc.ground_reflection),
            "road_gamma_change_db": WetRoad().road_gamma_change_db,
        },
        "conditions": per_condition(profile, args.frames),
    }
    md = markdown(res)
    write_results("realism_conditions", res, md, args.out)
    print(md)


if __name__ == "__main__":
    main()
