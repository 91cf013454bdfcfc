"""Pinhole camera: projection of points and boxes, and a ray-cast render of a scene.

Intrinsics follow RADIal's published front camera (1920 x 1080, fx 1845.4, fy 1788.7,
principal point (855.8, 607.3)), scaled to the output width and centre-cropped to the output
height; lens distortion is left out. The camera sits ``position_m`` from the radar (slightly
above it by default) and looks along +x. Camera axes: u to the right (-y), v down (-z).
The render casts one ray per pixel against the ground, the roadside objects (poles, signs,
guard rails, building fronts with windows), the car boxes and a far skyline: textured road
with lane markings and the parking strip, grass, buildings, sky, cars with shaded faces,
windows and wheels; then fog (contrast loss with depth), a condition's night or rain
(``condition_camera``) and sensor noise.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from deeperradar.hwconfig.errors import ConfigError

from .boxes import box_axes, box_corners, check_boxes
from .condition_camera import apply_condition
from .conditions import Condition
from .raycast import nearest_hits
from .scenes import BUILDING, POLE, RAIL, SIGN, Scene
from .weather import Weather

FloatArray = npt.NDArray[np.float64]

_REF_SIZE = (1920, 1080)
_REF_K = (1845.41929, 1788.69210, 855.802458, 607.342667)  # fx, fy, cx, cy
_SKYLINE_X_M = 160.0
_SUN = np.array([0.45, -0.35, 0.82]) / np.linalg.norm([0.45, -0.35, 0.82])
_FOG_RGB = np.array([200.0, 203.0, 208.0])
_MAX_DEPTH_M = 1000.0


@dataclass(frozen=True)
class CameraConfig:
    """Image size, mounting and sensor noise of the pinhole camera."""

    width: int = 256
    height: int = 128
    position_m: tuple[float, float, float] = (0.0, 0.0, 0.45)
    noise_std: float = 3.0

    def __post_init__(self) -> None:
        if self.width < 16 or self.height < 16:
            raise ConfigError(
                f"CameraConfig image must be at least 16 x 16, got {self.width} x {self.height}"
            )
        if self.noise_std < 0:
            raise ConfigError(f"CameraConfig.noise_std must be >= 0, got {self.noise_std}")

    @property
    def intrinsics(self) -> tuple[float, float, float, float]:
        """(fx, fy, cx, cy) in output pixels: RADIal's, scaled to the width, cropped to height."""
        s = self.width / _REF_SIZE[0]
        fx, fy, cx, cy = (k * s for k in _REF_K)
        cy -= (_REF_SIZE[1] * s - self.height) / 2.0
        return fx, fy, cx, cy

    @property
    def half_fov_rad(self) -> float:
        """Largest azimuth that is inside the image on both sides."""
        fx, _, cx, _ = self.intrinsics
        return math.atan(min(cx, self.width - cx) / fx)


def project_points(points: npt.ArrayLike, config: CameraConfig) -> tuple[FloatArray, FloatArray]:
    """Radar-frame points (P, 3) -> pixel coordinates (P, 2) (u, v) and depth along x (P,)."""
    p = np.asarray(points, dtype=np.float64)[..., :3] - np.asarray(config.position_m)
    fx, fy, cx, cy = config.intrinsics
    depth = p[..., 0]
    with np.errstate(divide="ignore", invalid="ignore"):
        u = cx - fx * p[..., 1] / depth
        v = cy - fy * p[..., 2] / depth
    return np.stack([u, v], axis=-1), depth


def project_boxes(
    boxes: npt.ArrayLike, config: CameraConfig
) -> tuple[FloatArray, npt.NDArray[np.bool_]]:
    """Box corners in pixels (M, 8, 2) (order of ``boxes.box_corners``) and which boxes lie
    entirely in front of the camera (M,)."""
    corners = box_corners(boxes)  # (M, 8, 3)
    uv, depth = project_points(corners, config)  # (M, 8, 2), (M, 8)
    return uv, np.all(depth > 0.1, axis=1)


