"""A condition's effects on the camera's light: night (low light, sensor noise, headlights)
and rain (streaks, drops on the lens). Fog's and rain's contrast loss with depth is the
Koschmieder blend of ``camera.render_radiance`` (``weather.Weather``).

All functions take the rendered light as RGB float (H, W, 3) on the 0-255 scale of a day
exposure and return the same shape; randomness comes from the condition's camera stream.

- **Night**: the scene is lit at ``Night.ambient`` of the day's level, plus the ego's low
  beams, whose illuminance falls with the inverse square of the distance, and the other
  cars' lamps, which emit at their day brightness and bloom (light scattered in the lens,
  a Gaussian core of the glare spread function; Vos, "Disability glare -- a state of the art
  report", CIE J. 1984). The sensor then shows its noise as the EMVA 1288 linear model has
  it: photo-electrons with Poisson shot noise (variance = mean) plus read noise, amplified
  by the gain auto-exposure applies to reach a usable level (at most ``Night.max_gain``).
- **Rain**: falling drops imaged during the exposure are short, slanted, translucent streaks
  a few percent brighter than what lies behind them (Garg and Nayar, "Vision and rain",
  IJCV 2007); drops on the lens or windscreen are discs that show a blurred image (a drop
  acts as a lens far out of focus; Roser and Geiger, ICCV workshops 2009).
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt
from scipy.ndimage import gaussian_filter

from .conditions import Condition, Night, Rain

FloatArray = npt.NDArray[np.float64]

_STREAKS_PER_MM_H = 6.0  # streaks per frame of 256 x 128 pixels per mm/h (visual calibration)
_LENS_DROPS_PER_MM_H = 0.12
_STREAK_RGB = 225.0


def apply_condition(
    rgb: FloatArray,
    depth: FloatArray,
    lamps: npt.NDArray[np.bool_],
    condition: Condition,
    rng: np.random.Generator,
) -> FloatArray:
    """The light (H, W, 3) after the condition's rain and then its night."""
    if condition.rain is not None:
        rgb = rain_streaks(rgb, condition.rain, rng)
        rgb = lens_drops(rgb, condition.rain, rng)
    if condition.night is not None:
        rgb = night_light(rgb, depth, lamps, condition.night)
        rgb = sensor_at_night(rgb, condition.night, rng)
    return rgb


def night_light(
    rgb: FloatArray, depth: FloatArray, lamps: npt.NDArray[np.bool_], night: Night
) -> FloatArray:
    """The scene at night: ambient light, the low beams (1/d^2), lamps that emit and bloom."""
    h = depth.shape[0]
    light = np.full(depth.shape, night.ambient)  # (H, W)
    if night.headlights:
        # Low beams light what is below the horizon (the image's middle row, the camera looks
        # level) and near: the road and the cars ahead.
        below = (np.arange(h) >= h // 2)[:, None]
        beam = np.minimum((night.headlight_reach_m / np.maximum(depth, 0.1)) ** 2, 1.0)
        light = light + np.where(below, beam, 0.0)
    out = rgb * np.minimum(light, 1.0)[..., None]
    emit = np.where(lamps[..., None], rgb, 0.0)  # (H, W, 3) the lamps at day brightness
    out = np.where(lamps[..., None], rgb, out)
    glare = gaussian_filter(emit, sigma=(night.bloom_px, night.bloom_px, 0.0))
    result: FloatArray = out + 4.0 * glare
    return result


def sensor_at_night(rgb: FloatArray, night: Night, rng: np.random.Generator) -> FloatArray:
    """EMVA 1288: electrons with shot and read noise, times the auto-exposure gain."""
    electrons = np.maximum(rgb, 0.0) / 255.0 * night.full_well_e  # (H, W, 3)
    mean = float(np.mean(electrons))
    target = 0.18 * night.full_well_e  # mid-grey, what auto-exposure aims for
    gain = float(np.clip(target / max(mean, 1e-9), 1.0, night.max_gain))
    noise = np.sqrt(electrons) * rng.standard_normal(rgb.shape)
    noise += night.read_noise_e * rng.standard_normal(rgb.shape)
    out: FloatArray = (electrons + noise) * gain / night.full_well_e * 255.0
    return out


def rain_streaks(rgb: FloatArray, rain: Rain, rng: np.random.Generator) -> FloatArray:
    """Translucent slanted streaks of falling drops, more of them the harder it rains."""
    h, w = rgb.shape[:2]
    n = int(rng.poisson(_STREAKS_PER_MM_H * rain.rate_mm_h * (h * w) / (256 * 128)))
    x0, y0 = rng.uniform(0, w, n), rng.uniform(-0.1 * h, h, n)
    length = rng.uniform(0.03, 0.12, n) * h  # exposure x fall speed, in pixels
    slant = rng.normal(0.2, 0.05, n)  # radians from the vertical: wind and ego motion
    alpha = rng.uniform(0.06, 0.18, n)
    t = np.linspace(0.0, 1.0, 16)  # (T,)
    xs = np.rint(x0[:, None] + t * length[:, None] * np.sin(slant)[:, None]).astype(np.int64)
    ys = np.rint(y0[:, None] + t * length[:, None] * np.cos(slant)[:, None]).astype(np.int64)
    ok = (xs >= 0) & (xs < w) & (ys >= 0) & (ys < h)  # (n, T)
    cover = np.zeros((h, w))
    np.maximum.at(cover, (ys[ok], xs[ok]), np.broadcast_to(alpha[:, None], ok.shape)[ok])
    out: FloatArray = rgb * (1.0 - cover[..., None]) + _STREAK_RGB * cover[..., None]
    return out


def lens_drops(rgb: FloatArray, rain: Rain, rng: np.random.Generator) -> FloatArray:
    """Drops on the lens: discs that show the image blurred and a little darker."""
    h, w = rgb.shape[:2]
    n = int(rng.poisson(_LENS_DROPS_PER_MM_H * rain.rate_mm_h))
    if n == 0:
        return rgb
    cx, cy = rng.uniform(0, w, n), rng.uniform(0, h, n)
    radius = rng.uniform(0.03, 0.08, n) * h
    yy, xx = np.mgrid[0:h, 0:w]
    inside = np.zeros((h, w), dtype=bool)
    for k in range(n):  # a handful of drops
        inside |= (xx - cx[k]) ** 2 + (yy - cy[k]) ** 2 <= radius[k] ** 2
    blurred = gaussian_filter(rgb, sigma=(0.04 * h, 0.04 * h, 0.0)) * 0.85
    out: FloatArray = np.where(inside[..., None], blurred, rgb)
    return out
