"""A condition's effects on the LiDAR: extinction, dropouts, false near returns, a wet road.

Extinction (two-way Beer-Lambert with the fog's and rain's optical extinction) and the extra
dropouts come through ``weather.Weather`` (``Condition.weather``) inside ``lidar.scan_lidar``.
Beside them:

- **False near returns in fog**: the fog's own backscatter close to the sensor exceeds the
  detection threshold on part of the beams, a cloud of low-intensity points within a few
  metres (Bijelic, Gruber and Ritter, "A benchmark for lidar sensors in fog", IEEE IV 2018).
  A beam sees one with the probability that it is scattered within ``_FOG_NEAR_M``,
  ``1 - exp(-beta d)``.
- **Rain drops**: a drop in the beam close to the sensor returns a point of low intensity;
  their number grows with the rain rate (Filgueira et al., "Quantifying the influence of rain
  in LiDAR performance", Measurement 2017, report rain points near the sensor and fewer
  far returns).
- **Wet road**: a water film reflects the beam away from the sensor, so the road returns
  less (``WetRoad.lidar_road_factor``) and its far returns drop under the threshold.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from .conditions import Condition
from .lidar import ROAD_REFLECTIVITY, LidarConfig, beam_directions, scan_lidar
from .scenes import Scene
from .weather import _KOSCHMIEDER, Weather

_FOG_NEAR_M = (0.5, 4.0)  # where fog backscatter clears the threshold
_RAIN_POINTS_PER_MM_H = 8.0  # drop returns per scan per mm/h (an assumption, not fitted)
_RAIN_NEAR_M = (1.0, 8.0)


def condition_scan(
    scene: Scene,
    config: LidarConfig,
    weather: Weather,
    condition: Condition,
    rng: np.random.Generator,
    rng_extra: np.random.Generator,
) -> npt.NDArray[np.float32]:
    """The scan (P, 4) under ``condition``: ``scan_lidar``'s, then the false returns drawn
    from ``rng_extra`` (the clear condition: exactly ``scan_lidar``'s)."""
    road = ROAD_REFLECTIVITY
    if condition.wet_road is not None:
        road = ROAD_REFLECTIVITY * condition.wet_road.lidar_road_factor
    scan = scan_lidar(scene, config, weather, rng, road_reflectivity=road)
    extra = []
    if condition.fog is not None:
        beta = _KOSCHMIEDER / condition.fog.visibility_m
        p_near = 1.0 - np.exp(-beta * (_FOG_NEAR_M[1] - _FOG_NEAR_M[0]))
        extra.append(near_returns(config, rng_extra, p_near, _FOG_NEAR_M))
    if condition.rain is not None:
        n_beams = config.n_beams * config.n_columns
        p_drop = min(_RAIN_POINTS_PER_MM_H * condition.rain.rate_mm_h / n_beams, 1.0)
        extra.append(near_returns(config, rng_extra, p_drop, _RAIN_NEAR_M))
    if not extra:
        return scan
    return np.concatenate([scan, *extra]).astype(np.float32)


def near_returns(
    config: LidarConfig,
    rng: np.random.Generator,
    probability: float,
    span_m: tuple[float, float],
) -> npt.NDArray[np.float32]:
    """False returns (P, 4): each beam with ``probability``, at a range uniform in ``span_m``,
    intensity under 5 %."""
    d = beam_directions(config)  # (N, 3)
    hit = rng.random(len(d)) < probability
    r = rng.uniform(*span_m, int(hit.sum()))
    pts = np.asarray(config.position_m) + r[:, None] * d[hit]
    inten = rng.uniform(0.0, 0.05, len(r))
    return np.concatenate([pts, inten[:, None]], axis=1).astype(np.float32)
