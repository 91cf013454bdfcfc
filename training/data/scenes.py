"""Scene layouts: cars on a straight road, drawn at random or from the real RADIal labels.

A scene is what every sensor model renders: the car boxes (radar frame, DESIGN 4.1
convention), their ground velocities, the ego speed and a straight road along +x with lanes
and guard rails. Random scenes place cars in lanes 5-100 m ahead, inside a given azimuth
field of view (the camera's); RADIal scenes take the boxes of one labelled frame and fill in
what the labels lack (velocities, road extent).
"""

from __future__ import annotations

import logging
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import numpy.typing as npt

from .boxes import box_corners, check_boxes, wrap_angle

log = logging.getLogger(__name__)

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]

RADIAL_LABELS_ENV = "DEEPERRADAR_RADIAL_LABELS"
RADIAL_LABELS_FILE = "radial_bbox_labels.csv"
SPLITS = ("train", "val", "test")
# Consecutive RADIal frames come from one drive; split by blocks so that neighbours of a
# training frame never land in val/test.
_SPLIT_BLOCK = 100
_SPLIT_BUCKETS = {"train": range(0, 8), "val": range(8, 9), "test": range(9, 10)}


@dataclass(frozen=True)
class Scene:
    """One traffic scene in the radar frame.

    ``boxes`` (M, 7) float64, ``velocity`` (M, 2) ground velocity (vx, vy) in m/s,
    ``ego_speed_mps`` along +x, the road between ``road_right_y`` and ``road_left_y`` with
    lane markings every ``lane_width_m`` from ``lane_origin_y``, guard rails just outside the
    road, the ground ``sensor_height_m`` below the radar, and the RADIal frame it came from
    (``source_frame``, -1 for a random scene).
    """

    boxes: FloatArray
    velocity: FloatArray
    ego_speed_mps: float
    road_right_y: float
    road_left_y: float
    lane_width_m: float
    lane_origin_y: float
    sensor_height_m: float
    source_frame: int = -1

    @property
    def ground_z(self) -> float:
        """z of the ground plane in the radar frame."""
        return -self.sensor_height_m

    @property
    def guardrail_y(self) -> tuple[float, float]:
        """y of the right and left guard rails."""
        return self.road_right_y - 0.75, self.road_left_y + 0.75


@dataclass(frozen=True)
class LayoutConfig:
    """Knobs of the random layouts: how many cars, where, and how fast."""

    n_cars: tuple[int, int] = (1, 6)
    min_range_m: float = 5.0
    max_range_m: float = 100.0
    lane_width_m: float = 3.5
    n_lanes: int = 4
    ego_speed_mps: tuple[float, float] = (0.0, 14.0)
    car_speed_mps: tuple[float, float] = (0.0, 16.0)
    sensor_height_m: float = 0.75

    def __post_init__(self) -> None:
        lo, hi = self.n_cars
        if not 0 <= lo <= hi:
            raise ValueError(
                f"LayoutConfig.n_cars must be (lo, hi) with 0 <= lo <= hi, got {self.n_cars}"
            )
        if not 0 < self.min_range_m < self.max_range_m:
            raise ValueError(
                f"LayoutConfig needs 0 < min_range_m < max_range_m, got "
                f"{self.min_range_m}, {self.max_range_m}"
            )
        if self.n_lanes < 2 or self.lane_width_m <= 0 or self.sensor_height_m <= 0:
            raise ValueError(
                "LayoutConfig needs n_lanes >= 2, lane_width_m > 0, sensor_height_m > 0"
            )


def _car_sizes(rng: np.random.Generator, n: int) -> FloatArray:
    """Car sizes (w, l, h), shape (n, 3): mostly saloons, some vans."""
    van = rng.random(n) < 0.15
    w = np.where(van, rng.normal(2.0, 0.08, n), rng.normal(1.85, 0.08, n))
    l = np.where(van, rng.normal(5.3, 0.3, n), rng.normal(4.55, 0.25, n))
    h = np.where(van, rng.normal(2.1, 0.15, n), rng.normal(1.55, 0.08, n))
    return np.stack([np.clip(w, 1.6, 2.3), np.clip(l, 3.6, 6.0), np.clip(h, 1.3, 2.5)], axis=1)


def _speeds(rng: np.random.Generator, yaw: FloatArray, config: LayoutConfig) -> FloatArray:
    """Ground velocity (vx, vy) of cars heading ``yaw``, shape (M, 2)."""
    speed = rng.uniform(*config.car_speed_mps, size=yaw.shape)
    return np.stack([speed * np.cos(yaw), speed * np.sin(yaw)], axis=1)


