"""Verification of an export: ONNX Runtime against PyTorch, box by box, and AP against AP.

Boxes are compared per frame in descending score. Row i of one side is compared with row i
of the other; where two boxes of nearly equal score (within the score tolerance) swap places,
the row is matched with the box of the other side that has its score, and the swap is counted.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
import onnxruntime as ort

from deeperradar.hwconfig.errors import ExportError
from deeperradar.runtime.runner import SessionConfig

SCORE_TOL = 1e-4  # |score_onnx - score_torch|
CENTRE_TOL_M = 0.01  # box centre distance (x, y, z), metres
AP_TOL = 0.1  # AP points (percent), exported vs PyTorch


def session(model: bytes, threads: int = 1) -> ort.InferenceSession:
    """A CPU ONNX Runtime session for small machines: fixed threads, sequential, no spinning."""
    opts = SessionConfig(intra_op_threads=threads).session_options()  # the vehicle's
    try:
        return ort.InferenceSession(model, opts, providers=["CPUExecutionProvider"])
    except Exception as err:  # ORT raises its own exception types for a bad graph
        raise ExportError(f"ONNX Runtime cannot load the exported graph: {err}") from err


@dataclass(frozen=True)
class Agreement:
    """How closely two sets of per-frame boxes agree (see the module docstring)."""

    frames: int
    boxes: int
    max_score_diff: float
    max_centre_diff_m: float
    max_abs_diff: float  # every column, row against row in score order
    swapped: int  # rows matched out of order (near-equal scores)

    def ok(self, score_tol: float = SCORE_TOL, centre_tol_m: float = CENTRE_TOL_M) -> bool:
        return self.max_score_diff <= score_tol and self.max_centre_diff_m <= centre_tol_m

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def _by_score(boxes: np.ndarray) -> np.ndarray:
    return boxes[np.argsort(-boxes[:, 0], kind="stable")]


def compare_boxes(
    ours: Sequence[np.ndarray], ref: Sequence[np.ndarray], score_tol: float = SCORE_TOL
) -> Agreement:
    """Compare per-frame (K, 8) boxes ``ours`` with ``ref`` (score, x, y, z, w, l, h, yaw)."""
    if len(ours) != len(ref) or not ours:
        raise ExportError(f"need the same, non-zero number of frames, got {len(ours)}, {len(ref)}")
    score = centre = absdiff = 0.0
    swapped = n_boxes = 0
    for a_raw, b_raw in zip(ours, ref, strict=True):
        if a_raw.shape != b_raw.shape or a_raw.ndim != 2 or a_raw.shape[1] != 8:
            raise ExportError(
                f"boxes must be (K, 8) on both sides, got {a_raw.shape}, {b_raw.shape}"
            )
        a, b = _by_score(a_raw.astype(np.float64)), _by_score(b_raw.astype(np.float64))
        n_boxes += len(a)
        score = max(score, float(np.abs(a[:, 0] - b[:, 0]).max()))
        absdiff = max(absdiff, float(np.abs(a - b).max()))
        for i in range(len(a)):
            d = float(np.linalg.norm(a[i, 1:4] - b[i, 1:4]))
            if d > CENTRE_TOL_M:
                near = np.flatnonzero(np.abs(b[:, 0] - a[i, 0]) <= score_tol)
                if near.size:
                    alt = float(np.linalg.norm(b[near, 1:4] - a[i, 1:4], axis=1).min())
                    if alt < d:
                        d = alt
                        swapped += 1
            centre = max(centre, d)
    return Agreement(len(ours), n_boxes, score, centre, absdiff, swapped)


def ap_summary(metrics: dict[str, Any]) -> dict[str, float | None]:
    """The AP figures of ``training.eval.evaluate`` output, in percent (NaN as None)."""
    keys = ("ap3d", "ap3d_0_50", "ap3d_50_100", "apbev")
    out: dict[str, float | None] = {}
    for key in keys:
        value = metrics.get(key)
        out[key] = None if value is None or not np.isfinite(value) else float(value)
    return out


def ap_gap(ours: dict[str, Any], ref: dict[str, Any]) -> float:
    """|AP3D exported - AP3D PyTorch| in AP points (0 when both are undefined)."""
    a, b = ours.get("ap3d"), ref.get("ap3d")
    if a is None and b is None:
        return 0.0
    if a is None or b is None:
        return float("inf")
    return abs(float(a) - float(b))
