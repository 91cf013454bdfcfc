"""Multi-beam LiDAR: ray casting against the ground and the car boxes, and its polar pillars.

The scanner (mounted ``position_m`` from the radar) fires ``n_beams`` elevation beams at
``n_columns`` azimuths over its horizontal field of view. Each ray stops at the nearest car
box, roadside object (pole, sign, guard rail, building front; ``raycast.nearest_hits``) or the
ground plane. A return is
kept when its received power -- reflectivity x incidence x two-way atmospheric transmission
/ R^2 -- clears the detection threshold that sets the clear-air maximum range, and when it
survives random dropout; fog therefore shortens the reach. Range noise is Gaussian.
Points come back in the radar frame as float32 (P, 4): x, y, z, intensity.

``polar_pillars`` bins points onto the radar profile's RA grid (sin-uniform azimuth bins,
range bins of the profile) for the network.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from deeperradar.hwconfig.errors import ConfigError, DataError
from deeperradar.hwconfig.profile import Profile

from .boxes import box_axes, check_boxes
from .raycast import nearest_hits
from .scenes import Scene
from .weather import Weather

FloatArray = npt.NDArray[np.float64]

N_PILLAR_CHANNELS = 4
PILLAR_CHANNELS = ("log1p_count", "max_z", "mean_z", "mean_intensity")
_REF_REFLECTIVITY = 0.1  # a 10 % target is just detected at max_range_m in clear air


@dataclass(frozen=True)
class LidarConfig:
    """Geometry and imperfections of the scanner."""

    n_beams: int = 32
    elevation_deg: tuple[float, float] = (-15.0, 3.0)
    n_columns: int = 360
    azimuth_fov_deg: float = 40.0
    position_m: tuple[float, float, float] = (0.0, 0.0, 0.9)
    max_range_m: float = 120.0
    range_noise_m: float = 0.03
    dropout: float = 0.05

    def __post_init__(self) -> None:
        if self.n_beams < 1 or self.n_columns < 1:
            raise ConfigError(
                f"LidarConfig needs n_beams, n_columns >= 1, got {self.n_beams}, {self.n_columns}"
            )
        lo, hi = self.elevation_deg
        if not -90 < lo <= hi < 90:
            raise ConfigError(
                f"LidarConfig.elevation_deg must be (lo, hi) in (-90, 90), got {self.elevation_deg}"
            )
        if not 0 < self.azimuth_fov_deg <= 180 or self.max_range_m <= 0:
            raise ConfigError("LidarConfig needs 0 < azimuth_fov_deg <= 180 and max_range_m > 0")
        if not 0 <= self.dropout < 1 or self.range_noise_m < 0:
            raise ConfigError("LidarConfig needs 0 <= dropout < 1 and range_noise_m >= 0")


def beam_directions(config: LidarConfig) -> FloatArray:
    """Unit ray directions in the radar frame, shape (n_beams * n_columns, 3)."""
    el = np.radians(np.linspace(*config.elevation_deg, config.n_beams))  # (B,)
    fov = math.radians(config.azimuth_fov_deg)
    az = np.linspace(-fov, fov, config.n_columns)  # (A,)
    ee, aa = np.meshgrid(el, az, indexing="ij")  # (B, A)
    d = np.stack([np.cos(ee) * np.cos(aa), np.cos(ee) * np.sin(aa), np.sin(ee)], axis=-1)
    return d.reshape(-1, 3)  # (B*A, 3)


# Reflectivity per static kind (POLE, SIGN, BUILDING, RAIL): signs are retro-reflective.
_STATIC_REFLECTIVITY = np.array([0.3, 0.9, 0.25, 0.5])


def _face_normals(
    boxes: FloatArray, idx: npt.NDArray[np.int64], face: npt.NDArray[np.int64]
) -> FloatArray:
    """Outward normal (N, 3) of face ``face`` (N,) of box ``idx`` (N,)."""
    axes = box_axes(boxes)  # (S, 3, 3)
    f = np.maximum(face, 0)
    sign = np.where(f % 2 == 0, 1.0, -1.0)
    out: FloatArray = axes[idx, f // 2, :] * sign[:, None]
    return out


ROAD_REFLECTIVITY = 0.12  # dry asphalt at the near infrared


def scan_lidar(
    scene: Scene,
    config: LidarConfig,
    weather: Weather,
    rng: np.random.Generator,
    road_reflectivity: float = ROAD_REFLECTIVITY,
) -> npt.NDArray[np.float32]:
    """Simulated point cloud of the scene, float32 (P, 4): x, y, z, intensity.

    ``road_reflectivity``: the paved road's (a wet road returns less, ``condition_lidar``)."""
    origin = np.asarray(config.position_m, dtype=np.float64)
    d = beam_directions(config)  # (N, 3) unit
    n = d.shape[0]
    t = np.full(n, np.inf)
    refl = np.zeros(n)
    cos_inc = np.ones(n)

    # The ground plane z = ground_z + slope x; the paved area follows the road's curve.
    dz = d[:, 2] - scene.ground_slope * d[:, 0]
    down = dz < -1e-6
    g0 = scene.ground_z + scene.ground_slope * origin[0] - origin[2]
    t_ground = g0 / np.where(down, dz, -1.0)
    t = np.where(down, t_ground, t)
    gy = origin[1] + t * d[:, 1]
    gx = origin[0] + np.where(down, t, 0.0) * d[:, 0]
    gy = np.where(down, scene.lateral(gx, np.where(down, gy, 0.0)), gy)
    on_road = (gy >= scene.paved_right_y) & (gy <= scene.road_left_y)
    refl[:] = np.where(on_road, road_reflectivity, 0.3) * rng.uniform(0.8, 1.2, n)
    cos_inc = np.where(down, -dz / np.hypot(1.0, scene.ground_slope), 1.0)

    st = scene.statics
    if len(st):
        t_st, idx, face_st = nearest_hits(origin, d, st.boxes)
        hit_st = t_st < t
        t = np.where(hit_st, t_st, t)
        refl = np.where(hit_st, _STATIC_REFLECTIVITY[st.kind[np.maximum(idx, 0)]], refl)
        normal_st = _face_normals(st.boxes, np.maximum(idx, 0), face_st)  # (N, 3)
        cos_inc = np.where(hit_st, np.abs(np.einsum("ni,ni->n", normal_st, d)), cos_inc)

    boxes = check_boxes(scene.boxes)
    if len(boxes):
        t_hit, nearest, f = nearest_hits(origin, d, boxes)  # (N,) each
        nearest = np.maximum(nearest, 0)  # misses (-1) are masked by ``hit``
        hit = t_hit < t
        car_refl = rng.uniform(0.3, 0.8, len(boxes))
        t = np.where(hit, t_hit, t)
        refl = np.where(hit, car_refl[nearest], refl)
        yaw = boxes[nearest, 6]
        axis = np.where(f // 2 == 0, 0.0, np.pi / 2)
        normal = np.stack([np.cos(yaw + axis), np.sin(yaw + axis), np.zeros(n)], axis=1)  # (N, 3)
        normal[f // 2 == 2] = [0.0, 0.0, 1.0]
        cos_inc = np.where(hit, np.abs(np.einsum("ni,ni->n", normal, d)), cos_inc)

    r = np.where(np.isfinite(t), t, config.max_range_m * 10.0)
    power = (
        refl * np.maximum(cos_inc, 0.05) * weather.lidar_transmission(r) / np.maximum(r, 0.5) ** 2
    )
    threshold = _REF_REFLECTIVITY / config.max_range_m**2
    keep = np.isfinite(t) & (power >= threshold) & (r <= config.max_range_m)
    keep &= rng.random(n) >= config.dropout + weather.lidar_extra_dropout
    r_noisy = r + rng.normal(0.0, config.range_noise_m, n)
    pts = origin + r_noisy[keep, None] * d[keep]  # (P, 3)
    intensity = np.clip(refl[keep] * cos_inc[keep], 0.0, 1.0)
    if weather.rain > 0:
        # Rain drops: spurious near returns with low intensity.
        n_drop = int(rng.poisson(200 * weather.rain))
        idx = rng.integers(0, n, n_drop)
        near = origin + rng.uniform(1.0, 8.0, (n_drop, 1)) * d[idx]
        pts = np.concatenate([pts, near])
        intensity = np.concatenate([intensity, rng.uniform(0.0, 0.05, n_drop)])
    out = np.concatenate([pts, intensity[:, None]], axis=1).astype(np.float32)  # (P, 4)
    return out


def polar_pillars(points: npt.ArrayLike, profile: Profile) -> npt.NDArray[np.float32]:
    """Polar pillar grid on the profile's RA grid, float32 (C, n_angle, n_range), C = 4.

    Channels (``PILLAR_CHANNELS``): log(1 + points per cell), max z, mean z, mean intensity;
    empty cells are 0. A point falls in the nearest azimuth bin (in sin(theta), as the grid
    is sin-uniform) and the nearest range bin of its ground range; points outside the grid
    are dropped.
    """
    p = np.asarray(points, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] < 4:
        raise DataError(f"points must be (P, 4) x, y, z, intensity, got shape {p.shape}")
    n_a, n_r = profile.n_angle, profile.n_range
    grid = np.zeros((N_PILLAR_CHANNELS, n_a, n_r), dtype=np.float32)
    if len(p) == 0:
        return grid
    s_max = math.sin(float(np.max(np.abs(profile.angles))))
    rho = np.hypot(p[:, 0], p[:, 1])
    sin_az = p[:, 1] / np.maximum(rho, 1e-9)
    ai = np.rint((sin_az + s_max) / (2 * s_max) * (n_a - 1)).astype(np.int64)
    ri = np.rint(rho / profile.range_bin_m).astype(np.int64)
    ok = (p[:, 0] > 0) & (ai >= 0) & (ai < n_a) & (ri >= 0) & (ri < n_r)
    cell = ai[ok] * n_r + ri[ok]  # flat (angle, range) index
    z, inten = p[ok, 2], p[ok, 3]
    count = np.bincount(cell, minlength=n_a * n_r)
    sum_z = np.bincount(cell, weights=z, minlength=n_a * n_r)
    sum_i = np.bincount(cell, weights=inten, minlength=n_a * n_r)
    max_z = np.full(n_a * n_r, -np.inf)
    np.maximum.at(max_z, cell, z)
    occupied = count > 0
    safe = np.maximum(count, 1)
    grid[0] = np.log1p(count).reshape(n_a, n_r)
    grid[1] = np.where(occupied, max_z, 0.0).reshape(n_a, n_r)
    grid[2] = (sum_z / safe).reshape(n_a, n_r)
    grid[3] = (sum_i / safe).reshape(n_a, n_r)
    return grid
