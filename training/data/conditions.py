"""Named driving conditions as data: what the air, the road and the light are like in a split.

A :class:`Condition` is a frozen record of physical parameters, one optional part per
phenomenon (``Fog``, ``Rain``, ``WetRoad``, ``Night``, ``Urban``); ``CONDITIONS`` maps each
name to its record and :func:`condition` looks one up. The simulator reads the parts it
needs (``synthetic.SceneConfig.condition``): the optical extinction of fog and rain reaches
the LiDAR and the camera through :class:`weather.Weather`; rain's radar attenuation and
backscatter come from ``rain_radar``; a wet road changes the radar's ground bounce and road
clutter (``rain_radar.wet_road_radar``) and the LiDAR's road returns; night is a camera
matter (``condition_camera``); the urban case is a denser layout (``scenes.LayoutConfig``).
``clear`` has no part at all, so it simulates exactly the frames of the simulator before
conditions existed.

The classes follow K-Radar's weather conditions (Paek et al., NeurIPS 2022: normal,
overcast, fog, rain, sleet, light and heavy snow, by day and night), the ones that split a
camera and LiDAR detector from a radar one; snow and sleet are left out.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

from deeperradar.hwconfig.errors import ConfigError

from .scenes import LayoutConfig
from .weather import _KOSCHMIEDER, _VISIBILITY_CLEAR_M, _VISIBILITY_DENSE_M, Weather

CLEAR_NAME = "clear"


def rain_optical_extinction_per_m(rate_mm_h: float) -> float:
    """Optical extinction (1/m) of rain at the near infrared and in the visible.

    Carbonneau's empirical law for free-space optics, ``A = 1.076 R^0.67`` dB/km (R in
    mm/h; cited in ITU-R P.1817 and Kim et al. 2001, "Comparison of laser beam propagation
    at 785 nm and 1550 nm in fog and haze"), converted from dB to nepers."""
    return float(1.076 * rate_mm_h**0.67 / (10.0 * math.log10(math.e)) / 1000.0)


@dataclass(frozen=True)
class Fog:
    """Fog of meteorological visibility ``visibility_m`` (2 % contrast threshold)."""

    visibility_m: float

    def __post_init__(self) -> None:
        if not _VISIBILITY_DENSE_M <= self.visibility_m <= _VISIBILITY_CLEAR_M:
            raise ConfigError(
                f"Fog.visibility_m must be in [{_VISIBILITY_DENSE_M:g}, "
                f"{_VISIBILITY_CLEAR_M:g}] m, got {self.visibility_m}"
            )


@dataclass(frozen=True)
class Rain:
    """Rain of ``rate_mm_h`` (ITU-R P.838 and the Marshall-Palmer law take it in mm/h)."""

    rate_mm_h: float

    def __post_init__(self) -> None:
        if not 0.0 < self.rate_mm_h <= 150.0:
            raise ConfigError(f"Rain.rate_mm_h must be in (0, 150], got {self.rate_mm_h}")


@dataclass(frozen=True)
class WetRoad:
    """A road under a water film: a smoother, more conductive mirror for the radar and a
    more specular, darker surface for the LiDAR.

    ``road_gamma_change_db``: the change of the asphalt's diffuse backscatter (Viikari et
    al., "Road-condition recognition using 24-GHz automotive radar", IEEE T-ITS 2009: water
    on asphalt lowers the low-grazing backscatter by several dB). ``lidar_road_factor``:
    the LiDAR's road reflectivity scale (a water film reflects the beam away from the
    sensor; the dry road returns 12 %)."""

    road_gamma_change_db: float = -5.0
    lidar_road_factor: float = 0.5

    def __post_init__(self) -> None:
        if not (self.road_gamma_change_db <= 0.0 and 0.0 < self.lidar_road_factor <= 1.0):
            raise ConfigError(
                "WetRoad needs road_gamma_change_db <= 0 and lidar_road_factor in (0, 1]"
            )


