"""Velocity of the detected boxes: its error on true positives, and an AP that requires it.

A prediction row with velocity is ``(score, x, y, z, w, l, h, yaw, vx, vy)``: its velocity
over ground (m/s, on the radar frame's axes). Ground truth per frame: the boxes (G, 7), their
velocity over ground (G, 2), their radial velocity relative to the radar (G,), positive
receding (the Doppler, ``training.data.synthetic.box_velocities``), and the radar's own
speed along +x. A prediction's radial velocity is what its box reports along its own line
of sight, relative to the radar: ``los_p . ((vx, vy) - (ego, 0))``, ``los_p`` its centre's
(x, y) over its 3D range (the ego speed comes from the vehicle's odometry, as it would on
the car).

The matching is the AP's (``training.eval.ap``, protocol ``"coco"``): within each range band
(centre range ``[0, 50)``, ``[50, 100)`` m and every box) the band's predictions take, in
descending score, the best free counted box of 3D IoU >= ``iou``, else the best free
ignored one (which drops the prediction). On the true positives: the 2D error
``|v_pred - v_gt|`` and the radial error ``|v_r pred - v_r gt|``, their median and 90th
percentile (numpy's linear interpolation; None without true positives). The velocity AP
(``ap3d_vel``) is the 3D AP with a true positive that must also lie within ``tol_mps`` of the
true 2D velocity; one outside it is a false positive, and its car stays missed.

The AP functions of ``training.eval.ap`` are not touched: the numbers there stay what they
were, with or without velocity.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from deeperradar.hwconfig.errors import ConfigError, DataError

from .ap import BANDS, PRED_DIM, assign, average_precision
from .boxes3d import check_boxes, iou_matrices

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]
IntArray = npt.NDArray[np.int64]

VELOCITY_PRED_DIM = PRED_DIM + 2  # ... yaw, vx, vy
VELOCITY_TOL_MPS = 1.0  # the velocity AP's tolerance on |v_pred - v_gt|
PERCENTILE = 90.0


@dataclass(frozen=True)
class VelocityTruth:
    """One frame's velocity labels: over ground (G, 2), radial (G,), the ego speed (m/s)."""

    ground: FloatArray
    radial: FloatArray
    ego_speed_mps: float

    def __post_init__(self) -> None:
        g = np.asarray(self.ground, dtype=np.float64).reshape(-1, 2)
        r = np.asarray(self.radial, dtype=np.float64).reshape(-1)
        if len(g) != len(r):
            raise DataError(f"{len(g)} velocities but {len(r)} radial velocities")
        if not (np.all(np.isfinite(g)) and np.all(np.isfinite(r))):
            raise DataError("velocity labels hold non-finite values")
        object.__setattr__(self, "ground", g)
        object.__setattr__(self, "radial", r)
        object.__setattr__(self, "ego_speed_mps", float(self.ego_speed_mps))


def radial_of(pred: npt.ArrayLike, ego_speed_mps: float) -> FloatArray:
    """Radial velocity (P,) that prediction rows (P, 10) report, relative to the radar."""
    p = np.asarray(pred, dtype=np.float64).reshape(-1, VELOCITY_PRED_DIM)
    los = p[:, 1:3] / np.maximum(np.linalg.norm(p[:, 1:4], axis=1, keepdims=True), 1e-6)
    rel = p[:, 8:10] - np.array([ego_speed_mps, 0.0])  # (P, 2)
    out: FloatArray = np.einsum("pi,pi->p", los, rel)
    return out


def _stats(err: FloatArray) -> dict[str, float | None]:
    if len(err) == 0:
        return {"median": None, "p90": None}
    return {"median": float(np.median(err)), "p90": float(np.percentile(err, PERCENTILE))}