def random_scene(
    rng: np.random.Generator,
    config: LayoutConfig,
    fov_half_rad: float,
    max_range_m: float,
) -> Scene:
    """Random cars in lanes, every corner inside +-``fov_half_rad`` and within range."""
    lw, n_lanes = config.lane_width_m, config.n_lanes
    n_same = n_lanes // 2  # right-hand traffic: the right half drives our way
    ego_lane = int(rng.integers(0, n_same))
    lane_y = (np.arange(n_lanes) - ego_lane) * lw  # (n_lanes,) lane centres
    far = min(config.max_range_m, max_range_m)
    n_target = int(rng.integers(config.n_cars[0], config.n_cars[1] + 1))
    boxes: list[FloatArray] = []
    for _ in range(40 * max(n_target, 1)):
        if len(boxes) >= n_target:
            break
        lane = int(rng.integers(0, n_lanes))
        w, l, h = _car_sizes(rng, 1)[0]
        x = rng.uniform(config.min_range_m + l / 2, far - l / 2)
        y = lane_y[lane] + rng.normal(0.0, 0.25)
        yaw = (0.0 if lane < n_same else np.pi) + rng.normal(0.0, 0.03)
        z = -config.sensor_height_m + h / 2
        box = np.array([x, y, z, w, l, h, wrap_angle(yaw)])
        corners = box_corners(box[None])[0]  # (8, 3)
        az = np.arctan2(corners[:, 1], corners[:, 0])
        if corners[:, 0].min() <= 0 or np.abs(az).max() > fov_half_rad:
            continue
        if np.hypot(corners[:, 0], corners[:, 1]).max() > far:
            continue
        if any(
            np.hypot(*(b[:2] - box[:2])) < (b[4] + l) / 2 + 1.5 and abs(b[1] - y) < 2.2
            for b in boxes
        ):
            continue
        boxes.append(box)
    arr = check_boxes(np.array(boxes).reshape(-1, 7))
    return Scene(
        boxes=arr,
        velocity=_speeds(rng, arr[:, 6], config),
        ego_speed_mps=float(rng.uniform(*config.ego_speed_mps)),
        road_right_y=float(lane_y[0] - lw / 2),
        road_left_y=float(lane_y[-1] + lw / 2),
        lane_width_m=lw,
        lane_origin_y=float(lane_y[0] - lw / 2),
        sensor_height_m=config.sensor_height_m,
    )


def scene_from_boxes(
    rng: np.random.Generator, boxes: npt.ArrayLike, config: LayoutConfig, source_frame: int = -1
) -> Scene:
    """A scene around given boxes (e.g. one RADIal frame): random speeds, a road that holds them,
    and the ground at the median bottom of the boxes."""
    arr = check_boxes(boxes).copy()
    arr[:, 6] = wrap_angle(arr[:, 6])
    lw = config.lane_width_m
    lo = min(-lw / 2, float(arr[:, 1].min() - 1.2)) if len(arr) else -lw / 2
    hi = max(lw * (config.n_lanes - 1.5), float(arr[:, 1].max() + 1.2)) if len(arr) else lw * 1.5
    lo = -lw / 2 - lw * np.ceil((-lw / 2 - lo) / lw)  # snap the road edges to whole lanes
    hi = lw / 2 + lw * np.ceil((hi - lw / 2) / lw)
    # Put the ground where the labelled cars stand (labels give box centres, not the ground).
    height = config.sensor_height_m
    if len(arr):
        height = float(np.clip(np.median(arr[:, 5] / 2 - arr[:, 2]), 0.3, 1.5))
    return Scene(
        boxes=arr,
        velocity=_speeds(rng, arr[:, 6], config),
        ego_speed_mps=float(rng.uniform(*config.ego_speed_mps)),
        road_right_y=float(lo),
        road_left_y=float(hi),
        lane_width_m=lw,
        lane_origin_y=float(lo),
        sensor_height_m=height,
        source_frame=source_frame,
    )


def boxes_in_radar_view(
    boxes: npt.ArrayLike, max_range_m: float, fov_half_rad: float
) -> FloatArray:
    """Keep the boxes whose centre lies within range and inside the azimuth field of view."""
    arr = check_boxes(boxes)
    r = np.hypot(arr[:, 0], arr[:, 1])
    az = np.arctan2(arr[:, 1], arr[:, 0])
    keep = (arr[:, 0] > 0) & (r < max_range_m) & (np.abs(az) <= fov_half_rad)
    return arr[keep]


def find_radial_labels(path: str | Path | None = None) -> Path | None:
    """Locate the RADIal 3D label CSV: ``path``, else $DEEPERRADAR_RADIAL_LABELS, else the repo's
    sibling ``shared/data/``. Returns None when none exists (an explicit path that does not
    exist is an error)."""
    if path is not None:
        p = Path(path)
        if not p.is_file():
            raise FileNotFoundError(f"RADIal label CSV not found at {p}")
        return p
    env = os.environ.get(RADIAL_LABELS_ENV)
    if env:
        p = Path(env)
        if not p.is_file():
            raise FileNotFoundError(f"${RADIAL_LABELS_ENV} points to {p}, which is not a file")
        return p
    repo = Path(__file__).resolve().parents[2]
    p = repo.parent / "shared" / "data" / RADIAL_LABELS_FILE
    return p if p.is_file() else None


def split_of_frame(frame_ids: npt.ArrayLike) -> npt.NDArray[np.str_]:
    """The split ("train"/"val"/"test") of each RADIal frame number, by blocks of frames."""
    ids = np.asarray(frame_ids, dtype=np.int64)
    block = (ids // _SPLIT_BLOCK).astype(np.uint64)
    # Knuth multiplicative hash of the block id -> bucket 0..9, stable across runs.
    bucket = ((block * np.uint64(2654435761)) % np.uint64(2**32)) % np.uint64(10)
    out = np.empty(ids.shape, dtype="<U5")
    for name, buckets in _SPLIT_BUCKETS.items():
        out[np.isin(bucket, list(buckets))] = name
    return out


def frames_of_split(frame_ids: npt.ArrayLike, split: str) -> IntArray:
    """The frame numbers of ``frame_ids`` that belong to ``split``, ascending."""
    if split not in SPLITS:
        raise ValueError(f"split must be one of {SPLITS}, got {split!r}")
    ids = np.unique(np.asarray(frame_ids, dtype=np.int64))
    out: IntArray = ids[split_of_frame(ids) == split]
    return out
