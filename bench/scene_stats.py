"""Scene statistics of the simulator's layouts beside RADIal's labelled cars.

For RADIal (every labelled car; and the cars inside the simulator's view: centre within
100 m and the camera's +-24.9 degrees), the default varied scenes, each of their kinds
(highway, rural, urban) and the earlier ``highway`` preset: the share of cars within
0.62 m of a 3.5 m lateral grid, the share heading more than 10 degrees off the radar's
axis, the std of z, the correlation of z with h, the share within 50 m, range and azimuth
percentiles and histograms (``training.data.scene_stats``).

Writes bench/results/scene_stats.{json,md}.

Usage: python bench/scene_stats.py [--scenes 2000] [--labels PATH] [--out bench/results]
"""

from __future__ import annotations

import argparse
import os
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

from record import provenance, write_results

from deeperradar.hwconfig import load_profile
from deeperradar.training.data import CameraConfig, LayoutConfig, find_radial_labels
from deeperradar.training.data.scene_stats import (
    AZIMUTH_EDGES_DEG,
    PERCENTILES,
    RANGE_EDGES_M,
    box_statistics,
    in_view,
    radial_car_boxes,
    simulated_boxes,
)

REPO = Path(__file__).resolve().parents[1]
_KIND_MIX = {"highway": (1.0, 0.0, 0.0), "rural": (0.0, 1.0, 0.0), "urban": (0.0, 0.0, 1.0)}


def collect(n_scenes: int, labels: Path | None) -> dict[str, dict[str, Any]]:
    """The statistics of every source, by name."""
    fov = CameraConfig().half_fov_rad
    max_range = load_profile("mini").max_range_m
    out: dict[str, dict[str, Any]] = {}
    if labels is not None:
        radial = radial_car_boxes(labels)
        out["RADIal (all cars)"] = box_statistics(radial)
        out["RADIal (in the sim's view)"] = box_statistics(in_view(radial, 100.0, fov))
    out["sim default (varied)"] = box_statistics(
        simulated_boxes(LayoutConfig(), n_scenes, fov, max_range)
    )
    for kind, mix in _KIND_MIX.items():
        cfg = replace(LayoutConfig(), scene_mix=mix)
        out[f"  varied: {kind} only"] = box_statistics(
            simulated_boxes(cfg, n_scenes // 3, fov, max_range)
        )
    out["sim `highway` preset (before)"] = box_statistics(
        simulated_boxes(LayoutConfig(kind="highway"), n_scenes, fov, max_range)
    )
    return out


def markdown(result: dict[str, Any]) -> str:
    """The tables of the report."""
    stats = result["stats"]
    lines = [
        "# Scene statistics: simulator vs RADIal labels",
        "",
        f"`python bench/scene_stats.py --scenes {result['n_scenes']}` at commit "
        f"`{str(result['provenance'].get('commit'))[:10]}`; RADIal: "
        f"`{result['labels']}` (class 1 cars). 'heading off' is measured against the radar's "
        "axis, either direction (RADIal gives no lane direction).",
        "",
        "| source | cars | within 0.62 m of 3.5 m grid | heading > 10 deg off | z std (m) "
        "| corr(z, h) | within 50 m | range p5/p25/p50/p75/p95 (m) | azimuth p5/p50/p95 (deg) |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for name, s in stats.items():
        r = "/".join(f"{v:.0f}" for v in s["range_pct_m"])
        az = s["azimuth_pct_deg"]
        lines.append(
            f"| {name} | {s['n_cars']} | {s['near_grid']:.1%} | {s['heading_off_10deg']:.1%} | "
            f"{s['z_std_m']:.2f} | {s['z_h_corr']:.2f} | {s['within_50m']:.1%} | {r} | "
            f"{az[0]:.1f}/{az[2]:.1f}/{az[4]:.1f} |"
        )
    r_bins = [
        f"{a:.0f}-{b:.0f}" for a, b in zip(RANGE_EDGES_M[:-1], RANGE_EDGES_M[1:], strict=True)
    ]
    a_bins = [
        f"{a:.0f}..{b:.0f}"
        for a, b in zip(AZIMUTH_EDGES_DEG[:-1], AZIMUTH_EDGES_DEG[1:], strict=True)
    ]
    for title, key, bins in (
        ("Range of the box centre (share of cars per 10 m)", "range_hist", r_bins),
        (
            "Azimuth of the box centre (share of cars; the ends hold everything beyond)",
            "azimuth_hist",
            a_bins,
        ),
    ):
        lines += ["", f"## {title}", "", "| source | " + " | ".join(bins) + " |"]
        lines.append("|---|" + "---|" * len(bins))
        for name, s in stats.items():
            lines.append(f"| {name} | " + " | ".join(f"{v:.3f}" for v in s[key]) + " |")
    lines += [
        "",
        f"Percentiles: {PERCENTILES}. Machine load average at the start: "
        f"{result['load_average']}; {result['seconds']:.1f} s.",
    ]
    return "\n".join(lines) + "\n"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenes", type=int, default=2000)
    ap.add_argument("--labels", type=Path, default=None, help="RADIal label CSV (default: found)")
    ap.add_argument("--out", type=Path, default=REPO / "bench" / "results")
    args = ap.parse_args()
    t0 = time.perf_counter()
    load = os.getloadavg()
    labels = find_radial_labels(args.labels)
    result: dict[str, Any] = {
        "provenance": provenance(threads=1),
        "load_average": [round(v, 2) for v in load],
        "n_scenes": args.scenes,
        "labels": labels.name if labels else None,
        "stats": collect(args.scenes, labels),
    }
    result["seconds"] = time.perf_counter() - t0
    md = markdown(result)
    write_results("scene_stats", result, md, args.out)
    print(md)


if __name__ == "__main__":
    main()