@dataclass(frozen=True)
class Night:
    """Night on the camera: the scene lit at ``ambient`` of the day's level (street lights),
    the ego's low beams and the other cars' lamps; the sensor at its longest exposure and
    highest analogue gain shows its shot and read noise (EMVA 1288 sensor model).

    ``full_well_e``: electrons at the day's full scale; ``read_noise_e``: read noise (e-
    rms); ``max_gain``: the largest gain auto-exposure may apply; ``headlight_reach_m``: the
    range at which the low beams light the road as brightly as daylight (falls as 1/d^2)."""

    ambient: float = 0.02
    full_well_e: float = 4000.0
    read_noise_e: float = 6.0
    max_gain: float = 8.0
    headlights: bool = True
    headlight_reach_m: float = 6.0
    bloom_px: float = 2.5

    def __post_init__(self) -> None:
        if not 0.0 < self.ambient < 1.0 or self.max_gain < 1.0:
            raise ConfigError("Night needs 0 < ambient < 1 and max_gain >= 1")
        if min(self.full_well_e, self.headlight_reach_m, self.bloom_px) <= 0:
            raise ConfigError("Night needs full_well_e, headlight_reach_m, bloom_px > 0")
        if self.read_noise_e < 0:
            raise ConfigError(f"Night.read_noise_e must be >= 0, got {self.read_noise_e}")


@dataclass(frozen=True)
class Urban:
    """A dense city street: every scene an urban junction, buildings on both sides, parked
    cars, poles every ``pole_spacing_m``, more signs: the heavy static clutter that hides
    cars from a radar (and the layout a camera and LiDAR see, too)."""

    pole_spacing_m: float = 12.0
    n_signs: tuple[int, int] = (2, 5)

    def layout(self, base: LayoutConfig) -> LayoutConfig:
        return replace(
            base,
            scene_mix=(0.0, 0.0, 1.0),
            building_probability=1.0,
            parking_probability=1.0,
            pole_spacing_m=self.pole_spacing_m,
            n_signs=self.n_signs,
        )


@dataclass(frozen=True)
class Condition:
    """One named condition: the phenomena present (None: absent)."""

    name: str
    fog: Fog | None = None
    rain: Rain | None = None
    wet_road: WetRoad | None = None
    night: Night | None = None
    urban: Urban | None = None

    @property
    def is_clear(self) -> bool:
        parts = (self.fog, self.rain, self.wet_road, self.night, self.urban)
        return all(p is None for p in parts)

    @property
    def optical_extinction_per_m(self) -> float:
        """Extinction (1/m) of fog (Koschmieder, 3.912 / visibility) plus rain."""
        fog = _KOSCHMIEDER / self.fog.visibility_m if self.fog else 0.0
        rain = rain_optical_extinction_per_m(self.rain.rate_mm_h) if self.rain else 0.0
        return fog + rain

    def weather(self, base: Weather) -> Weather:
        """The optical weather of the LiDAR and camera: ``base`` when the condition has no
        fog or rain, else the ``Weather`` whose visibility matches the total extinction
        (its ``rain`` stays 0: the radar's rain is P.838 here, not the knob's)."""
        if self.fog is None and self.rain is None:
            return base
        visibility = _KOSCHMIEDER / self.optical_extinction_per_m  # > 0: fog or rain is set
        lo, hi = math.log(_VISIBILITY_DENSE_M), math.log(_VISIBILITY_CLEAR_M)
        level = (hi - math.log(visibility)) / (hi - lo)
        return Weather(fog=min(max(level, 0.0), 1.0), rain=base.rain)

    def layout(self, base: LayoutConfig) -> LayoutConfig:
        return base if self.urban is None else self.urban.layout(base)


CLEAR = Condition(CLEAR_NAME)
CONDITIONS: dict[str, Condition] = {
    c.name: c
    for c in (
        CLEAR,
        Condition("fog", fog=Fog(visibility_m=80.0)),
        Condition("rain", rain=Rain(rate_mm_h=25.0), wet_road=WetRoad()),
        Condition("night", night=Night()),
        Condition("urban_clutter", urban=Urban()),
    )
}
CONDITION_NAMES = tuple(CONDITIONS)


def condition(name: str) -> Condition:
    """The condition called ``name``; ConfigError naming the known ones otherwise."""
    try:
        return CONDITIONS[name]
    except KeyError:
        raise ConfigError(
            f"unknown condition {name!r}; known: {', '.join(CONDITION_NAMES)}"
        ) from None
