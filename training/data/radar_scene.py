"""Radar returns of a scene: cars, their ghosts and the static clutter -> the radar's ADC frame.

Each car contributes point scatterers on its faces that look at the radar (several per
face, weighted by the incidence angle, Swerling-1 fluctuating RCS) plus 1-3 dominant
scattering centres (the nearest corner, wheel houses, plate: Swerling 1) that hold most of
its RCS; its total RCS depends on the aspect angle. Car returns also come via the road
(two-ray ground bounce: they fade with range), and every element's gain falls off in
azimuth (``cos^q``). Multipath ghosts (a mirror via the
nearer guard rail, a double bounce off the ego car) and the loss behind each shadowing car
come from ``propagation``; static clutter from ``clutter`` (road, rails, roadside objects).

Amplitudes follow the radar equation, sqrt(RCS) / R^2, on a fixed receiver-gain scale (a
10 m^2 target at 10 m gives ``amplitude_10m_fs`` of the ADC full scale). Thermal noise comes
from the link budget (``link_budget``): its std is the reference amplitude divided by the
budget's per-sample SNR for that target, so it grows with the profile's sample rate as
k T F B does. The ADC itself comes from ``hwconfig.physics.simulate_adc`` (with the radar
instance's channel errors) and is quantised with ``hwconfig.adc.quantize``, so the frame is
what the radar would deliver.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass, field, replace

import numpy as np
import numpy.typing as npt

from deeperradar.hwconfig.adc import quantize_with_stats, to_complex
from deeperradar.hwconfig.array_errors import ArrayErrors
from deeperradar.hwconfig.errors import ConfigError
from deeperradar.hwconfig.physics import Scatterers, simulate_adc
from deeperradar.hwconfig.profile import Profile

from .car_scatterers import car_points, car_rcs
from .clutter import ClutterConfig, StaticReturns, static_returns
from .conditions import Condition, Rain
from .link_budget import LinkBudget, processing_gain_db
from .propagation import (
    GhostParams,
    ghosts,
    ground_bounce,
    occlusion,
    radial_velocity,
    shadowing,
)
from .rain_radar import rain_volume_points, two_way_amplitude
from .scenes import Scene
from .weather import Weather

log = logging.getLogger(__name__)

__all__ = ["RadarSceneConfig", "car_points", "car_rcs", "scene_returns", "scene_scatterers"]

FloatArray = npt.NDArray[np.float64]
ComplexArray = npt.NDArray[np.complex64]

_REF_RANGE_M = 10.0
_REF_RCS_M2 = 10.0
RCS_MODELS = ("aspect", "uniform")
GHOST_MODELS = ("physical", "fixed")
SCATTER_MODELS = ("dominant", "diffuse")
PRESETS = ("realistic", "highway", "clean")


@dataclass(frozen=True)
class RadarSceneConfig:
    """Knobs of the radar returns; ``*_level`` are multipliers (0 switches a term off).

    Signal scale: ``amplitude_10m_fs`` is the per-Tx amplitude of a 10 m^2 target at 10 m as
    a fraction of the ADC full scale (the receiver gain). Noise: from ``link`` unless
    ``noise_std_fs`` (a fixed std per complex sample, fraction of full scale) is given.
    Cars: ``car_rcs_model="aspect"`` draws a log-normal RCS around ``car_rcs_dbsm`` with
    ``car_aspect_db`` more seen from the side; ``"uniform"`` draws uniformly in
    ``car_rcs_m2``. Ghosts: ``"physical"`` (see the module doc) or ``"fixed"`` (0.3 and 0.25
    of the car's amplitude, the earlier simulator). Channel errors (per radar instance, see
    ``SyntheticDataset.array_errors``): ``gain_error_db``, ``phase_error_deg`` and
    ``position_error_m`` per Tx and per Rx chain. Static returns whose power after the
    range, Doppler and beam processing gain would lie more than ``-clutter_floor_db`` under
    the thermal noise are not drawn (they cannot show in the map; it keeps a frame cheap).
    Scattering: ``scatter_model="dominant"`` gives each car ``n_dominant`` bright centres
    holding ``dominant_share`` of its RCS, each Swerling 1, beside the Swerling 1 face
    points; ``"diffuse"`` is the earlier model (many face points and a corner with 30 %).
    ``ground_reflection``: the road's amplitude reflection coefficient of the two-ray
    ground bounce on car returns (0: off). ``element_pattern_q``: every Tx and Rx element's
    power pattern is ``cos(azimuth)^q`` (0: flat).

    ``RadarSceneConfig.preset("realistic")`` is the default; ``"highway"`` the same without
    dominant centres, ground bounce and element pattern; ``"clean"`` is the earlier
    simulator's setting (noise 25 dB under the link budget, sparse clutter, fixed ghosts,
    -12 dB occlusion, uniform car RCS, a perfect array).
    """

    amplitude_10m_fs: float = 0.01
    link: LinkBudget = field(default_factory=LinkBudget)
    noise_std_fs: float | None = None
    noise_level: float = 1.0
    clutter_level: float = 1.0
    ghost_level: float = 1.0
    clutter: ClutterConfig = field(default_factory=ClutterConfig)
    points_per_face: int = 4
    car_rcs_model: str = "aspect"
    car_rcs_dbsm: float = 10.0
    car_rcs_spread_db: float = 3.0
    car_aspect_db: float = 5.0
    car_rcs_m2: tuple[float, float] = (5.0, 30.0)
    ghost_model: str = "physical"
    rail_reflection: float = 0.5
    ego_rcs_m2: float = 5.0
    occlusion_loss_db: float = 20.0
    if_highpass_m: float = 8.0
    elevation_beamwidth_deg: float = 15.0
    gain_error_db: float = 1.0
    phase_error_deg: float = 15.0
    position_error_m: float = 0.0
    clutter_floor_db: float = -10.0
    scatter_model: str = "dominant"
    n_dominant: tuple[int, int] = (1, 3)
    dominant_share: float = 0.8
    ground_reflection: float = 0.6
    element_pattern_q: float = 2.0

    def __post_init__(self) -> None:
        for name in (
            "amplitude_10m_fs",
            "noise_level",
            "clutter_level",
            "ghost_level",
            "car_rcs_spread_db",
            "rail_reflection",
            "ego_rcs_m2",
            "occlusion_loss_db",
            "gain_error_db",
            "phase_error_deg",
            "position_error_m",
            "ground_reflection",
            "element_pattern_q",
        ):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ConfigError(f"RadarSceneConfig.{name} must be finite and >= 0, got {value}")
        for name in ("car_rcs_dbsm", "car_aspect_db", "clutter_floor_db"):
            if not math.isfinite(getattr(self, name)):
                raise ConfigError(
                    f"RadarSceneConfig.{name} must be finite, got {getattr(self, name)}"
                )
        if self.noise_std_fs is not None and not self.noise_std_fs >= 0:
            raise ConfigError(
                f"RadarSceneConfig.noise_std_fs must be >= 0, got {self.noise_std_fs}"
            )
        if self.if_highpass_m < 0 or self.elevation_beamwidth_deg <= 0:
            raise ConfigError(
                "RadarSceneConfig needs if_highpass_m >= 0, elevation_beamwidth_deg > 0"
            )
        if self.points_per_face < 1:
            raise ConfigError("RadarSceneConfig needs points_per_face >= 1")
        if not 0 < self.car_rcs_m2[0] <= self.car_rcs_m2[1]:
            raise ConfigError(
                f"RadarSceneConfig.car_rcs_m2 must be (lo, hi) > 0, got {self.car_rcs_m2}"
            )
        if self.car_rcs_model not in RCS_MODELS:
            raise ConfigError(
                f"car_rcs_model must be one of {RCS_MODELS}, got {self.car_rcs_model!r}"
            )
        if self.scatter_model not in SCATTER_MODELS:
            raise ConfigError(
                f"scatter_model must be one of {SCATTER_MODELS}, got {self.scatter_model!r}"
            )
        if not 1 <= self.n_dominant[0] <= self.n_dominant[1]:
            raise ConfigError(
                f"RadarSceneConfig.n_dominant must be 1 <= lo <= hi, got {self.n_dominant}"
            )
        if not 0.0 <= self.dominant_share <= 1.0 or not self.ground_reflection <= 1.0:
            raise ConfigError(
                "RadarSceneConfig needs dominant_share in [0, 1] and ground_reflection in [0, 1]"
            )
        if self.ghost_model not in GHOST_MODELS:
            raise ConfigError(
                f"ghost_model must be one of {GHOST_MODELS}, got {self.ghost_model!r}"
            )

    @staticmethod
    def preset(name: str) -> RadarSceneConfig:
        """``"realistic"`` (the default), ``"highway"`` (the same without ground bounce,
        dominant scatterers and element pattern: the simulator before them) or ``"clean"``
        (the earlier simulator's setting)."""
        if name == "realistic":
            return RadarSceneConfig()
        if name == "highway":
            return RadarSceneConfig(
                scatter_model="diffuse", ground_reflection=0.0, element_pattern_q=0.0
            )
        if name == "clean":
            return RadarSceneConfig(
                noise_std_fs=1.0e-4,
                clutter=ClutterConfig(model="sparse"),
                car_rcs_model="uniform",
                ghost_model="fixed",
                occlusion_loss_db=20.0 * math.log10(4.0),
                gain_error_db=0.0,
                phase_error_deg=0.0,
                scatter_model="diffuse",
                ground_reflection=0.0,
                element_pattern_q=0.0,
            )
        raise ConfigError(f"unknown radar preset {name!r}; known: {PRESETS}")

    @property
    def has_array_errors(self) -> bool:
        return self.gain_error_db > 0 or self.phase_error_deg > 0 or self.position_error_m > 0

    def reference_amplitude(self, profile: Profile) -> float:
        """ADC amplitude (counts, per Tx) of a 10 m^2 target at 10 m."""
        return self.amplitude_10m_fs * profile.full_scale

    def noise_std(self, profile: Profile) -> float:
        """Thermal noise std per complex ADC sample, in counts (``noise_level`` applied)."""
        if self.noise_std_fs is not None:
            return self.noise_std_fs * profile.full_scale * self.noise_level
        snr_db = float(self.link.snr_db(profile, _REF_RANGE_M, _REF_RCS_M2))
        return float(
            self.reference_amplitude(profile) * 10.0 ** (-snr_db / 20.0) * self.noise_level
        )


def _amplitude(
    rng: np.random.Generator, rcs: FloatArray, rng_m: FloatArray, scale: float, weather: Weather
) -> npt.NDArray[np.complex128]:
    """Complex amplitude with a random phase: scale * sqrt(rcs / 10 m^2) * (10 m / R)^2."""
    mag = scale * np.sqrt(rcs / _REF_RCS_M2) * (_REF_RANGE_M / np.maximum(rng_m, 1.0)) ** 2
    mag = mag * weather.radar_amplitude_factor(rng_m)
    out: npt.NDArray[np.complex128] = mag * np.exp(2j * np.pi * rng.random(rcs.shape))
    return out


def _drop_invisible(
    profile: Profile,
    config: RadarSceneConfig,
    amp: npt.NDArray[np.complex128],
    statics: StaticReturns,
) -> tuple[npt.NDArray[np.complex128], StaticReturns]:
    """Keep the static returns that can show above the processed noise floor."""
    noise_var = config.noise_std(profile) ** 2
    if noise_var == 0:
        return amp, statics
    gain = 10.0 ** ((processing_gain_db(profile) - config.clutter_floor_db) / 10.0)
    keep = np.abs(amp) ** 2 * gain >= noise_var
    kept = StaticReturns(
        statics.pos[keep], statics.rcs[keep], statics.azimuth[keep], statics.elevation[keep]
    )
    return amp[keep], kept


@dataclass(frozen=True, eq=False)
class _Part:
    """Scatterers of one origin before the front end: positions (K, 3), complex amplitudes,
    radial velocities (K,) and, for snapped clutter, the directions the ADC model uses."""

    pos: FloatArray
    amp: npt.NDArray[np.complex128]
    velocity: FloatArray
    azimuth: FloatArray | None = None
    elevation: FloatArray | None = None

    def directions(self) -> tuple[FloatArray, FloatArray]:
        if self.azimuth is not None and self.elevation is not None:
            return self.azimuth, self.elevation
        ground = np.hypot(self.pos[:, 0], self.pos[:, 1])
        return np.arctan2(self.pos[:, 1], self.pos[:, 0]), np.arctan2(self.pos[:, 2], ground)


def scene_returns(
    scene: Scene,
    profile: Profile,
    rng: np.random.Generator,
    config: RadarSceneConfig,
    weather: Weather,
) -> dict[str, Scatterers]:
    """The scene's scatterers by origin: ``"cars"``, ``"ghosts"`` and ``"clutter"``.

    Draws from ``rng`` in a fixed order whatever the levels, so switching a term off
    (level 0) leaves the others' draws unchanged.
    """
    scale = config.reference_amplitude(profile)
    ego = np.array([scene.ego_speed_mps, 0.0])
    parts: dict[str, list[_Part]] = {"cars": [], "ghosts": [], "clutter": []}

    pts, rcs, owner = car_points(scene, rng, config)
    if len(pts):
        amp = _amplitude(rng, rcs, np.linalg.norm(pts, axis=1), scale, weather)
        amp *= occlusion(pts, owner, scene.boxes, config.occlusion_loss_db)
        amp *= ground_bounce(scene, pts, profile.wavelength_m, config.ground_reflection)
        rel_v = scene.velocity[owner] - ego  # (K, 2)
        parts["cars"].append(_Part(pts, amp, radial_velocity(pts, rel_v)))
        car_total = np.bincount(owner, weights=rcs, minlength=len(scene.boxes))[owner]
        if config.ghost_level > 0:
            params = GhostParams(config.ghost_model, config.rail_reflection, config.ego_rcs_m2)
            total = car_total.astype(np.float64)
            for g_pos, g_amp, g_vel in ghosts(
                scene, pts, amp, rel_v, total, params, config.ghost_level
            ):
                parts["ghosts"].append(_Part(g_pos, g_amp, g_vel))

    statics: StaticReturns = static_returns(scene, profile, rng, config.clutter)
    if len(statics.rcs):
        c_amp = _amplitude(rng, statics.rcs, np.linalg.norm(statics.pos, axis=1), scale, weather)
        c_amp *= shadowing(statics.pos, scene.boxes, config.occlusion_loss_db)
        c_amp *= config.clutter_level
        c_amp, statics = _drop_invisible(profile, config, c_amp, statics)
        # Static: the radial velocity of the (snapped) direction, -v_ego cos(az) cos(el).
        v_c = -scene.ego_speed_mps * np.cos(statics.azimuth) * np.cos(statics.elevation)
        if config.clutter_level > 0:
            parts["clutter"].append(
                _Part(statics.pos, c_amp, v_c, statics.azimuth, statics.elevation)
            )
    return {kind: _to_scatterers(profile, p, config) for kind, p in parts.items()}


def _to_scatterers(profile: Profile, parts: list[_Part], config: RadarSceneConfig) -> Scatterers:
    """Join parts into Scatterers within the radar's range, through the front-end gain."""
    if not parts:
        empty = np.zeros(0)
        return Scatterers(empty, empty, empty, empty.astype(np.complex128), empty)
    pos = np.concatenate([p.pos for p in parts])  # (K, 3)
    dirs = [p.directions() for p in parts]
    az = np.concatenate([d[0] for d in dirs])
    el = np.concatenate([d[1] for d in dirs])
    rng_m = np.linalg.norm(pos, axis=1)
    keep = rng_m < profile.max_range_m
    amp = np.concatenate([p.amp for p in parts]) * _front_end_gain(rng_m, el, config, az)
    return Scatterers(
        range_m=rng_m[keep],
        azimuth_rad=az[keep],
        velocity_mps=np.concatenate([p.velocity for p in parts])[keep],
        amplitude=amp[keep],
        elevation_rad=el[keep],
    )


def scene_scatterers(
    scene: Scene,
    profile: Profile,
    rng: np.random.Generator,
    config: RadarSceneConfig,
    weather: Weather,
) -> Scatterers:
    """Every point scatterer of the scene: cars, their ghosts and the static clutter."""
    return Scatterers.concat(list(scene_returns(scene, profile, rng, config, weather).values()))


def _front_end_gain(
    range_m: FloatArray, elevation: FloatArray, config: RadarSceneConfig, azimuth: FloatArray
) -> FloatArray:
    """Amplitude gain of the elevation beam (two-way Gaussian), the element pattern in
    azimuth and the IF high-pass.

    Every Tx and Rx element has the power pattern ``cos(az)^q`` (``element_pattern_q``; a
    patch antenna's fall-off towards the array's end-fire, 0: flat), so the amplitude of
    a return carries ``cos(az)^(q/2)`` once for the Tx and once for the Rx element.

    FMCW front-ends high-pass the beat signal; as beat frequency grows with range, a
    second-order filter with its corner at ``if_highpass_m`` flattens the R^-2 rise of the
    nearest returns (ground, bumper-level clutter).
    """
    el_3db = np.radians(config.elevation_beamwidth_deg)
    beam: FloatArray = np.exp(-np.log(2.0) * (elevation / el_3db) ** 2)  # two-way: (one-way)^2
    if config.element_pattern_q > 0:
        beam = beam * np.maximum(np.cos(azimuth), 0.0) ** config.element_pattern_q
    if config.if_highpass_m == 0:
        return beam
    hpf = 1.0 / np.sqrt(1.0 + (config.if_highpass_m / np.maximum(range_m, 1e-3)) ** 4)
    out: FloatArray = beam * hpf
    return out


def _in_rain(
    scene: Scene,
    profile: Profile,
    scatterers: Scatterers,
    config: RadarSceneConfig,
    rain: Rain,
    rng: np.random.Generator,
) -> Scatterers:
    """The scene's returns in rain: the drops' volume backscatter added (``rain_radar``),
    every return attenuated on its two-way path (ITU-R P.838)."""
    half_fov = float(np.max(np.abs(profile.angles)))
    half_el = 1.5 * math.radians(config.elevation_beamwidth_deg)  # the beam's -6 dB and more
    pos, rcs = rain_volume_points(
        rng, rain, profile.wavelength_m, profile.max_range_m, half_fov, half_el
    )
    r = np.linalg.norm(pos, axis=1)  # (K,)
    amp = _amplitude(rng, rcs, r, config.reference_amplitude(profile), Weather())
    # The drops move with the air: static, -v_ego cos(az) cos(el), spread by turbulence.
    vel = -scene.ego_speed_mps * pos[:, 0] / r + rng.normal(0.0, 1.0, len(rcs))
    drops = _to_scatterers(profile, [_Part(pos, amp, vel)], config)
    both = Scatterers.concat([scatterers, drops])
    loss = two_way_amplitude(both.range_m, profile.wavelength_m, rain)
    return replace(both, amplitude=both.amplitude * loss)


def simulate_radar(
    scene: Scene,
    profile: Profile,
    rng: np.random.Generator,
    config: RadarSceneConfig,
    weather: Weather,
    errors: ArrayErrors | None = None,
    tx: Sequence[int] | None = None,
    condition: Condition | None = None,
    rng_condition: np.random.Generator | None = None,
) -> tuple[ComplexArray, int]:
    """The radar's frame for a scene: complex64 (n_chirp, n_sample, n_rx) in ADC counts, after
    int16 quantisation, and the number of I/Q values that saturated. ``errors``: the radar
    instance's channel errors (None: a perfect array); ``tx``: the Tx that transmit (None:
    all). A Tx subset sees the same scatterers and the same noise draws (the noise does not
    depend on which Tx transmit), so only the Tx's echoes change. ``condition``: rain adds
    its backscatter (drawn from ``rng_condition``) and attenuates every return; the scene's
    own draws and the noise stay those of the clear frame."""
    scatterers = scene_scatterers(scene, profile, rng, config, weather)
    if condition is not None and condition.rain is not None:
        if rng_condition is None:
            raise ConfigError("a rain condition needs its own random stream (rng_condition)")
        scatterers = _in_rain(scene, profile, scatterers, config, condition.rain, rng_condition)
    adc = simulate_adc(
        profile, scatterers, tx=tx, noise_std=config.noise_std(profile), rng=rng, errors=errors
    )  # (C, N, R)
    iq, stats = quantize_with_stats(adc, profile)  # (C, N, R, 2) int16
    if stats.saturated:
        log.debug("radar frame: %d of %d I/Q values saturated", stats.saturated, stats.total)
    return to_complex(iq), stats.saturated
