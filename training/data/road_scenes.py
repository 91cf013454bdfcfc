"""Varied random scenes: highways, rural roads and urban junctions without a lateral grid.

Each scene is drawn as one of three kinds (``LayoutConfig.scene_mix``):

- **highway**: 4-6 lanes 3.25-3.75 m wide, gentle curvature, guard rails;
- **rural**: two lanes 2.75-3.5 m wide, curves down to ~150 m radius, no parking strip;
- **urban**: 2-4 lanes 2.75-3.5 m wide, no rails, a junction ahead with crossing and
  turning cars, parked cars along the kerb, parallel or at an angle (echelon parking).

In every kind the ego sits off its lane centre (drivers wander, lanes differ in width),
heads a little off the road's direction, and the ground has a grade against the radar's
axis (road grade and the ego's pitch), so box elevations depend on the range, not on the
car's size alone; box heights come from a mix of body types. Cars follow their lane's
curve with a small heading noise; a few change lanes. Ranges are drawn from a density
that rises to ~40 m and falls beyond (the shape of RADIal's labelled cars, which a
camera-confirmed labelling has at all ranges up to ~100 m). ``scene_stats`` measures the
result against RADIal's labels.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import replace

import numpy as np
import numpy.typing as npt

from .boxes import box_corners, check_boxes, wrap_angle
from .scenes import LayoutConfig, Scene, draw_statics

FloatArray = npt.NDArray[np.float64]
Drawer = Callable[[np.random.Generator], FloatArray]  # draws one candidate box (7,)

KINDS = ("highway", "rural", "urban")
_PARKED_ANGLES_RAD = np.radians([0.0, 45.0, 60.0, 90.0])  # parallel and echelon parking


def car_sizes(rng: np.random.Generator, n: int) -> FloatArray:
    """Car sizes (w, l, h), shape (n, 3): small cars, saloons, SUVs and vans."""
    kind = rng.choice(4, size=n, p=[0.2, 0.45, 0.25, 0.1])
    w_mu = np.array([1.7, 1.82, 1.9, 2.0])[kind]
    l_mu = np.array([3.9, 4.6, 4.7, 5.3])[kind]
    h_mu = np.array([1.48, 1.45, 1.7, 2.05])[kind]
    w = rng.normal(w_mu, 0.07)
    l = rng.normal(l_mu, 0.22)
    h = rng.normal(h_mu, 0.08)
    return np.stack([np.clip(w, 1.55, 2.3), np.clip(l, 3.4, 6.0), np.clip(h, 1.3, 2.5)], axis=1)


def draw_range(rng: np.random.Generator, lo: float, hi: float) -> float:
    """A forward distance in [lo, hi] from a density rising to ~55 m and falling beyond."""
    return float(np.clip(rng.triangular(lo, min(max(40.0, lo), hi), hi), lo, hi))


def _road(rng: np.random.Generator, kind: str, config: LayoutConfig) -> dict[str, float | int]:
    """Lane width, lane counts, the ego's lane and offset, curvature, heading and grade."""
    if kind == "highway":
        lw, n_lanes, n_same = rng.uniform(3.25, 3.75), int(rng.choice([4, 6])), 0
        kappa = rng.normal(0.0, 1.0 / 2500.0)
    elif kind == "rural":
        lw, n_lanes, n_same = rng.uniform(2.75, 3.5), 2, 1
        kappa = float(np.clip(rng.normal(0.0, 1.0 / 700.0), -1 / 150.0, 1 / 150.0))
    else:
        lw, n_lanes = rng.uniform(2.75, 3.5), int(rng.choice([2, 4]))
        n_same = 0
        kappa = rng.normal(0.0, 1.0 / 1500.0)
    n_same = n_same or n_lanes // 2  # right-hand traffic: the right half drives our way
    return {
        "lane_width": float(lw),
        "n_lanes": n_lanes,
        "n_same": n_same,
        "ego_lane": int(rng.integers(0, n_same)),
        "ego_offset": float(np.clip(rng.normal(0.0, 0.3), -0.6 * lw / 2, 0.6 * lw / 2)),
        "kappa": float(kappa),
        "heading": float(rng.normal(0.0, np.radians(1.0))),
        "slope": float(np.clip(rng.normal(0.0, 0.01), -0.04, 0.04)),
        "height": float(config.sensor_height_m + rng.uniform(-0.1, 0.1)),
    }


