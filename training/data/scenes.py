"""Scene layouts: cars on a straight road, drawn at random or from the real RADIal labels.

A scene is what every sensor model renders: the car boxes (radar frame, DESIGN 4.1
convention), their ground velocities, the ego speed, a straight road along +x with lanes,
guard rails and, beside it, static objects (``Statics``: poles, signs, building fronts and
the rails themselves as boxes for the camera and the LiDAR). Random scenes place moving cars
in lanes 5-100 m ahead, inside a given azimuth field of view (the camera's), and sometimes a
parking strip on the right with parked cars; RADIal scenes take the boxes of one labelled
frame and fill in what the labels lack (velocities, road extent, roadside objects).

Parked cars are vehicles, so they are labelled: they are part of ``Scene.boxes`` (with zero
ground velocity) and every sensor sees them, like any other car. Poles, signs, rails and
buildings are clutter: never labelled.
"""

from __future__ import annotations

import logging
import os
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
import numpy.typing as npt

from deeperradar.hwconfig.errors import ConfigError

from .boxes import check_boxes, wrap_angle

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

# Kinds of static objects (Statics.kind).
POLE, SIGN, BUILDING, RAIL = 0, 1, 2, 3
LAYOUT_KINDS = ("varied", "highway")
STATIC_KINDS = ("pole", "sign", "building", "rail")
_RAIL_OFFSET_M = 0.75  # guard rail beyond the paved edge
_RAIL_HEIGHT_M = (0.4, 0.75)  # bottom and top of the rail above the ground


@dataclass(frozen=True, eq=False)
class Statics:
    """Static roadside objects as boxes (S, 7) (same convention as the cars) and their kind
    (S,) int64 (``POLE``, ``SIGN``, ``BUILDING``, ``RAIL``)."""

    boxes: FloatArray
    kind: IntArray

    def __post_init__(self) -> None:
        if np.shape(self.kind) != (len(self.boxes),):
            raise ConfigError(
                f"Statics.kind must have shape ({len(self.boxes)},), got {np.shape(self.kind)}"
            )

    def __len__(self) -> int:
        return len(self.boxes)

    def of(self, kind: int) -> FloatArray:
        """The boxes of one kind, (S_kind, 7)."""
        out: FloatArray = self.boxes[self.kind == kind]
        return out

    @staticmethod
    def empty() -> Statics:
        return Statics(np.zeros((0, 7)), np.zeros(0, dtype=np.int64))