def _check(
    preds: Sequence[npt.ArrayLike],
    gts: Sequence[npt.ArrayLike],
    truth: Sequence[VelocityTruth],
    ignore: Sequence[npt.ArrayLike] | None,
) -> tuple[list[FloatArray], list[FloatArray], list[BoolArray]]:
    if not len(preds) == len(gts) == len(truth):
        raise DataError(f"{len(preds)} prediction, {len(gts)} box and {len(truth)} label frames")
    p_out, g_out, i_out = [], [], []
    for i, (p, g, t) in enumerate(zip(preds, gts, truth, strict=True)):
        arr = np.asarray(p, dtype=np.float64)
        arr = arr.reshape(0, VELOCITY_PRED_DIM) if arr.size == 0 else arr
        if arr.ndim != 2 or arr.shape[1] != VELOCITY_PRED_DIM or not np.all(np.isfinite(arr)):
            raise DataError(f"frame {i}: predictions must be finite (P, 10), got {arr.shape}")
        boxes = check_boxes(g, f"frame {i}: ground-truth boxes")
        if len(t.ground) != len(boxes):
            raise DataError(f"frame {i}: {len(t.ground)} velocities for {len(boxes)} boxes")
        flags = np.zeros(len(boxes), bool) if ignore is None else np.asarray(ignore[i], bool)
        if flags.shape != (len(boxes),):
            raise DataError(f"frame {i}: ignore flags {flags.shape} for {len(boxes)} boxes")
        p_out.append(arr[np.argsort(-arr[:, 0], kind="stable")])
        g_out.append(boxes)
        i_out.append(flags)
    return p_out, g_out, i_out


def velocity_metrics(
    preds: Sequence[npt.ArrayLike],
    gts: Sequence[npt.ArrayLike],
    truth: Sequence[VelocityTruth],
    ignore: Sequence[npt.ArrayLike] | None = None,
    iou: float = 0.5,
    tol_mps: float = VELOCITY_TOL_MPS,
) -> dict[str, Any]:
    """Velocity errors of true positives and the velocity AP, overall and per range band.

    ``preds[i]`` (P_i, 10), ``gts[i]`` (G_i, 7), ``truth[i]`` frame i's labels, ``ignore[i]``
    (G_i,) its unobservable boxes (DontCare, as in the AP). Keys, each also with the band
    suffixes ``_0_50`` and ``_50_100``: ``ap3d_vel``, ``n_tp``, ``err2d_median``,
    ``err2d_p90``, ``err_radial_median``, ``err_radial_p90`` (m/s), and ``iou``, ``tol_mps``.
    """
    if not (0.0 < iou <= 1.0) or not (tol_mps > 0.0 and np.isfinite(tol_mps)):
        raise ConfigError(f"need 0 < iou <= 1 and a positive tolerance, got {iou}, {tol_mps}")
    p_list, g_list, i_list = _check(preds, gts, truth, ignore)
    ious = [iou_matrices(p[:, 1:8], g)[1] for p, g in zip(p_list, g_list, strict=True)]
    out: dict[str, Any] = {"iou": float(iou), "tol_mps": float(tol_mps), "kind": "3d"}
    for suffix, band in BANDS.items():
        scores, hits, err2d, err_r = [], [], [], []
        n_gt = 0
        for p, g, ign, t, m in zip(p_list, g_list, i_list, truth, ious, strict=True):
            pm, gm = _band(p[:, 1:4], band), _band(g[:, :3], band)
            box, dropped = assign(m[pm][:, gm], iou, ign[gm])
            keep = ~dropped
            n_gt += int((~ign[gm]).sum())
            pb = p[pm][keep]
            gb = box[keep]  # (D,) index into the band's boxes, -1 for a false positive
            tp = gb >= 0
            e2 = np.linalg.norm(pb[tp, 8:10] - t.ground[gm][gb[tp]], axis=1)
            er = np.abs(radial_of(pb[tp], t.ego_speed_mps) - t.radial[gm][gb[tp]])
            within = np.zeros(len(pb), dtype=bool)
            within[np.flatnonzero(tp)] = e2 <= tol_mps
            scores.append(pb[:, 0])
            hits.append(within)
            err2d.append(e2)
            err_r.append(er)
        none = [np.zeros(0)]
        e2_all, er_all = np.concatenate(err2d + none), np.concatenate(err_r + none)
        hit_all = np.concatenate(hits + [np.zeros(0, dtype=bool)])
        curve = average_precision(np.concatenate(scores + none), hit_all, n_gt)
        out[f"ap3d_vel{suffix}"] = curve.ap
        out[f"n_tp{suffix}"] = len(e2_all)
        for name, err in (("err2d", e2_all), ("err_radial", er_all)):
            for stat, value in _stats(err).items():
                out[f"{name}_{stat}{suffix}"] = value
    return out


def _band(centres: FloatArray, band: tuple[float, float] | None) -> BoolArray:
    """Boxes whose centre range lies in ``[lo, hi)`` (all for None), as the AP's bands."""
    if band is None:
        return np.ones(len(centres), dtype=bool)
    r = np.linalg.norm(centres, axis=1)
    inside: BoolArray = (r >= band[0]) & (r < band[1])
    return inside