def _overlaps(box: FloatArray, others: list[FloatArray], margin: float = 0.6) -> bool:
    """Whether the ground footprint of ``box`` (grown by ``margin``) meets any of ``others``
    (separating-axis test on the rectangles)."""
    if not others:
        return False
    arr = np.array(others)
    grown = box.copy()
    grown[3:5] += margin
    a = box_corners(grown[None])[0, :4, :2]  # (4, 2)
    b = box_corners(arr)[:, :4, :2]  # (N, 4, 2)
    sep = np.zeros(len(arr), dtype=bool)
    for yaw in (box[6], *arr[:, 6]):
        for ang in (yaw, yaw + np.pi / 2):
            axis = np.array([np.cos(ang), np.sin(ang)])
            pa, pb = a @ axis, b @ axis  # (4,), (N, 4)
            sep |= (pa.max() < pb.min(axis=1)) | (pb.max(axis=1) < pa.min())
    return not bool(sep.all())


def _fits(box: FloatArray, boxes: list[FloatArray], fov_half_rad: float, far: float) -> bool:
    """Every corner in front, inside the field of view and range, and clear of ``boxes``."""
    corners = box_corners(box[None])[0]  # (8, 3)
    if corners[:, 0].min() <= 0.5:
        return False
    if np.abs(np.arctan2(corners[:, 1], corners[:, 0])).max() > fov_half_rad:
        return False
    if np.hypot(corners[:, 0], corners[:, 1]).max() > far:
        return False
    return not _overlaps(box, boxes)


def _place(
    rng: np.random.Generator,
    draw: Drawer,
    n_target: int,
    boxes: list[FloatArray],
    fov_half_rad: float,
    far: float,
) -> list[FloatArray]:
    """Draw boxes with ``draw(rng)`` until ``n_target`` fit (or tries run out)."""
    placed: list[FloatArray] = []
    for _ in range(40 * max(n_target, 1)):
        if len(placed) >= n_target:
            break
        box = draw(rng)
        if _fits(box, boxes, fov_half_rad, far):
            boxes.append(box)
            placed.append(box)
    return placed


def _lane_car(
    scene: Scene, road: dict[str, float | int], config: LayoutConfig, far: float
) -> Drawer:
    """A drawer of cars in the lanes: along their lane's curve, some changing lanes."""
    lw, n_lanes, n_same = road["lane_width"], int(road["n_lanes"]), int(road["n_same"])

    # Most cars seen ahead drive in the ego's lane or beside it (RADIal's azimuths).
    gap = np.abs(np.arange(n_lanes) - int(road["ego_lane"]))
    p_lane = np.where(gap == 0, 3.0, np.where(gap == 1, 1.5, 1.0))
    p_lane /= p_lane.sum()

    def draw(rng: np.random.Generator) -> FloatArray:
        lane = int(rng.choice(n_lanes, p=p_lane))
        w, l, h = car_sizes(rng, 1)[0]
        x = draw_range(rng, config.min_range_m + l / 2, far - l / 2)
        lat = scene.road_right_y + (lane + 0.5) * lw + rng.normal(0.0, 0.3)
        change = rng.random() < 0.06  # a lane change: off the lane line, turned towards it
        if change:
            lat += rng.choice([-1.0, 1.0]) * rng.uniform(0.3, 0.5) * lw
        y = lat + float(scene.road_offset(x))
        yaw = float(scene.road_heading(x)) + rng.normal(0.0, np.radians(1.5))
        if change:
            yaw += rng.choice([-1.0, 1.0]) * rng.uniform(np.radians(3.0), np.radians(12.0))
        if lane >= n_same:
            yaw += np.pi
        z = float(scene.ground_at(x)) + h / 2 + rng.normal(0.0, 0.05)
        return np.array([x, y, z, w, l, h, float(wrap_angle(yaw))])

    return draw


def _junction_car(scene: Scene, x_j: float, cross_yaw: float) -> Drawer:
    """A drawer of crossing and turning cars at a junction ``x_j`` ahead whose road runs at
    ``cross_yaw``."""

    def draw(rng: np.random.Generator) -> FloatArray:
        w, l, h = car_sizes(rng, 1)[0]
        if rng.random() < 0.7:  # crossing: in a lane of the side road
            s = rng.uniform(-35.0, 35.0)
            lane_off = rng.choice([-1.0, 1.0]) * rng.uniform(1.2, 2.2)
            x = x_j + s * np.cos(cross_yaw) - lane_off * np.sin(cross_yaw)
            y = float(scene.road_offset(x_j)) + s * np.sin(cross_yaw) + lane_off * np.cos(cross_yaw)
            yaw = cross_yaw + (0.0 if lane_off < 0 else np.pi) + rng.normal(0.0, np.radians(3.0))
        else:  # turning: inside the junction, between the two directions
            x = x_j + rng.uniform(-6.0, 6.0)
            y = float(scene.road_offset(x)) + rng.uniform(-6.0, 6.0)
            yaw = rng.uniform(0.0, cross_yaw) + (np.pi if rng.random() < 0.5 else 0.0)
        z = float(scene.ground_at(x)) + h / 2 + rng.normal(0.0, 0.05)
        return np.array([x, y, z, w, l, h, float(wrap_angle(yaw))])

    return draw