@dataclass(frozen=True)
class Scene:
    """One traffic scene in the radar frame.

    ``boxes`` (M, 7) float64 (moving and parked cars), ``velocity`` (M, 2) ground velocity
    (vx, vy) in m/s, ``ego_speed_mps`` along +x, the road between ``road_right_y`` and
    ``road_left_y`` with lane markings every ``lane_width_m`` from ``lane_origin_y``, a paved
    parking strip ``parking_width_m`` wide on the right (0: none), guard rails just outside
    the paved area, the ground ``sensor_height_m`` below the radar, the roadside ``statics``
    and the RADIal frame it came from (``source_frame``, -1 for a random scene).

    The road need not run along +x: its centre line is offset ``road_offset(x)`` sideways
    (the ego's heading against the road, ``road_heading_rad``, and the road's curvature,
    ``road_curvature_per_m``, to second order), and the ground rises ``ground_slope`` per
    metre ahead (a grade or the ego's pitch). ``road_left_y`` etc. are lateral positions
    across the road, measured from that centre line (``lateral``). ``has_rails``: guard
    rails beside the road (none in town).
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
    parking_width_m: float = 0.0
    statics: Statics = field(default_factory=Statics.empty)
    road_heading_rad: float = 0.0
    road_curvature_per_m: float = 0.0
    ground_slope: float = 0.0
    has_rails: bool = True

    @property
    def ground_z(self) -> float:
        """z of the ground plane under the radar, in the radar frame."""
        return -self.sensor_height_m

    def ground_at(self, x: npt.ArrayLike) -> FloatArray:
        """z of the ground at forward distance ``x`` (the plane rises ``ground_slope``)."""
        out: FloatArray = self.ground_z + self.ground_slope * np.asarray(x, dtype=np.float64)
        return out

    def road_offset(self, x: npt.ArrayLike) -> FloatArray:
        """Sideways offset (y) of the road's frame at forward distance ``x``."""
        xx = np.asarray(x, dtype=np.float64)
        out: FloatArray = self.road_heading_rad * xx + 0.5 * self.road_curvature_per_m * xx**2
        return out

    def road_heading(self, x: npt.ArrayLike) -> FloatArray:
        """Heading (rad, from +x) of the road's direction at forward distance ``x``."""
        xx = np.asarray(x, dtype=np.float64)
        out: FloatArray = np.arctan(self.road_heading_rad + self.road_curvature_per_m * xx)
        return out

    def lateral(self, x: npt.ArrayLike, y: npt.ArrayLike) -> FloatArray:
        """Lateral position across the road of the ground point (x, y)."""
        out: FloatArray = np.asarray(y, dtype=np.float64) - self.road_offset(x)
        return out

    @property
    def paved_right_y(self) -> float:
        """y of the right edge of the paved area (road plus parking strip)."""
        return self.road_right_y - self.parking_width_m

    @property
    def guardrail_y(self) -> tuple[float, float]:
        """y of the right and left guard rails."""
        return self.paved_right_y - _RAIL_OFFSET_M, self.road_left_y + _RAIL_OFFSET_M


