"""Radar returns of everything that is not a car: road surface, guard rails, roadside objects.

- **Road and verge**: one patch per (range step, azimuth column) of the ground, with the
  constant-gamma model ``sigma0 = gamma * sin(grazing)`` (grazing = atan(h / ground range))
  times the patch area; the amplitude is Rayleigh (exponential RCS), so the road is a
  speckled carpet that fades with range. Asphalt and grass have their own gamma. The
  default gammas put sigma0 near -25 dB at 10 m and -32 dB at 50 m for asphalt, in the
  range that low-grazing millimetre-wave road measurements report (about -20 to -40 dB
  at 1-10 degrees grazing, e.g. Li and Sarabandi's 94 GHz road study); they are knobs.
- **Guard rails**: a continuous line of weak scatterers (RCS per metre, stronger where
  the line of sight meets the rail less obliquely) plus its posts.
- **Roadside objects** (``scenes.Statics``): poles and signs as point scatterers with a
  log-normal RCS, building fronts as facade patches (constant gamma on the wall's grazing
  angle) plus a strong corner return at each block's near edge.

Distributed returns (road, rails, facades) sit on a direction grid: azimuth columns at the
array's resolution and elevation in steps of ``elevation_step_deg``, so that
``hwconfig.physics.simulate_adc`` sums patches that share a direction over fast time
first (one matrix product per direction instead of per patch). The grid is at the
array's resolution, so the map cannot tell the difference.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from deeperradar.hwconfig.errors import ConfigError
from deeperradar.hwconfig.geometry import virtual_positions_m
from deeperradar.hwconfig.profile import Profile

from .scenes import _RAIL_HEIGHT_M, BUILDING, POLE, SIGN, Scene

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True)
class ClutterConfig:
    """Reflectivities of the non-car returns (dB values are 10 log10 of a power ratio).

    ``model="dense"`` draws everything below; ``"sparse"`` is the earlier simulator's
    clutter (``n_sparse`` ground points of mean RCS 0.02 m^2 and 0.3 m^2 rail posts every
    4 m, no roadside objects), kept for comparison.
    """

    model: str = "dense"
    road_gamma_db: float = -22.0
    verge_gamma_db: float = -15.0
    patch_min_m: float = 0.4
    rail_rcs_per_m: float = 0.1
    post_rcs_m2: float = 0.3
    post_spacing_m: float = 4.0
    pole_rcs_m2: float = 1.0
    sign_rcs_m2: float = 10.0
    facade_gamma_db: float = -5.0
    building_corner_rcs_m2: float = 5.0
    spread_db: float = 3.0
    elevation_step_deg: float = 0.5
    n_sparse: int = 64

    def __post_init__(self) -> None:
        if self.model not in ("dense", "sparse"):
            raise ConfigError(
                f"ClutterConfig.model must be 'dense' or 'sparse', got {self.model!r}"
            )
        for name in (
            "patch_min_m",
            "rail_rcs_per_m",
            "post_rcs_m2",
            "post_spacing_m",
            "pole_rcs_m2",
            "sign_rcs_m2",
            "building_corner_rcs_m2",
            "spread_db",
            "elevation_step_deg",
        ):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ConfigError(f"ClutterConfig.{name} must be a finite number >= 0, got {value}")
        if self.post_spacing_m <= 0 or self.elevation_step_deg <= 0 or self.patch_min_m <= 0:
            raise ConfigError(
                "ClutterConfig needs post_spacing_m, elevation_step_deg, patch_min_m > 0"
            )
        if self.n_sparse < 0:
            raise ConfigError(f"ClutterConfig.n_sparse must be >= 0, got {self.n_sparse}")


@dataclass(frozen=True, eq=False)
class StaticReturns:
    """Static point scatterers: positions (K, 3) in the radar frame and RCS (K,) in m^2.

    ``azimuth`` and ``elevation`` (K,) are the directions the ADC model uses (snapped to the
    direction grid for distributed returns, exact otherwise).
    """

    pos: FloatArray
    rcs: FloatArray
    azimuth: FloatArray
    elevation: FloatArray

    @staticmethod
    def concat(parts: list[StaticReturns]) -> StaticReturns:
        if not parts:
            z = np.zeros(0)
            return StaticReturns(np.zeros((0, 3)), z, z, z)
        return StaticReturns(
            pos=np.concatenate([p.pos for p in parts]),
            rcs=np.concatenate([p.rcs for p in parts]),
            azimuth=np.concatenate([p.azimuth for p in parts]),
            elevation=np.concatenate([p.elevation for p in parts]),
        )


def _lognormal(rng: np.random.Generator, median: float, spread_db: float, n: int) -> FloatArray:
    out: FloatArray = median * 10.0 ** (rng.normal(0.0, spread_db, n) / 10.0)
    return out


def _exact(pos: FloatArray, rcs: FloatArray) -> StaticReturns:
    ground = np.hypot(pos[:, 0], pos[:, 1])
    return StaticReturns(
        pos, rcs, np.arctan2(pos[:, 1], pos[:, 0]), np.arctan2(pos[:, 2], np.maximum(ground, 1e-6))
    )


class DirectionGrid:
    """Azimuth columns and elevation steps that distributed returns snap to.

    Columns are sin-uniform at the profile's angle step or at 0.8 of the array's azimuth
    resolution (lambda / aperture of the virtual array), whichever is coarser: a finer
    patch grid than the array resolves only costs time. They run a little past the
    grid's edge, as the antennas see beyond it.
    """

    def __init__(self, profile: Profile, elevation_step_deg: float, margin_bins: int = 3) -> None:
        s = np.sin(profile.angles)
        p_az = virtual_positions_m(profile)[:, 0]
        resolution = profile.wavelength_m / float(np.ptp(p_az))
        self.step_sin = max(float(s[1] - s[0]), 0.8 * resolution)
        self.max_sin = float(min(s[-1] + margin_bins * self.step_sin, 0.99))
        self.step_el = math.radians(elevation_step_deg)

    def columns(self) -> FloatArray:
        """Azimuth of every column, ascending, (n_col,)."""
        n = int(math.floor(self.max_sin / self.step_sin))
        out: FloatArray = np.arcsin(np.arange(-n, n + 1) * self.step_sin)
        return out

    def snap(self, pos: FloatArray, rcs: FloatArray) -> StaticReturns:
        """Directions of ``pos`` (K, 3) snapped to the grid; points outside it are dropped."""
        ground = np.hypot(pos[:, 0], pos[:, 1])
        sin_az = pos[:, 1] / np.maximum(ground, 1e-6)
        keep = (pos[:, 0] > 0) & (np.abs(sin_az) <= self.max_sin)
        az = np.arcsin(np.rint(sin_az[keep] / self.step_sin) * self.step_sin)
        el = np.arctan2(pos[keep, 2], ground[keep])
        el = np.rint(el / self.step_el) * self.step_el
        return StaticReturns(pos[keep], rcs[keep], az, el)


def road_patches(
    scene: Scene,
    profile: Profile,
    rng: np.random.Generator,
    config: ClutterConfig,
    grid: DirectionGrid,
) -> StaticReturns:
    """The ground as Rayleigh patches, one per (range step, azimuth column)."""
    step = max(profile.range_bin_m, config.patch_min_m)
    h = scene.sensor_height_m
    cols = grid.columns()  # (A,)
    d_az = np.gradient(np.sin(cols)) / np.cos(cols)  # (A,) column width in radians
    r_edges = np.arange(1.5, profile.max_range_m, step)
    ground = r_edges + rng.uniform(0.0, step, (len(cols), len(r_edges)))  # (A, Rg) jittered
    az = cols[:, None]
    x, y = ground * np.cos(az), ground * np.sin(az)
    lat = scene.lateral(x, y)
    paved = (lat >= scene.paved_right_y) & (lat <= scene.road_left_y)
    gamma = 10.0 ** (np.where(paved, config.road_gamma_db, config.verge_gamma_db) / 10.0)
    sin_graze = h / np.hypot(h, ground)
    area = ground * d_az[:, None] * step  # (A, Rg)
    rcs = gamma * sin_graze * area * rng.exponential(1.0, ground.shape)
    pos = np.stack([x, y, scene.ground_at(x)], axis=-1).reshape(-1, 3)
    return grid.snap(pos, rcs.reshape(-1))


def rail_returns(
    scene: Scene,
    profile: Profile,
    rng: np.random.Generator,
    config: ClutterConfig,
    grid: DirectionGrid,
) -> StaticReturns:
    """Both guard rails as continuous lines of scatterers, plus their posts."""
    step = max(profile.range_bin_m, config.patch_min_m) / 2.0
    z_rail = sum(_RAIL_HEIGHT_M) / 2.0
    parts = []
    for lat in scene.guardrail_y if scene.has_rails else ():
        x = np.arange(1.0, profile.max_range_m, step) + rng.uniform(0.0, step)
        y = lat + scene.road_offset(x)
        # sin of the LOS angle to the rail's axis (which turns with the road)
        obliquity = np.abs(np.sin(np.arctan2(y, x) - scene.road_heading(x)))
        rcs = config.rail_rcs_per_m * step * obliquity * rng.exponential(1.0, len(x))
        line = np.stack([x, y, scene.ground_at(x) + z_rail], axis=1)
        xp = np.arange(
            rng.uniform(1.0, 1.0 + config.post_spacing_m),
            profile.max_range_m,
            config.post_spacing_m,
        )
        posts = np.stack([xp, lat + scene.road_offset(xp), scene.ground_at(xp) + z_rail], axis=1)
        post_rcs = config.post_rcs_m2 * rng.exponential(1.0, len(xp))
        parts.append(grid.snap(np.concatenate([line, posts]), np.concatenate([rcs, post_rcs])))
    return StaticReturns.concat(parts)


def object_returns(
    scene: Scene,
    profile: Profile,
    rng: np.random.Generator,
    config: ClutterConfig,
    grid: DirectionGrid,
) -> StaticReturns:
    """Poles, signs and building fronts of ``scene.statics``."""
    st = scene.statics
    parts: list[StaticReturns] = []
    poles = st.of(POLE)
    if len(poles):
        # Two returns per pole at bumper and head height, where the elevation beam looks.
        g_pole = scene.ground_at(poles[:, 0])
        pos = np.concatenate([np.column_stack([poles[:, :2], g_pole + zz]) for zz in (0.6, 1.6)])
        parts.append(
            _exact(pos, _lognormal(rng, config.pole_rcs_m2 / 2, config.spread_db, len(pos)))
        )
    signs = st.of(SIGN)
    if len(signs):
        parts.append(_exact(signs[:, :3], _lognormal(rng, config.sign_rcs_m2, 4.0, len(signs))))
    step = max(profile.range_bin_m, config.patch_min_m)
    gamma = 10.0 ** (config.facade_gamma_db / 10.0)
    for b in st.of(BUILDING):
        # The front face, in the building's own frame (it turns with the road).
        side = np.sign(b[1] - scene.road_offset(b[0]))
        c, s = np.cos(b[6]), np.sin(b[6])
        along = np.arange(-b[4] / 2.0, b[4] / 2.0, step) + rng.uniform(0.0, step)
        x = b[0] + along * c + side * b[3] / 2.0 * s
        y = b[1] + along * s - side * b[3] / 2.0 * c
        g = scene.ground_at(x)
        heights = np.array([0.5, 1.5, 3.0])
        heights = heights[heights < b[5]]
        xx, zz = np.meshgrid(x, heights, indexing="ij")
        yy = np.broadcast_to(y[:, None], xx.shape)
        zz = zz + g[:, None]
        sin_graze = np.abs(np.sin(np.arctan2(yy, xx) - b[6]))
        rcs = gamma * sin_graze * step * 1.2 * rng.exponential(1.0, xx.shape)
        pos = np.stack([xx, yy, zz], axis=-1).reshape(-1, 3)
        parts.append(grid.snap(pos, rcs.reshape(-1)))
        x0 = b[0] - b[4] / 2.0 * c + side * b[3] / 2.0 * s
        y0 = b[1] - b[4] / 2.0 * s - side * b[3] / 2.0 * c
        corner = np.array([[x0, y0, float(scene.ground_at(x0)) + 1.0]])
        parts.append(_exact(corner, _lognormal(rng, config.building_corner_rcs_m2, 4.0, 1)))
    return StaticReturns.concat(parts)


def sparse_clutter(
    scene: Scene, profile: Profile, rng: np.random.Generator, config: ClutterConfig
) -> StaticReturns:
    """The earlier simulator's clutter: scattered ground points and rail posts."""
    fov = float(np.max(np.abs(profile.angles)))
    z, n = scene.ground_z, config.n_sparse  # the ground under the radar
    r = rng.uniform(2.0, profile.max_range_m, n)
    az = np.arcsin(rng.uniform(-np.sin(fov), np.sin(fov), n))
    gx = r * np.cos(az)
    ground = np.stack([gx, r * np.sin(az), z + scene.ground_slope * gx], axis=1)  # (n, 3)
    x_post = np.arange(2.0, profile.max_range_m, config.post_spacing_m)
    z_post = z + 0.6 + scene.ground_slope * x_post
    posts = np.concatenate(
        [
            np.stack([x_post, y + scene.road_offset(x_post), z_post], axis=1)
            for y in scene.guardrail_y
        ]
    )
    posts = posts[np.abs(np.arctan2(posts[:, 1], posts[:, 0])) <= fov]
    rcs = np.concatenate([rng.exponential(0.02, n), rng.exponential(0.3, len(posts))])
    return _exact(np.concatenate([ground, posts]), rcs)


def static_returns(
    scene: Scene, profile: Profile, rng: np.random.Generator, config: ClutterConfig
) -> StaticReturns:
    """Every non-car static scatterer of the scene under ``config.model``."""
    if config.model == "sparse":
        return sparse_clutter(scene, profile, rng, config)
    grid = DirectionGrid(profile, config.elevation_step_deg)
    return StaticReturns.concat(
        [
            road_patches(scene, profile, rng, config, grid),
            rail_returns(scene, profile, rng, config, grid),
            object_returns(scene, profile, rng, config, grid),
        ]
    )