def pixel_rays(config: CameraConfig) -> FloatArray:
    """Radar-frame direction (unit x component) of each pixel centre, shape (H, W, 3)."""
    fx, fy, cx, cy = config.intrinsics
    u = np.arange(config.width) + 0.5
    v = np.arange(config.height) + 0.5
    uu, vv = np.meshgrid(u, v)  # (H, W)
    return np.stack([np.ones_like(uu), -(uu - cx) / fx, -(vv - cy) / fy], axis=-1)  # (H, W, 3)


def _texture(rng: np.random.Generator, size: int = 64) -> FloatArray:
    """A smooth-ish random tile in [-1, 1], shape (size, size)."""
    t = rng.standard_normal((size, size))
    for axis in (0, 1):
        t = (t + np.roll(t, 1, axis) + np.roll(t, -1, axis)) / 3.0
    return t / max(float(np.abs(t).max()), 1e-9)


_STATIC_RGB = {
    POLE: np.array([125.0, 125.0, 130.0]),
    SIGN: np.array([35.0, 85.0, 175.0]),
    RAIL: np.array([175.0, 178.0, 182.0]),
}
_FACADE_RGB = np.array([[190.0, 170.0, 140.0], [150.0, 150.0, 155.0], [160.0, 95.0, 75.0]])


