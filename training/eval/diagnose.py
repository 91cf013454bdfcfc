"""Which box quantity holds the AP back: AP with the ground truth substituted for one at a time.

For every prediction the nearest ground-truth box of its frame (BEV centre distance, within
``gate_m``) lends it one quantity -- ``z``, ``h``, ``heading``, ``size`` (w, l, h) or ``xy`` --
and the AP is scored again. The quantity whose substitution lifts the AP most is the next
bottleneck; a prediction with no box within the gate (a ghost) keeps its own values, so ghosts
still cost what they cost. Also the errors of the matched predictions by range band: range
(radial) and cross-range (tangential) offset of the centre, z and heading.

Prediction rows are (score, x, y, z, w, l, h, yaw), ground-truth rows (x, y, z, w, l, h, yaw),
as everywhere in ``training.eval``.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
import numpy.typing as npt

from .ap import evaluate

# prediction columns each quantity replaces, and the ground-truth columns it takes them from
QUANTITIES: dict[str, tuple[list[int], list[int]]] = {
    "z": ([3], [2]),
    "h": ([6], [5]),
    "heading": ([7], [6]),
    "size": ([4, 5, 6], [3, 4, 5]),
    "xy": ([1, 2], [0, 1]),
}
BANDS = ((0.0, 25.0), (25.0, 50.0), (50.0, 75.0), (75.0, 1e9))


def nearest_gt(pred: np.ndarray, gt: np.ndarray, gate_m: float) -> np.ndarray:
    """Index (P,) of each prediction's nearest ground-truth box by BEV centre, -1 beyond the
    gate or without ground truth."""
    if len(pred) == 0 or len(gt) == 0:
        return np.full(len(pred), -1)
    d = np.linalg.norm(pred[:, None, 1:3] - gt[None, :, 0:2], axis=-1)  # (P, G)
    j = d.argmin(axis=1)
    return np.where(d[np.arange(len(pred)), j] <= gate_m, j, -1)


def substitute(
    preds: Sequence[np.ndarray], gts: Sequence[np.ndarray], quantity: str, gate_m: float = 3.0
) -> list[np.ndarray]:
    """The predictions with ``quantity`` taken from their nearest ground-truth box."""
    if quantity not in QUANTITIES:
        raise ValueError(f"quantity must be one of {tuple(QUANTITIES)}, got {quantity!r}")
    cols, gcols = (np.asarray(c, dtype=np.int64) for c in QUANTITIES[quantity])
    out = []
    for p, g in zip(preds, gts, strict=True):
        p = np.array(p, dtype=np.float64).reshape(-1, 8)
        g = np.asarray(g, dtype=np.float64).reshape(-1, 7)
        j = nearest_gt(p, g, gate_m)
        hit = j >= 0
        p[np.ix_(hit, cols)] = g[np.ix_(j[hit], gcols)]
        out.append(p)
    return out


def matched_errors(
    preds: Sequence[np.ndarray],
    gts: Sequence[np.ndarray],
    min_score: float = 0.3,
    gate_m: float = 3.0,
) -> list[dict[str, Any]]:
    """Median |error| of the matched predictions (score >= ``min_score``) per range band:
    range and cross-range offset of the centre (m), z (m), heading (deg, modulo 180)."""
    rows: list[np.ndarray] = []
    for p, g in zip(preds, gts, strict=True):
        p = np.asarray(p, dtype=np.float64).reshape(-1, 8)
        g = np.asarray(g, dtype=np.float64).reshape(-1, 7)
        p = p[p[:, 0] >= min_score]
        j = nearest_gt(p, g, gate_m)
        p, t = p[j >= 0], g[j[j >= 0]]
        r_t = np.hypot(t[:, 0], t[:, 1])
        az = np.arctan2(t[:, 1], t[:, 0])
        d = p[:, 1:3] - t[:, 0:2]
        radial = d[:, 0] * np.cos(az) + d[:, 1] * np.sin(az)
        tangential = -d[:, 0] * np.sin(az) + d[:, 1] * np.cos(az)
        dyaw = np.rad2deg(np.abs((p[:, 7] - t[:, 6] + np.pi / 2) % np.pi - np.pi / 2))
        rows.append(np.column_stack([r_t, radial, tangential, p[:, 3] - t[:, 2], dyaw]))
    a = np.concatenate(rows) if rows else np.zeros((0, 5))
    out = []
    for lo, hi in BANDS:
        s = a[(a[:, 0] >= lo) & (a[:, 0] < hi)]
        med = np.median(np.abs(s[:, 1:]), axis=0) if len(s) else np.full(4, np.nan)
        out.append(
            {
                "band_m": [lo, None if hi >= 1e9 else hi],
                "n": int(len(s)),
                "range_m": float(med[0]),
                "cross_range_m": float(med[1]),
                "z_m": float(med[2]),
                "heading_deg": float(med[3]),
            }
        )
    return out


def substitution_table(
    preds: Sequence[npt.ArrayLike],
    gts: Sequence[npt.ArrayLike],
    ignore: Sequence[npt.ArrayLike] | None = None,
    gate_m: float = 3.0,
) -> dict[str, dict[str, float]]:
    """3D / BEV AP as predicted and with each quantity substituted (keys ``as predicted`` and
    the QUANTITIES)."""
    p = [np.asarray(x, dtype=np.float64).reshape(-1, 8) for x in preds]
    g = [np.asarray(x, dtype=np.float64).reshape(-1, 7) for x in gts]
    table = {}
    for name in ("as predicted", *QUANTITIES):
        cand = p if name == "as predicted" else substitute(p, g, name, gate_m)
        m = evaluate(cand, g, ignore=ignore)
        table[name] = {k: float(m[k]) for k in ("ap3d", "apbev", "ap3d_0_50", "ap3d_50_100")}
    return table
