"""Radar returns of a scene: scatterers on the cars, clutter, ghosts -> the radar's ADC frame.

Each car contributes point scatterers on its faces that look at the radar (several per
face, weighted by the incidence angle, Swerling-1 fluctuating RCS) plus a strong corner
return; the ground contributes diffuse clutter and guard-rail posts; multipath adds mirror
ghosts (radar -> guard rail -> car) and double-bounce ghosts at twice the range. Amplitude
follows the radar equation, R^-2 on amplitude, scaled to a fraction of the profile's ADC
full scale so that int16 keeps headroom; the ADC itself comes from
``hwconfig.physics.simulate_adc`` and is quantised with ``hwconfig.adc.quantize``, so the
frame is exactly what the radar would deliver.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from deeperradar.hwconfig.adc import quantize_with_stats, to_complex
from deeperradar.hwconfig.physics import Scatterers, simulate_adc
from deeperradar.hwconfig.profile import Profile

from .boxes import box_axes, half_extents, ray_box_intersect, visible_faces
from .scenes import Scene
from .weather import Weather

log = logging.getLogger(__name__)

FloatArray = npt.NDArray[np.float64]
ComplexArray = npt.NDArray[np.complex64]

_REF_RANGE_M = 10.0
_REF_RCS_M2 = 10.0
_VERTICAL_FACES = np.array([0, 1, 2, 3])  # front, back, left, right
_FACE_AXIS = np.array([0, 0, 1, 1])
_FACE_SIGN = np.array([1.0, -1.0, 1.0, -1.0])


@dataclass(frozen=True)
class RadarSceneConfig:
    """Knobs of the radar returns; levels are multipliers (0 switches a term off).

    ``amplitude_10m_fs`` is the per-Tx amplitude of a 10 m^2 target at 10 m and
    ``noise_std_fs`` the thermal noise std per complex sample, both as fractions of the
    profile's ADC full scale (so no ADC number is hard-coded here).
    """

    amplitude_10m_fs: float = 0.01
    noise_std_fs: float = 1.0e-4
    noise_level: float = 1.0
    clutter_level: float = 1.0
    ghost_level: float = 1.0
    points_per_face: int = 4
    car_rcs_m2: tuple[float, float] = (5.0, 30.0)
    n_ground_clutter: int = 64
    post_spacing_m: float = 4.0
    if_highpass_m: float = 8.0
    elevation_beamwidth_deg: float = 15.0

    def __post_init__(self) -> None:
        for name in (
            "amplitude_10m_fs",
            "noise_std_fs",
            "noise_level",
            "clutter_level",
            "ghost_level",
        ):
            if getattr(self, name) < 0:
                raise ValueError(f"RadarSceneConfig.{name} must be >= 0, got {getattr(self, name)}")
        if self.if_highpass_m < 0 or self.elevation_beamwidth_deg <= 0:
            raise ValueError(
                "RadarSceneConfig needs if_highpass_m >= 0, elevation_beamwidth_deg > 0"
            )
        if self.points_per_face < 1 or self.n_ground_clutter < 0 or self.post_spacing_m <= 0:
            raise ValueError("RadarSceneConfig needs points_per_face >= 1, n_ground_clutter >= 0")
        if not 0 < self.car_rcs_m2[0] <= self.car_rcs_m2[1]:
            raise ValueError(
                f"RadarSceneConfig.car_rcs_m2 must be (lo, hi) > 0, got {self.car_rcs_m2}"
            )


def _amplitude(
    rng: np.random.Generator, rcs: FloatArray, rng_m: FloatArray, scale: float, weather: Weather
) -> npt.NDArray[np.complex128]:
    """Complex amplitude with a random phase: scale * sqrt(rcs / 10 m^2) * (10 m / R)^2."""
    mag = scale * np.sqrt(rcs / _REF_RCS_M2) * (_REF_RANGE_M / np.maximum(rng_m, 1.0)) ** 2
    mag = mag * weather.radar_amplitude_factor(rng_m)
    out: npt.NDArray[np.complex128] = mag * np.exp(2j * np.pi * rng.random(rcs.shape))
    return out


def _radial_velocity(points: FloatArray, velocity_xy: FloatArray) -> FloatArray:
    """Radial velocity (positive = receding) of points (K, 3) moving at (K, 2) relative to us."""
    los = points[:, :2] / np.maximum(np.linalg.norm(points, axis=1, keepdims=True), 1e-6)  # (K, 2)
    v_r: FloatArray = np.einsum("ki,ki->k", los, velocity_xy)
    return v_r


def car_points(
    scene: Scene, rng: np.random.Generator, config: RadarSceneConfig
) -> tuple[FloatArray, FloatArray, npt.NDArray[np.int64]]:
    """Scatterer positions (K, 3), RCS (K,) and owning car index (K,) on the visible faces."""
    boxes = scene.boxes
    m, p = len(boxes), config.points_per_face
    if m == 0:
        return np.zeros((0, 3)), np.zeros(0), np.zeros(0, dtype=np.int64)
    axes, half = box_axes(boxes), half_extents(boxes)  # (M, 3, 3), (M, 3)
    visible = visible_faces(boxes)[:, _VERTICAL_FACES]  # (M, 4)
    # Local (l, w, h) coordinates: on the face plane, spread along it, low on the body.
    local = rng.uniform(-0.9, 0.9, size=(m, 4, p, 3))  # (M, 4, P, 3)
    local[..., 2] = rng.uniform(-0.8, 0.3, size=(m, 4, p))
    local[np.arange(m)[:, None], np.arange(4)[None, :], :, _FACE_AXIS[None, :]] = _FACE_SIGN[
        None, :, None
    ]
    local *= half[:, None, None, :]
    world = boxes[:, None, None, :3] + np.einsum("mfpj,mji->mfpi", local, axes)  # (M, 4, P, 3)
    normal = axes[:, _FACE_AXIS, :] * _FACE_SIGN[None, :, None]  # (M, 4, 3)
    los = world / np.linalg.norm(world, axis=-1, keepdims=True)  # (M, 4, P, 3)
    incidence = np.clip(-np.einsum("mfpi,mfi->mfp", los, normal), 0.0, 1.0)  # (M, 4, P)
    total_rcs = rng.uniform(*config.car_rcs_m2, size=m)  # (M,)
    weight = incidence**2 * visible[:, :, None]  # specular-ish falloff off the normal
    rcs = (
        total_rcs[:, None, None]
        * 0.7
        * weight
        / np.maximum(weight.sum(axis=(1, 2), keepdims=True), 1e-9)
    )
    rcs = rcs * rng.exponential(1.0, size=rcs.shape)  # Swerling 1
    # The vertical edge nearest the radar acts as a corner reflector.
    corner_local = np.stack(
        [
            np.sign(-np.einsum("mi,mi->m", axes[:, 0], boxes[:, :3])) * half[:, 0],
            np.sign(-np.einsum("mi,mi->m", axes[:, 1], boxes[:, :3])) * half[:, 1],
            -0.4 * half[:, 2],
        ],
        axis=1,
    )  # (M, 3)
    corner = boxes[:, :3] + np.einsum("mj,mji->mi", corner_local, axes)  # (M, 3)
    corner_rcs = total_rcs * 0.3 * rng.exponential(1.0, size=m)
    keep = weight.reshape(m, -1) > 0  # (M, 4P)
    pts = np.concatenate([world.reshape(m, -1, 3)[keep], corner])  # (K, 3)
    sig = np.concatenate([rcs.reshape(m, -1)[keep], corner_rcs])
    owner = np.concatenate([np.nonzero(keep)[0], np.arange(m)])
    return pts, sig, owner


def _occlusion(points: FloatArray, owner: npt.NDArray[np.int64], boxes: FloatArray) -> FloatArray:
    """Amplitude factor (K,): 0.25 where another car lies between the radar and the point."""
    if len(points) == 0 or len(boxes) < 2:
        return np.ones(len(points))
    t, _ = ray_box_intersect(np.zeros(3), points, boxes)  # (K, M), t = 1 at the point
    t[np.arange(len(points)), owner] = np.inf
    return np.where((t < 0.999).any(axis=1), 0.25, 1.0)


def scene_scatterers(
    scene: Scene,
    profile: Profile,
    rng: np.random.Generator,
    config: RadarSceneConfig,
    weather: Weather,
) -> Scatterers:
    """Every point scatterer of the scene: cars, their ghosts, ground clutter, guard-rail posts."""
    scale = config.amplitude_10m_fs * profile.full_scale
    ego = np.array([scene.ego_speed_mps, 0.0])
    fov = float(np.max(np.abs(profile.angles)))
    pos_parts: list[FloatArray] = []
    amp_parts: list[npt.NDArray[np.complex128]] = []
    vel_parts: list[FloatArray] = []

    pts, rcs, owner = car_points(scene, rng, config)
    if len(pts):
        amp = _amplitude(rng, rcs, np.linalg.norm(pts, axis=1), scale, weather)
        amp *= _occlusion(pts, owner, scene.boxes)
        rel_v = scene.velocity[owner] - ego  # (K, 2)
        pos_parts.append(pts)
        amp_parts.append(amp)
        vel_parts.append(_radial_velocity(pts, rel_v))
        if config.ghost_level > 0:
            # Mirror ghost via the nearer guard rail, and a double bounce at twice the range.
            rails = np.array(scene.guardrail_y)
            rail = rails[np.argmin(np.abs(pts[:, 1:2] - rails[None, :]), axis=1)]  # (K,)
            mirror = pts.copy()
            mirror[:, 1] = 2.0 * rail - pts[:, 1]
            mirror_v = rel_v * np.array([1.0, -1.0])
            pos_parts += [mirror, 2.0 * pts]
            amp_parts += [amp * 0.3 * config.ghost_level, amp * 0.25 * config.ghost_level]
            vel_parts += [_radial_velocity(mirror, mirror_v), 2.0 * _radial_velocity(pts, rel_v)]

    if config.clutter_level > 0:
        z = scene.ground_z
        n = config.n_ground_clutter
        r = rng.uniform(2.0, profile.max_range_m, n)
        az = np.arcsin(rng.uniform(-np.sin(fov), np.sin(fov), n))
        ground = np.stack([r * np.cos(az), r * np.sin(az), np.full(n, z)], axis=1)  # (n, 3)
        x_post = np.arange(2.0, profile.max_range_m, config.post_spacing_m)
        posts = np.concatenate(
            [
                np.stack([x_post, np.full_like(x_post, y), np.full_like(x_post, z + 0.6)], axis=1)
                for y in scene.guardrail_y
            ]
        )  # (2 * n_post, 3)
        posts = posts[np.abs(np.arctan2(posts[:, 1], posts[:, 0])) <= fov]
        clutter = np.concatenate([ground, posts])
        c_rcs = np.concatenate([rng.exponential(0.02, n), rng.exponential(0.3, len(posts))])
        c_amp = _amplitude(rng, c_rcs, np.linalg.norm(clutter, axis=1), scale, weather)
        pos_parts.append(clutter)
        amp_parts.append(c_amp * config.clutter_level)
        vel_parts.append(_radial_velocity(clutter, np.broadcast_to(-ego, (len(clutter), 2))))

    if not pos_parts:
        empty = np.zeros(0)
        return Scatterers(empty, empty, empty, empty.astype(np.complex128), empty)
    pos = np.concatenate(pos_parts)  # (K, 3)
    keep = np.linalg.norm(pos, axis=1) < profile.max_range_m
    pos = pos[keep]
    rng_m = np.linalg.norm(pos, axis=1)
    elevation = np.arctan2(pos[:, 2], np.hypot(pos[:, 0], pos[:, 1]))
    return Scatterers(
        range_m=rng_m,
        azimuth_rad=np.arctan2(pos[:, 1], pos[:, 0]),
        velocity_mps=np.concatenate(vel_parts)[keep],
        amplitude=np.concatenate(amp_parts)[keep] * _front_end_gain(rng_m, elevation, config),
        elevation_rad=elevation,
    )


def _front_end_gain(
    range_m: FloatArray, elevation: FloatArray, config: RadarSceneConfig
) -> FloatArray:
    """Amplitude gain of the elevation beam (two-way Gaussian) and of the IF high-pass.

    FMCW front-ends high-pass the beat signal; as beat frequency grows with range, a
    second-order filter with its corner at ``if_highpass_m`` flattens the R^-2 rise of the
    nearest returns (ground, bumper-level clutter).
    """
    el_3db = np.radians(config.elevation_beamwidth_deg)
    beam: FloatArray = np.exp(-np.log(2.0) * (elevation / el_3db) ** 2)  # two-way: (one-way)^2
    if config.if_highpass_m == 0:
        return beam
    hpf = 1.0 / np.sqrt(1.0 + (config.if_highpass_m / np.maximum(range_m, 1e-3)) ** 4)
    out: FloatArray = beam * hpf
    return out


def simulate_radar(
    scene: Scene,
    profile: Profile,
    rng: np.random.Generator,
    config: RadarSceneConfig,
    weather: Weather,
) -> tuple[ComplexArray, int]:
    """The radar's frame for a scene: complex64 (n_chirp, n_sample, n_rx) in ADC counts, after
    int16 quantisation, and the number of I/Q values that saturated."""
    scatterers = scene_scatterers(scene, profile, rng, config, weather)
    noise = config.noise_std_fs * config.noise_level * profile.full_scale
    adc = simulate_adc(profile, scatterers, noise_std=noise, rng=rng)  # (C, N, R)
    iq, stats = quantize_with_stats(adc, profile)  # (C, N, R, 2) int16
    if stats.saturated:
        log.debug("radar frame: %d of %d I/Q values saturated", stats.saturated, stats.total)
    return to_complex(iq), stats.saturated
