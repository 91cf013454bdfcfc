"""Beam pattern of a receiver subset: main-lobe width and peak side-lobe level of its array.

The virtual array of a subset is every enabled Tx position plus every kept Rx position along
azimuth (the profile's half-wavelength units; elevation offsets do not change the azimuth
pattern at elevation 0). Its array factor at boresight,
``AF(u) = |sum_v exp(j pi p_v u)| / D`` over ``u = sin(theta)`` in [-1, 1], gives

* the **main-lobe width**: the -3 dB width in u, converted to degrees at boresight
  (``2 asin(w / 2)``): what separates two cars at one range, i.e. cross-range resolution;
* the **peak side-lobe level** (dB below the peak): the largest lobe outside the main lobe's
  first nulls, over the whole visible region: what puts ghosts beside a strong target.

Pure numpy; one function per quantity, and a ranking of a subset among all subsets of its size.
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from .errors import ConfigError
from .profile import Profile

U_POINTS = 8193  # u grid over [-1, 1]: 2.4e-4 in u, far finer than any lobe of an 86-unit array


@dataclass(frozen=True)
class BeamPattern:
    """Main-lobe width (deg, -3 dB at boresight) and peak side-lobe level (dB, <= 0)."""

    rx: tuple[int, ...]
    width_deg: float
    psl_db: float


def virtual_azimuths(
    profile: Profile, rx: Sequence[int], tx: Sequence[int] | None = None
) -> list[int]:
    """Azimuth positions (half wavelengths) of the virtual channels of ``tx`` x ``rx``."""
    tx_list = range(profile.n_tx) if tx is None else tx
    return [profile.tx_az[t] + profile.rx_az[r] for t in tx_list for r in rx]


def _check(profile: Profile, rx: Sequence[int]) -> tuple[int, ...]:
    if len(rx) < 1 or len(set(rx)) != len(rx) or not all(0 <= r < profile.n_rx for r in rx):
        raise ConfigError(f"rx must be distinct indices in 0..{profile.n_rx - 1}, got {list(rx)}")
    return tuple(int(r) for r in rx)


def patterns(
    profile: Profile, subsets: Sequence[Sequence[int]], tx: Sequence[int] | None = None
) -> list[BeamPattern]:
    """Main-lobe width and peak side-lobe level of each subset's virtual array.

    The positions are integers, so each array is a histogram of element counts over the
    positions and every array factor is one row of a single matrix product.
    """
    subs = [_check(profile, s) for s in subsets]
    pos = [virtual_azimuths(profile, s, tx) for s in subs]
    n_pos = max(max(p) for p in pos) + 1
    counts = np.zeros((len(subs), n_pos))  # (S, P) elements per position
    for i, p in enumerate(pos):
        np.add.at(counts[i], p, 1.0)
    u = np.linspace(0.0, 1.0, U_POINTS // 2 + 1)  # the pattern is symmetric in u
    steer = np.exp(1j * np.pi * np.outer(np.arange(n_pos), u))  # (P, U)
    af = np.abs(counts @ steer) / counts.sum(axis=1, keepdims=True)  # (S, U), af[:, 0] = 1
    below = af < 10 ** (-3 / 20)
    if not below.any(axis=1).all():
        raise ConfigError("an array has no -3 dB point in the visible region")
    w_u = 2.0 * u[np.argmax(below, axis=1)]  # (S,) the -3 dB width in u
    rising = np.diff(af, axis=1) > 0  # the first null: where the pattern stops falling
    first_null = np.where(rising.any(axis=1), np.argmax(rising, axis=1), len(u) - 1)
    outside = np.arange(len(u))[None, :] >= first_null[:, None]
    side = np.where(outside, af, 0.0).max(axis=1)
    psl = 20.0 * np.log10(np.maximum(side, 1e-12))
    width = np.rad2deg(2.0 * np.arcsin(np.minimum(w_u / 2.0, 1.0)))
    return [BeamPattern(s, float(w), float(d)) for s, w, d in zip(subs, width, psl, strict=True)]


def pattern(profile: Profile, rx: Sequence[int], tx: Sequence[int] | None = None) -> BeamPattern:
    """Main-lobe width and peak side-lobe level of one subset's virtual array."""
    return patterns(profile, [rx], tx)[0]


def all_patterns(profile: Profile, k: int, tx: Sequence[int] | None = None) -> list[BeamPattern]:
    """The beam pattern of every k-subset of the profile's Rx (C(n_rx, k) of them)."""
    return patterns(profile, list(itertools.combinations(range(profile.n_rx), k)), tx)


def rank(subset: BeamPattern, population: Sequence[BeamPattern]) -> dict[str, int]:
    """1-based rank of ``subset`` among ``population`` by main-lobe width (1 = narrowest) and
    by side-lobe level (1 = lowest), ties counted in its favour."""
    return {
        "width_rank": 1 + sum(p.width_deg < subset.width_deg - 1e-9 for p in population),
        "psl_rank": 1 + sum(p.psl_db < subset.psl_db - 1e-9 for p in population),
        "of": len(population),
    }


def proxy_best(population: Sequence[BeamPattern], max_psl_db: float) -> BeamPattern:
    """The cheap beam-pattern proxy's choice: the narrowest main lobe among subsets whose peak
    side lobe is at most ``max_psl_db`` (the lowest side lobe breaks ties)."""
    ok = [p for p in population if p.psl_db <= max_psl_db]
    if not ok:
        raise ConfigError(f"no subset has a peak side lobe <= {max_psl_db} dB")
    return min(ok, key=lambda p: (round(p.width_deg, 6), p.psl_db))
