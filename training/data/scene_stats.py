"""Layout statistics of car boxes, to hold simulated scenes against RADIal's labels.

The statistics are those a localiser could exploit as priors: how many cars lie close to
a 3.5 m lateral grid (a straight road with the radar on a lane centre puts nearly all of
them there), how many head more than 10 degrees off the radar's axis (mod 180 degrees:
RADIal gives no lane direction, so the ego's axis stands in for it), the spread of the
box centre's height, and the range and azimuth distributions.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from .boxes import check_boxes
from .layouts import random_scene

FloatArray = npt.NDArray[np.float64]

GRID_M = 3.5
GRID_TOL_M = 0.62
HEADING_TOL_DEG = 10.0
RANGE_EDGES_M = (0.0, 10.0, 20.0, 30.0, 40.0, 50.0, 60.0, 70.0, 80.0, 90.0, 100.0)
AZIMUTH_EDGES_DEG = (-30.0, -20.0, -10.0, -5.0, 0.0, 5.0, 10.0, 20.0, 30.0)
PERCENTILES = (5, 25, 50, 75, 95)


def heading_deviation_deg(yaw: npt.ArrayLike) -> FloatArray:
    """Angle (degrees, 0..90) between each heading and the x axis, either direction."""
    a = np.asarray(yaw, dtype=np.float64)
    out: FloatArray = np.degrees(np.abs(np.angle(np.exp(2j * a)))) / 2.0
    return out


def box_statistics(boxes: npt.ArrayLike) -> dict[str, Any]:
    """The layout statistics of car boxes (M, 7) (see the module doc)."""
    b = check_boxes(boxes)
    if len(b) == 0:
        raise ValueError("box_statistics needs at least one box")
    x, y, z, yaw = b[:, 0], b[:, 1], b[:, 2], b[:, 6]
    r = np.hypot(x, y)
    az = np.degrees(np.arctan2(y, x))
    grid = np.abs(y - GRID_M * np.round(y / GRID_M))
    r_hist = np.histogram(r, bins=RANGE_EDGES_M)[0] / len(b)
    az_hist = np.histogram(np.clip(az, -29.99, 29.99), bins=AZIMUTH_EDGES_DEG)[0] / len(b)
    return {
        "n_cars": len(b),
        "near_grid": float(np.mean(grid < GRID_TOL_M)),
        "heading_off_10deg": float(np.mean(heading_deviation_deg(yaw) > HEADING_TOL_DEG)),
        "z_std_m": float(np.std(z)),
        "z_h_corr": _corr(z, b[:, 5]),
        "within_50m": float(np.mean(r < 50.0)),
        "range_pct_m": [float(v) for v in np.percentile(r, PERCENTILES)],
        "azimuth_pct_deg": [float(v) for v in np.percentile(az, PERCENTILES)],
        "range_hist": [float(v) for v in r_hist],
        "azimuth_hist": [float(v) for v in az_hist],
    }


def _corr(a: FloatArray, b: FloatArray) -> float:
    """Pearson correlation, NaN where either side does not vary."""
    if len(a) < 3 or np.std(a) == 0 or np.std(b) == 0:
        return float("nan")
    return float(np.corrcoef(a, b)[0, 1])


def radial_car_boxes(path: str | Path) -> FloatArray:
    """Every car box (class 1) of RADIal's label CSV, (M, 7) in the radar frame."""
    from .radial_labels import read_label_csv

    table = read_label_csv(path)
    parts = [v for v in table.frames.values() if len(v)]
    return np.concatenate(parts) if parts else np.zeros((0, 7))


def in_view(boxes: FloatArray, max_range_m: float, fov_half_rad: float) -> FloatArray:
    """The boxes whose centre lies within range and inside the azimuth field of view."""
    r = np.hypot(boxes[:, 0], boxes[:, 1])
    az = np.abs(np.arctan2(boxes[:, 1], boxes[:, 0]))
    out: FloatArray = boxes[(boxes[:, 0] > 0) & (r < max_range_m) & (az <= fov_half_rad)]
    return out


def simulated_boxes(
    config: Any, n_scenes: int, fov_half_rad: float, max_range_m: float, seed: int = 0
) -> FloatArray:
    """The car boxes of ``n_scenes`` random layouts under ``config`` (a ``LayoutConfig``)."""
    parts = []
    for i in range(n_scenes):
        rng = np.random.default_rng(np.random.SeedSequence([seed, i]))
        parts.append(random_scene(rng, config, fov_half_rad, max_range_m).boxes)
    return np.concatenate(parts) if parts else np.zeros((0, 7))