@dataclass(frozen=True)
class LayoutConfig:
    """Knobs of the random layouts: how many cars, where, how fast, and what stands beside
    the road.

    ``kind="varied"`` (the default) draws each scene as a highway, a rural road or an urban
    junction with probabilities ``scene_mix`` (``road_scenes``: lane widths, the ego's
    offset in its lane, curvature, grade, crossing, turning and parked cars at angles);
    ``kind="highway"`` is the earlier generator: straight 3.5 m lanes, the radar on a lane
    centre, headings along the road. ``n_cars`` moving cars in lanes; with probability
    ``parking_probability`` the scene has a parking strip on the right holding
    ``n_parked`` parked (labelled) cars. Roadside
    clutter: poles every ``pole_spacing_m`` on each side (0: none), ``n_signs`` signs, and
    on each side a row of building fronts with probability ``building_probability``.
    """

    n_cars: tuple[int, int] = (1, 6)
    min_range_m: float = 5.0
    max_range_m: float = 100.0
    lane_width_m: float = 3.5
    n_lanes: int = 4
    ego_speed_mps: tuple[float, float] = (0.0, 14.0)
    car_speed_mps: tuple[float, float] = (0.0, 16.0)
    sensor_height_m: float = 0.75
    parking_probability: float = 0.5
    n_parked: tuple[int, int] = (1, 3)
    pole_spacing_m: float = 30.0
    n_signs: tuple[int, int] = (0, 2)
    building_probability: float = 0.5
    kind: str = "varied"
    scene_mix: tuple[float, float, float] = (0.35, 0.35, 0.3)

    def __post_init__(self) -> None:
        if self.kind not in LAYOUT_KINDS:
            raise ConfigError(f"LayoutConfig.kind must be one of {LAYOUT_KINDS}, got {self.kind!r}")
        mix = np.asarray(self.scene_mix, dtype=np.float64)
        if mix.shape != (3,) or not np.all(mix >= 0) or not mix.sum() > 0:
            raise ConfigError(
                "LayoutConfig.scene_mix must be 3 weights >= 0 (highway, rural, urban), "
                f"not all 0; got {self.scene_mix}"
            )
        for name in ("n_cars", "n_parked", "n_signs"):
            lo, hi = getattr(self, name)
            if not 0 <= lo <= hi:
                raise ConfigError(
                    f"LayoutConfig.{name} must be (lo, hi) with 0 <= lo <= hi, "
                    f"got {getattr(self, name)}"
                )
        if not 0 < self.min_range_m < self.max_range_m:
            raise ConfigError(
                f"LayoutConfig needs 0 < min_range_m < max_range_m, got "
                f"{self.min_range_m}, {self.max_range_m}"
            )
        if self.n_lanes < 2 or self.lane_width_m <= 0 or self.sensor_height_m <= 0:
            raise ConfigError(
                "LayoutConfig needs n_lanes >= 2, lane_width_m > 0, sensor_height_m > 0"
            )
        for name in ("parking_probability", "building_probability"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ConfigError(f"LayoutConfig.{name} must be in [0, 1]")
        if self.pole_spacing_m < 0:
            raise ConfigError(
                f"LayoutConfig.pole_spacing_m must be >= 0, got {self.pole_spacing_m}"
            )

    @staticmethod
    def bare() -> LayoutConfig:
        """Cars on an empty straight road (the earlier generator): no parking strip, no
        poles, signs or buildings."""
        return LayoutConfig(
            parking_probability=0.0,
            pole_spacing_m=0.0,
            n_signs=(0, 0),
            building_probability=0.0,
            kind="highway",
        )


def ground_velocity(rng: np.random.Generator, yaw: FloatArray, config: LayoutConfig) -> FloatArray:
    """Ground velocity (vx, vy) of cars heading ``yaw``, shape (M, 2)."""
    speed = rng.uniform(*config.car_speed_mps, size=yaw.shape)
    return np.stack([speed * np.cos(yaw), speed * np.sin(yaw)], axis=1)


def draw_statics(rng: np.random.Generator, scene: Scene, config: LayoutConfig) -> Statics:
    """Roadside objects beyond the guard rails: the rails, poles, signs, building fronts.

    Lateral positions follow the road's centre line and heights the ground's grade, so on
    a curved road the rails come as straight pieces along it."""
    g = scene.ground_z
    rails = scene.guardrail_y
    parts: list[tuple[FloatArray, int]] = []
    length = 160.0
    rail_h = _RAIL_HEIGHT_M[1] - _RAIL_HEIGHT_M[0]
    rail_z = (_RAIL_HEIGHT_M[0] + _RAIL_HEIGHT_M[1]) / 2
    for y in rails if scene.has_rails else ():
        if scene.road_heading_rad == 0 and scene.road_curvature_per_m == 0:
            centre = [length / 2 + 1.0, y, g + rail_z + scene.ground_slope * (length / 2 + 1.0)]
            parts.append((np.array([centre + [0.12, length, rail_h, 0.0]]), RAIL))
            continue
        xs = np.arange(1.0, length, 8.0) + 4.0  # 8 m pieces along the bend
        pieces = np.stack(
            [xs, y + scene.road_offset(xs), scene.ground_at(xs) + rail_z]
            + [np.full_like(xs, v) for v in (0.12, 8.0 * 1.02, rail_h)]
            + [scene.road_heading(xs)],
            axis=1,
        )
        parts.append((pieces, RAIL))
    for side, y_rail in ((-1.0, rails[0]), (1.0, rails[1])):
        if config.pole_spacing_m > 0:
            start = rng.uniform(2.0, config.pole_spacing_m)
            x = np.arange(start, length, config.pole_spacing_m)
            x = x + rng.uniform(-0.2, 0.2, len(x)) * config.pole_spacing_m
            height = rng.uniform(6.0, 10.0)
            y = y_rail + side * 1.0
            poles = np.stack(
                [x, y + scene.road_offset(x), scene.ground_at(x) + height / 2]
                + [np.full_like(x, v) for v in (0.2, 0.2, height, 0.0)],
                axis=1,
            )
            parts.append((poles, POLE))
        if rng.random() < config.building_probability:
            x0 = rng.uniform(5.0, 40.0)
            setback = rng.uniform(3.0, 12.0)
            while x0 < length:
                lb, hb = rng.uniform(12.0, 40.0), rng.uniform(6.0, 20.0)
                y_front = y_rail + side * setback
                depth = 10.0
                xc = x0 + lb / 2
                yc = y_front + side * depth / 2 + float(scene.road_offset(xc))
                zc = float(scene.ground_at(xc)) + hb / 2
                yaw = float(scene.road_heading(xc))
                parts.append((np.array([[xc, yc, zc, depth, lb, hb, yaw]]), BUILDING))
                x0 += lb + rng.uniform(0.0, 12.0)
    n_signs = int(rng.integers(config.n_signs[0], config.n_signs[1] + 1))
    for _ in range(n_signs):
        side = -1.0 if rng.random() < 0.7 else 1.0
        x_sign = float(rng.uniform(15.0, 100.0))
        y_sign = (rails[0] if side < 0 else rails[1]) + side * 1.5
        y_sign += float(scene.road_offset(x_sign))
        g_sign = float(scene.ground_at(x_sign))
        size = rng.uniform(0.7, 1.2)
        bottom = rng.uniform(1.8, 2.4)
        plate = [x_sign, y_sign, g_sign + bottom + size / 2, size, 0.06, size, 0.0]
        post = [x_sign + 0.05, y_sign, g_sign + bottom / 2, 0.08, 0.08, bottom, 0.0]
        parts += [(np.array([plate]), SIGN), (np.array([post]), POLE)]
    if not parts:
        return Statics.empty()
    boxes = np.concatenate([b for b, _ in parts])
    kind = np.concatenate([np.full(len(b), k, dtype=np.int64) for b, k in parts])
    return Statics(boxes=boxes, kind=kind)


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
    scene = Scene(
        boxes=arr,
        velocity=ground_velocity(rng, arr[:, 6], config),
        ego_speed_mps=float(rng.uniform(*config.ego_speed_mps)),
        road_right_y=float(lo),
        road_left_y=float(hi),
        lane_width_m=lw,
        lane_origin_y=float(lo),
        sensor_height_m=height,
        source_frame=source_frame,
    )
    # The labels already hold the parked cars; only the roadside clutter is added.
    return replace(scene, statics=draw_statics(rng, scene, config))


def boxes_in_radar_view(
    boxes: npt.ArrayLike, max_range_m: float, fov_half_rad: float
) -> FloatArray:
    """Keep the boxes whose centre lies within range and inside the azimuth field of view."""
    arr = check_boxes(boxes)
    r = np.hypot(arr[:, 0], arr[:, 1])
    az = np.arctan2(arr[:, 1], arr[:, 0])
    keep = (arr[:, 0] > 0) & (r < max_range_m) & (np.abs(az) <= fov_half_rad)
    return arr[keep]


def radial_label_candidates() -> list[Path]:
    """Where the RADIal label CSV is looked for when no path is given, in order: the shared
    data folder beside the source checkout of this module (editable installs), then beside
    the current directory and its parents (a checkout that runs its tests on a non-editable
    install: ``<checkout>/../shared/data``)."""
    out = [Path(__file__).resolve().parents[2].parent / "shared" / "data" / RADIAL_LABELS_FILE]
    cwd = Path.cwd().resolve()
    for folder in (cwd, *cwd.parents):
        out.append(folder.parent / "shared" / "data" / RADIAL_LABELS_FILE)
    return list(dict.fromkeys(out))


def find_radial_labels(path: str | Path | None = None) -> Path | None:
    """Locate the RADIal 3D label CSV: ``path``, else $DEEPERRADAR_RADIAL_LABELS, else the
    first of ``radial_label_candidates()`` that exists. Returns None when none exists (an
    explicit path or variable that points nowhere is an error)."""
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
    return next((p for p in radial_label_candidates() if p.is_file()), None)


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
        raise ConfigError(f"split must be one of {SPLITS}, got {split!r}")
    ids = np.unique(np.asarray(frame_ids, dtype=np.int64))
    out: IntArray = ids[split_of_frame(ids) == split]
    return out