def _draw_statics(
    scene: Scene,
    origin: FloatArray,
    rays: FloatArray,
    rgb: FloatArray,
    depth: FloatArray,
    rng: np.random.Generator,
) -> None:
    """Poles, signs, rails and building fronts into ``rgb`` (N, 3) / ``depth`` (N,), in place."""
    st = scene.statics
    if len(st) == 0:
        return
    t, idx, face = nearest_hits(origin, rays, st.boxes)
    norm = np.linalg.norm(rays, axis=1)
    hit = np.flatnonzero(np.isfinite(t) & (t * norm < depth))
    if len(hit) == 0:
        return
    i, f = idx[hit], face[hit]
    kind = st.kind[i]
    axes = box_axes(st.boxes)  # (S, 3, 3)
    sign = np.where(f % 2 == 0, 1.0, -1.0)
    normal = axes[i, f // 2, :] * sign[:, None]  # (H, 3)
    shade = 0.45 + 0.55 * np.clip(normal @ _SUN, 0.0, 1.0)
    facade = _FACADE_RGB[rng.integers(0, len(_FACADE_RGB), len(st))]  # (S, 3) per building
    colour = np.where((kind == BUILDING)[:, None], facade[i], 0.0)
    for k, c in _STATIC_RGB.items():
        colour[kind == k] = c
    point = origin + t[hit, None] * rays[hit]  # (H, 3)
    # Building fronts: a grid of darker windows.
    bld = kind == BUILDING
    z_rel = point[bld, 2] - scene.ground_at(point[bld, 0])
    win = ((point[bld, 0] % 3.0) < 1.6) & ((z_rel % 3.2) > 1.0) & ((z_rel % 3.2) < 2.4)
    win &= z_rel > 0.8
    colour[np.flatnonzero(bld)[win]] = [60.0, 75.0, 95.0]
    rgb[hit] = colour * shade[:, None]
    depth[hit] = t[hit] * norm[hit]


def render_image(
    scene: Scene,
    config: CameraConfig,
    weather: Weather,
    rng: np.random.Generator,
    condition: Condition | None = None,
    rng_condition: np.random.Generator | None = None,
) -> npt.NDArray[np.uint8]:
    """Render the scene as uint8 RGB (H, W, 3). ``condition``: its night and rain act on the
    rendered light before the sensor noise (``condition_camera``, drawing from
    ``rng_condition``); fog and rain's contrast loss come with ``weather``."""
    rgb, depth, lamps = render_radiance(scene, config, weather, rng)  # (H, W, 3), (H, W) x2
    if condition is not None and (condition.night or condition.rain):
        if rng_condition is None:
            raise ConfigError(f"condition {condition.name!r} needs its own random stream")
        rgb = apply_condition(rgb, depth, lamps, condition, rng_condition)
    if config.noise_std > 0:
        rgb = rgb + rng.normal(0.0, config.noise_std, size=rgb.shape)
    out: npt.NDArray[np.uint8] = np.clip(np.rint(rgb), 0, 255).astype(np.uint8)
    return out


def render_radiance(
    scene: Scene, config: CameraConfig, weather: Weather, rng: np.random.Generator
) -> tuple[FloatArray, FloatArray, npt.NDArray[np.bool_]]:
    """The scene's light before the sensor: RGB float (H, W, 3) on the 0-255 scale of a day
    exposure, fogged; each pixel's depth (H, W) m; and the pixels of car lamps (H, W)."""
    h_px, w_px = config.height, config.width
    rays = pixel_rays(config).reshape(-1, 3)  # (N, 3)
    origin = np.asarray(config.position_m, dtype=np.float64)
    n = rays.shape[0]
    rgb = np.zeros((n, 3))
    depth = np.full(n, _MAX_DEPTH_M)
    lamps = np.zeros(n, dtype=bool)
    tile = _texture(rng)

    # Sky: bluer towards the zenith.
    elev = rays[:, 2] / np.linalg.norm(rays, axis=1)
    rgb[:] = np.array([165.0, 195.0, 235.0]) - np.clip(elev * 4.0, 0, 1)[:, None] * [
        70.0,
        60.0,
        15.0,
    ]

    # Far skyline of buildings and trees, a vertical wall at x = _SKYLINE_X_M.
    t_sky = (_SKYLINE_X_M - origin[0]) / rays[:, 0]
    y_sky = origin[1] + t_sky * rays[:, 1]
    z_sky = origin[2] + t_sky * rays[:, 2] - scene.ground_z
    bins = np.floor((y_sky + 400.0) / 7.0).astype(np.int64)
    heights = rng.uniform(4.0, 22.0, size=130)
    shades = rng.uniform(0.55, 1.0, size=(130, 1)) * rng.choice(
        [[120.0, 120.0, 125.0], [70.0, 110.0, 70.0]], 130
    )
    bins = np.clip(bins, 0, 129)
    wall = z_sky < heights[bins]
    rgb[wall] = (
        shades[bins[wall]]
        * (1.0 + 0.15 * tile[(np.floor(z_sky[wall] * 2) % 64).astype(int), bins[wall] % 64])[
            :, None
        ]
    )
    depth[wall] = t_sky[wall] * np.linalg.norm(rays[wall], axis=1)

    # Ground: road (asphalt, lane markings) and grass.
    # The ground plane z = ground_z + slope x; the lane pattern follows the road's curve.
    slope = scene.ground_slope
    dz = rays[:, 2] - slope * rays[:, 0]
    down = dz < -1e-6
    g0 = scene.ground_z + slope * origin[0] - origin[2]
    t_g = np.where(down, g0 / np.where(down, dz, -1.0), np.inf)
    ground = down & (t_g * rays[:, 0] < _SKYLINE_X_M)
    gx = origin[0] + t_g[ground] * rays[ground, 0]
    gy = scene.lateral(gx, origin[1] + t_g[ground] * rays[ground, 1])
    tex = tile[(np.floor(gx * 2.0) % 64).astype(int), (np.floor(gy * 2.0) % 64).astype(int)]
    on_road = (gy >= scene.paved_right_y - 0.1) & (gy <= scene.road_left_y + 0.1)
    road = np.array([92.0, 92.0, 96.0]) * (1.0 + 0.12 * tex)[:, None]
    grass = np.array([78.0, 118.0, 60.0]) * (1.0 + 0.25 * tex)[:, None]
    colour = np.where(on_road[:, None], road, grass)
    lane = (gy - scene.lane_origin_y) / scene.lane_width_m  # lines at whole numbers
    near_line = np.abs(lane - np.round(lane)) * scene.lane_width_m < 0.09
    n_lines = round((scene.road_left_y - scene.lane_origin_y) / scene.lane_width_m)
    edge = (np.round(lane) == 0) | (np.round(lane) == n_lines)
    dashed = (gx % 10.0) < 4.0
    marking = on_road & near_line & (edge | dashed)
    colour[marking] = [225.0, 225.0, 220.0]
    rgb[ground] = colour
    depth[ground] = t_g[ground] * np.linalg.norm(rays[ground], axis=1)

    _draw_statics(scene, origin, rays, rgb, depth, rng)

    # Cars: nearest box hit, Lambert-shaded face, glass above the belt line, dark wheels.
    boxes = check_boxes(scene.boxes)
    if len(boxes):
        t_hit, nearest, face = nearest_hits(origin, rays, boxes)  # (N,) each
        hit = np.isfinite(t_hit) & (t_hit * np.linalg.norm(rays, axis=1) < depth)
        idx, f = nearest[hit], face[hit]
        axes = box_axes(boxes)  # (M, 3, 3)
        sign = np.where(f % 2 == 0, 1.0, -1.0)
        normal = axes[idx, f // 2, :] * sign[:, None]  # (H', 3)
        body = rng.choice(
            [
                [180, 30, 30],
                [30, 60, 160],
                [210, 210, 215],
                [40, 40, 45],
                [150, 150, 155],
                [200, 170, 40],
            ],
            size=len(boxes),
        ).astype(np.float64)  # (M, 3)
        shade = 0.45 + 0.55 * np.clip(normal @ _SUN, 0.0, 1.0)
        colour = body[idx] * shade[:, None]
        point = origin + t_hit[hit, None] * rays[hit]  # (H', 3)
        local = np.einsum("kij,kj->ki", axes[idx], point - boxes[idx, :3])  # (H', 3)
        rel_h = local[:, 2] / (boxes[idx, 5] / 2.0)  # -1 bottom .. 1 top
        rel_l = local[:, 0] / (boxes[idx, 4] / 2.0)
        rel_w = local[:, 1] / (boxes[idx, 3] / 2.0)
        side = f < 4
        across = np.where(f < 2, np.abs(rel_w), np.abs(rel_l))  # position along the face
        glass = side & (rel_h > 0.2) & (rel_h < 0.85) & (across < 0.8)
        colour[glass] = np.array([55.0, 70.0, 85.0]) * shade[glass, None]
        wheel_side = (f >= 2) & (np.abs(np.abs(rel_l) - 0.62) < 0.16)
        wheel_end = (f < 2) & (np.abs(rel_w) > 0.6)
        wheel = side & (rel_h < -0.55) & (wheel_side | wheel_end)
        colour[wheel] = [22.0, 22.0, 24.0]
        lights = (f < 2) & (rel_h > -0.35) & (rel_h < -0.1) & (np.abs(rel_w) > 0.6)
        colour[lights] = np.where(
            (f[lights] == 1)[:, None], [200.0, 20.0, 20.0], [235.0, 235.0, 200.0]
        )
        lamps[np.flatnonzero(hit)[lights]] = True
        rgb[hit] = colour
        depth[hit] = t_hit[hit] * np.linalg.norm(rays[hit], axis=1)

    # Fog: blend towards the fog colour with the optical depth.
    trans = weather.camera_transmission(np.minimum(depth, _MAX_DEPTH_M))[:, None]
    if weather.fog > 0:
        rgb = rgb * trans + _FOG_RGB * (1.0 - trans)
    shape = (h_px, w_px)
    return rgb.reshape(*shape, 3), depth.reshape(shape), lamps.reshape(shape)