def _parked_car(
    scene: Scene, config: LayoutConfig, far: float, angle: float, width: float
) -> Drawer:
    """A drawer of parked cars in the strip on the right, at ``angle`` to the kerb."""

    def draw(rng: np.random.Generator) -> FloatArray:
        w, l, h = car_sizes(rng, 1)[0]
        x = draw_range(rng, config.min_range_m + l / 2, far - l / 2)
        a = angle + rng.normal(0.0, np.radians(3.0))
        depth = abs(l * np.sin(a)) + abs(w * np.cos(a))  # across the strip
        lat = scene.road_right_y - width + depth / 2 + rng.uniform(0.0, 0.3)
        yaw = float(scene.road_heading(x)) + a + (np.pi if rng.random() < 0.3 else 0.0)
        z = float(scene.ground_at(x)) + h / 2 + rng.normal(0.0, 0.05)
        return np.array([x, lat + float(scene.road_offset(x)), z, w, l, h, float(wrap_angle(yaw))])

    return draw


def varied_scene(
    rng: np.random.Generator, config: LayoutConfig, fov_half_rad: float, max_range_m: float
) -> Scene:
    """One random highway, rural or urban scene (see the module doc)."""
    mix = np.asarray(config.scene_mix, dtype=np.float64)
    kind = KINDS[int(rng.choice(3, p=mix / mix.sum()))]
    road = _road(rng, kind, config)
    lw, n_lanes = float(road["lane_width"]), int(road["n_lanes"])
    # The ego's lateral place: its lane's centre plus its offset, measured from the right edge.
    ego_lat = (int(road["ego_lane"]) + 0.5) * lw + float(road["ego_offset"])
    right = -ego_lat
    scene = Scene(
        boxes=np.zeros((0, 7)),
        velocity=np.zeros((0, 2)),
        ego_speed_mps=float(rng.uniform(*config.ego_speed_mps)) * (0.6 if kind == "urban" else 1),
        road_right_y=right,
        road_left_y=right + n_lanes * lw,
        lane_width_m=lw,
        lane_origin_y=right,
        sensor_height_m=float(road["height"]),
        road_heading_rad=float(road["heading"]),
        road_curvature_per_m=float(road["kappa"]),
        ground_slope=float(road["slope"]),
        has_rails=kind != "urban",
    )
    far = min(config.max_range_m, max_range_m)
    n_target = int(rng.integers(config.n_cars[0], config.n_cars[1] + 1))
    boxes: list[FloatArray] = []
    n_cross = 0
    if kind == "urban" and n_target > 0:
        x_j = rng.uniform(15.0, 70.0)
        cross_yaw = float(scene.road_heading(x_j)) + rng.normal(np.pi / 2, np.radians(15.0))
        n_cross = int(rng.integers(0, max(1, n_target // 3) + 1))
        _place(rng, _junction_car(scene, x_j, cross_yaw), n_cross, boxes, fov_half_rad, far)
    _place(rng, _lane_car(scene, road, config, far), n_target - n_cross, boxes, fov_half_rad, far)
    parking = kind != "rural" and rng.random() < config.parking_probability
    parked: list[FloatArray] = []
    if parking:
        angle = float(rng.choice(_PARKED_ANGLES_RAD, p=[0.7, 0.1, 0.1, 0.1]))
        width = 2.5 if angle == 0 else 5.0
        scene = replace(scene, parking_width_m=width)
        n_parked = int(rng.integers(config.n_parked[0], config.n_parked[1] + 1))
        drawer = _parked_car(scene, config, far, angle, width)
        parked = _place(rng, drawer, n_parked, boxes, fov_half_rad, far)
    arr = check_boxes(np.array(boxes).reshape(-1, 7))
    speeds = rng.uniform(*config.car_speed_mps, size=len(arr))
    if kind == "urban":
        speeds = speeds * 0.6
    velocity = np.stack([speeds * np.cos(arr[:, 6]), speeds * np.sin(arr[:, 6])], axis=1)
    velocity[len(arr) - len(parked) :] = 0.0  # the parked cars were placed last
    scene = replace(scene, boxes=arr, velocity=velocity)
    building = config.building_probability * (1.6 if kind == "urban" else 0.6)
    statics_cfg = replace(config, building_probability=min(1.0, building))
    return replace(scene, statics=draw_statics(rng, scene, statics_cfg))
