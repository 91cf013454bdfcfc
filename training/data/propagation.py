"""Propagation effects on the radar returns: shadowing, multipath ghosts, ground bounce.

- **Occlusion**: a return loses ``loss_db`` for each car between the radar and it (a
  car at 77 GHz lets little through; what arrives is diffraction round its edges).
- **Mirror ghost** via the nearer guard rail, by image theory: the path radar -> rail ->
  car -> rail -> radar is as long as the distance to the car's mirror image, meets the
  rail twice (amplitude ``rail_reflection`` each) and spreads over the longer path, so the
  ghost is ``rho^2 (R / R_mirror)^2`` of the car in amplitude.
- **Double bounce** off the ego car's front, radar -> car -> ego -> car -> radar: at twice
  the range and Doppler; chaining the radar equation over the legs gives an amplitude
  ``sqrt(sigma_car sigma_ego) / (4 pi R^2)`` of the direct return.
- **Ground bounce** (two-ray): each return also travels via the road surface; the two
  paths interfere, so a target's power fades with range (``ground_bounce``).
- ``model="fixed"``: the earlier simulator's constant 0.3 and 0.25, for comparison.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from .boxes import box_corners, ray_box_intersect
from .scenes import Scene

FloatArray = npt.NDArray[np.float64]
ComplexArray = npt.NDArray[np.complex128]


@dataclass(frozen=True)
class GhostParams:
    """Ghost model (``"physical"`` or ``"fixed"``), the rail's amplitude reflection
    coefficient and the ego car's RCS (m^2) as the double bounce sees it."""

    model: str = "physical"
    rail_reflection: float = 0.5
    ego_rcs_m2: float = 5.0


def radial_velocity(points: FloatArray, velocity_xy: FloatArray) -> FloatArray:
    """Radial velocity (positive = receding) of points (K, 3) moving at (K, 2) relative to us."""
    los = points[:, :2] / np.maximum(np.linalg.norm(points, axis=1, keepdims=True), 1e-6)  # (K, 2)
    v_r: FloatArray = np.einsum("ki,ki->k", los, velocity_xy)
    return v_r


def occlusion(
    points: FloatArray, owner: npt.NDArray[np.int64], boxes: FloatArray, loss_db: float
) -> FloatArray:
    """Amplitude factor (K,): ``loss_db`` for each car between the radar and the point.

    ``owner`` (K,) is the car a point belongs to (it never shadows itself), -1 for none.
    """
    if len(points) == 0 or len(boxes) == 0:
        return np.ones(len(points))
    t, _ = ray_box_intersect(np.zeros(3), points, boxes)  # (K, M), t = 1 at the point
    own = owner >= 0
    t[np.flatnonzero(own), owner[own]] = np.inf
    n_shadow = (t < 0.999).sum(axis=1)  # (K,)
    out: FloatArray = 10.0 ** (-loss_db * n_shadow / 20.0)
    return out


def shadowing(points: FloatArray, boxes: FloatArray, loss_db: float) -> FloatArray:
    """``occlusion`` for points that belong to no car, testing only the points that lie
    behind a car's nearest corner and inside its azimuth extent (K, amplitude factor)."""
    out = np.ones(len(points))
    if len(points) == 0 or len(boxes) == 0:
        return out
    corners = box_corners(boxes)  # (M, 8, 3)
    az_c = np.arctan2(corners[..., 1], corners[..., 0])  # (M, 8)
    r_c = np.hypot(corners[..., 0], corners[..., 1]).min(axis=1)  # (M,)
    az = np.arctan2(points[:, 1], points[:, 0])  # (K,)
    r = np.hypot(points[:, 0], points[:, 1])
    behind = (
        (az[:, None] >= az_c.min(axis=1)[None])
        & (az[:, None] <= az_c.max(axis=1)[None])
        & (r[:, None] > r_c[None])
    ).any(axis=1)  # (K,)
    idx = np.flatnonzero(behind)
    if len(idx):
        no_owner = np.full(len(idx), -1, dtype=np.int64)
        out[idx] = occlusion(points[idx], no_owner, boxes, loss_db)
    return out


def ghosts(
    scene: Scene,
    pts: FloatArray,
    amp: ComplexArray,
    rel_v: FloatArray,
    rcs_total: FloatArray,
    params: GhostParams,
    level: float = 1.0,
) -> list[tuple[FloatArray, ComplexArray, FloatArray]]:
    """Mirror and double-bounce ghosts of car scatterers: (position (K, 3), amplitude (K,),
    radial velocity (K,)) each. ``pts`` (K, 3) with amplitudes ``amp``, velocities relative
    to the radar ``rel_v`` (K, 2) and their car's total RCS ``rcs_total`` (K,); ``level``
    scales both ghosts."""
    # The nearer rail (in town: the line of kerbside fronts), where it passes the point.
    offset = scene.road_offset(pts[:, 0])  # (K,)
    rails = np.array(scene.guardrail_y)[None, :] + offset[:, None]  # (K, 2)
    rail = rails[np.arange(len(pts)), np.argmin(np.abs(pts[:, 1:2] - rails), axis=1)]  # (K,)
    mirror = pts.copy()
    mirror[:, 1] = 2.0 * rail - pts[:, 1]
    mirror_v = rel_v * np.array([1.0, -1.0])
    r = np.linalg.norm(pts, axis=1)
    if params.model == "fixed":
        k_mirror, k_double = 0.3 * np.ones(len(pts)), 0.25 * np.ones(len(pts))
    else:
        # Image theory: the mirror path is |mirror| long and meets the rail twice.
        k_mirror = params.rail_reflection**2 * (r / np.linalg.norm(mirror, axis=1)) ** 2
        k_double = np.sqrt(rcs_total * params.ego_rcs_m2) / (4.0 * np.pi * r**2)
    return [
        (mirror, amp * k_mirror * level, radial_velocity(mirror, mirror_v)),
        (2.0 * pts, amp * k_double * level, 2.0 * radial_velocity(pts, rel_v)),
    ]


def ground_bounce(
    scene: Scene, points: FloatArray, wavelength_m: float, reflection: float
) -> ComplexArray:
    """Two-ray multipath factor (K,) on the amplitude of point scatterers above the ground.

    Each way, the wave arrives directly and once off the ground (image theory: the path
    from the image below the ground plane is longer by ``2 h_r h_t / R`` to first order);
    a grazing wave reflects with coefficient ``-reflection`` (phase reversal). Monostatic,
    so the one-way factor ``1 - rho exp(-j k d)`` applies twice: returns fade in and out
    with range (nulls where the path difference is a whole wavelength) by up to
    ``(1 + rho)^2`` and down to ``(1 - rho)^2``.
    """
    if reflection == 0 or len(points) == 0:
        return np.ones(len(points), dtype=np.complex128)
    ground_r = np.hypot(points[:, 0], points[:, 1])
    h_r = scene.sensor_height_m
    h_t = np.maximum(points[:, 2] - scene.ground_at(points[:, 0]), 0.02)  # above the ground
    direct = np.hypot(ground_r, h_t - h_r)
    image = np.hypot(ground_r, h_t + h_r)
    phase = np.exp(-2j * np.pi * (image - direct) / wavelength_m).astype(np.complex128)
    one_way: ComplexArray = 1.0 - reflection * phase
    out: ComplexArray = one_way * one_way
    return out
