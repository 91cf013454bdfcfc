"""Random scene layouts: the varied roads of ``road_scenes`` or the earlier straight highway.

``random_scene`` is what the synthetic dataset draws from; ``LayoutConfig.kind`` picks the
generator. The scene types and the roadside objects live in ``scenes``.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import numpy.typing as npt

from .boxes import box_corners, check_boxes, wrap_angle
from .road_scenes import varied_scene
from .scenes import LayoutConfig, Scene, draw_statics, ground_velocity

FloatArray = npt.NDArray[np.float64]


def random_scene(
    rng: np.random.Generator,
    config: LayoutConfig,
    fov_half_rad: float,
    max_range_m: float,
) -> Scene:
    """Random cars, every corner inside +-``fov_half_rad`` and within range: the varied
    scenes of ``road_scenes`` or, for ``config.kind == "highway"``, straight lanes."""
    if config.kind != "highway":
        return varied_scene(rng, config, fov_half_rad, max_range_m)
    return highway_scene(rng, config, fov_half_rad, max_range_m)


def highway_scene(
    rng: np.random.Generator,
    config: LayoutConfig,
    fov_half_rad: float,
    max_range_m: float,
) -> Scene:
    """The earlier generator: straight 3.5 m lanes, the radar on a lane centre, headings
    along the road, and maybe a parking strip on the right."""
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
        if _fits(box, boxes, fov_half_rad, far):
            boxes.append(box)
    arr = check_boxes(np.array(boxes).reshape(-1, 7))
    scene = Scene(
        boxes=arr,
        velocity=ground_velocity(rng, arr[:, 6], config),
        ego_speed_mps=float(rng.uniform(*config.ego_speed_mps)),
        road_right_y=float(lane_y[0] - lw / 2),
        road_left_y=float(lane_y[-1] + lw / 2),
        lane_width_m=lw,
        lane_origin_y=float(lane_y[0] - lw / 2),
        sensor_height_m=config.sensor_height_m,
    )
    # Drawn after the moving traffic, so the cars in lanes do not depend on these knobs.
    scene = _add_parking(rng, scene, config, fov_half_rad, far)
    return replace(scene, statics=draw_statics(rng, scene, config))


def _fits(box: FloatArray, boxes: list[FloatArray], fov_half_rad: float, far: float) -> bool:
    """Every corner in front, inside the field of view and range, and clear of ``boxes``."""
    corners = box_corners(box[None])[0]  # (8, 3)
    az = np.arctan2(corners[:, 1], corners[:, 0])
    if corners[:, 0].min() <= 0 or np.abs(az).max() > fov_half_rad:
        return False
    if np.hypot(corners[:, 0], corners[:, 1]).max() > far:
        return False
    return not any(
        np.hypot(*(b[:2] - box[:2])) < (b[4] + box[4]) / 2 + 1.5 and abs(b[1] - box[1]) < 2.2
        for b in boxes
    )


def _add_parking(
    rng: np.random.Generator, scene: Scene, config: LayoutConfig, fov_half_rad: float, far: float
) -> Scene:
    """Maybe a parking strip on the right with parked cars (labelled, zero ground speed)."""
    if rng.random() >= config.parking_probability:
        return scene
    width = 2.5
    n_target = int(rng.integers(config.n_parked[0], config.n_parked[1] + 1))
    boxes: list[FloatArray] = list(scene.boxes)
    parked: list[FloatArray] = []
    for _ in range(40 * max(n_target, 1)):
        if len(parked) >= n_target:
            break
        w, l, h = _car_sizes(rng, 1)[0]
        x = rng.uniform(config.min_range_m + l / 2, far - l / 2)
        y = scene.road_right_y - width / 2 + rng.normal(0.0, 0.1)
        yaw = rng.normal(0.0, 0.03) + (np.pi if rng.random() < 0.2 else 0.0)
        box = np.array([x, y, -scene.sensor_height_m + h / 2, w, l, h, wrap_angle(yaw)])
        if _fits(box, boxes, fov_half_rad, far):
            boxes.append(box)
            parked.append(box)
    arr = np.concatenate([scene.boxes, np.array(parked).reshape(-1, 7)])
    velocity = np.concatenate([scene.velocity, np.zeros((len(parked), 2))])
    return replace(scene, boxes=arr, velocity=velocity, parking_width_m=width)


def _car_sizes(rng: np.random.Generator, n: int) -> FloatArray:
    """Car sizes (w, l, h), shape (n, 3): mostly saloons, some vans."""
    van = rng.random(n) < 0.15
    w = np.where(van, rng.normal(2.0, 0.08, n), rng.normal(1.85, 0.08, n))
    l = np.where(van, rng.normal(5.3, 0.3, n), rng.normal(4.55, 0.25, n))
    h = np.where(van, rng.normal(2.1, 0.15, n), rng.normal(1.55, 0.08, n))
    return np.stack([np.clip(w, 1.6, 2.3), np.clip(l, 3.6, 6.0), np.clip(h, 1.3, 2.5)], axis=1)
