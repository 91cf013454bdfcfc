"""Which labelled cars some sensor could observe, and so which to ignore in the evaluation.

A car is *unobservable* (KITTI's DontCare) when all three fail:

- **LiDAR**: no point of the scan falls inside its box (grown by ``LIDAR_MARGIN_M``);
- **radar**: no line of sight from the radar to any of its surface points (a grid on its
  four sides and its roof): every ray meets another car or a roadside object first, or
  the car's own body (its far sides);
- **camera**: no surface point that is in the image and in the camera's line of sight.

The radar's returns from behind a car (diffraction, ``occlusion_loss_db``) are weak and
are not counted as sight. ``ignore_flags`` is what ``SyntheticDataset`` puts into each
``Sample.ignore``; the evaluation (``eval.ap``, ``ignored="dontcare"``) honours it.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from .boxes import box_axes, half_extents, points_in_boxes, ray_box_intersect
from .camera import CameraConfig, project_points
from .scenes import Scene

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]

LIDAR_MARGIN_M = 0.1
_GRID = np.array([-0.8, 0.0, 0.8])  # along each side, as a fraction of the half extent
_BLOCKED_T = 0.999  # a hit nearer than the point itself (t = 1 on the surface)


def surface_points(boxes: FloatArray) -> FloatArray:
    """Sample points on each box's four sides and roof, (M, K, 3) in the radar frame."""
    u, v = np.meshgrid(_GRID, _GRID, indexing="ij")
    u, v = u.ravel(), v.ravel()  # (9,) coordinates on a face
    one = np.ones_like(u)
    faces = [
        np.stack([one, u, v], axis=1),  # front (+l)
        np.stack([-one, u, v], axis=1),  # back
        np.stack([u, one, v], axis=1),  # left (+w)
        np.stack([u, -one, v], axis=1),  # right
        np.stack([u, v, one], axis=1),  # roof
    ]
    local = np.concatenate(faces)  # (45, 3) in half extents, (l, w, h)
    scaled = local[None] * half_extents(boxes)[:, None, :]  # (M, 45, 3)
    world: FloatArray = boxes[:, None, :3] + np.einsum("mkj,mji->mki", scaled, box_axes(boxes))
    return world


def line_of_sight(origin: npt.ArrayLike, boxes: FloatArray, blockers: FloatArray) -> BoolArray:
    """Per surface point (M, K), whether the ray from ``origin`` reaches it unblocked by any
    of ``blockers`` (N, 7), which should hold ``boxes`` themselves (a car hides its back)."""
    o = np.asarray(origin, dtype=np.float64)
    pts = surface_points(boxes)  # (M, K, 3)
    m, k = pts.shape[:2]
    if m == 0:
        return np.zeros((0, k), dtype=bool)
    t, _ = ray_box_intersect(o, pts.reshape(-1, 3) - o, blockers)  # (M K, N)
    clear: BoolArray = (t >= _BLOCKED_T).all(axis=1).reshape(m, k)
    return clear


def observability(
    scene: Scene, lidar_points: npt.ArrayLike, camera: CameraConfig
) -> dict[str, BoolArray]:
    """Per car (M,): ``lidar`` (a scan point inside), ``radar`` and ``camera`` (line of sight
    to some surface point; for the camera, one inside the image)."""
    boxes = scene.boxes
    m = len(boxes)
    if m == 0:
        empty = np.zeros(0, dtype=bool)
        return {"lidar": empty, "radar": empty, "camera": empty}
    blockers = np.concatenate([boxes, scene.statics.boxes]) if len(scene.statics) else boxes
    pts = np.asarray(lidar_points, dtype=np.float64).reshape(-1, 4)[:, :3]
    lidar: BoolArray = np.zeros(m, dtype=bool)
    if len(pts):
        lidar = np.asarray(points_in_boxes(pts, boxes, LIDAR_MARGIN_M).any(axis=0), dtype=bool)
    radar: BoolArray = np.asarray(line_of_sight(np.zeros(3), boxes, blockers).any(axis=1))
    cam_clear = line_of_sight(np.asarray(camera.position_m), boxes, blockers)  # (M, K)
    uv, depth = project_points(surface_points(boxes), camera)  # (M, K, 2), (M, K)
    in_image = (
        (depth > 0.1)
        & (uv[..., 0] >= 0)
        & (uv[..., 0] < camera.width)
        & (uv[..., 1] >= 0)
        & (uv[..., 1] < camera.height)
    )
    camera_seen: BoolArray = np.asarray((cam_clear & in_image).any(axis=1), dtype=bool)
    return {"lidar": lidar, "radar": radar, "camera": camera_seen}


def ignore_flags(scene: Scene, lidar_points: npt.ArrayLike, camera: CameraConfig) -> BoolArray:
    """True for each car (M,) that no sensor could observe."""
    seen = observability(scene, lidar_points, camera)
    out: BoolArray = ~(seen["lidar"] | seen["radar"] | seen["camera"])
    return out
