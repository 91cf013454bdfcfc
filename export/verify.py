"""Verification of an export: ONNX Runtime against PyTorch, box by box, and AP against AP.

Each frame's boxes (score, x, y, z, w, l, h, yaw) are paired one to one (a minimum-cost
assignment, ``scipy.optimize.linear_sum_assignment``), so two copies of one box cannot both
stand for it and a box the other side lost is found. A pair agrees when every field is within
its tolerance: score, centre distance (x, y, z), each size (w, l, h), yaw as an angle and,
for a model with the velocity head (boxes of 10 columns), the velocity (vx, vy). The
decoder's yaw is a heading (``atan2`` of the regressed sin/cos, wrapped to (-pi, pi]): a box
turned by pi is another heading, so yaw is compared modulo 2 pi and no finer.

One disagreement is legitimate: the decoder keeps the top K peaks, and where boxes near the
cut score within the score tolerance of it, a rounding difference decides which of them is
kept. A pair of two different boxes (centres apart) that both score within the tolerance of
the frame's lowest kept score is counted as ``at_cut`` and not as a failure; anywhere else an
unpaired or disagreeing box fails, and so does a box at the cut with a wrong size or yaw.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
import onnxruntime as ort
from scipy.optimize import linear_sum_assignment

from deeperradar.hwconfig.errors import ExportError
from deeperradar.runtime.runner import SessionConfig

SCORE_TOL = 1e-4  # |score_onnx - score_torch|
CENTRE_TOL_M = 0.01  # box centre distance (x, y, z), metres
SIZE_TOL_M = 0.01  # each of w, l, h, metres
YAW_TOL_RAD = 1e-3  # heading, as an angle (modulo 2 pi)
# |v_onnx - v_torch|, m/s: the velocity is 10 m/s times a regressed channel (the sizes'
# exp(log size) of a few metres scale it alike), so it holds the size's tolerance
VELOCITY_TOL_MPS = 0.01
AP_TOL = 0.1  # AP points (percent), exported vs PyTorch
BOX_FIELDS = 8  # score, x, y, z, w, l, h, yaw
VELOCITY_BOX_FIELDS = 10  # ... yaw, vx, vy
_NO_PAIR = 1e9  # cost of leaving a box unpaired (any real pair costs less)


def session(model: bytes, threads: int = 1) -> ort.InferenceSession:
    """A CPU ONNX Runtime session for small machines: fixed threads, sequential, no spinning."""
    opts = SessionConfig(intra_op_threads=threads).session_options()  # the vehicle's
    try:
        return ort.InferenceSession(model, opts, providers=["CPUExecutionProvider"])
    except Exception as err:  # ORT raises its own exception types for a bad graph
        raise ExportError(f"ONNX Runtime cannot load the exported graph: {err}") from err


@dataclass(frozen=True)
class BoxTolerance:
    """How far a box may be from its reference and still be the same box."""

    score: float = SCORE_TOL
    centre_m: float = CENTRE_TOL_M
    size_m: float = SIZE_TOL_M
    yaw_rad: float = YAW_TOL_RAD
    velocity_mps: float = VELOCITY_TOL_MPS

    def as_array(self, velocity: bool = False) -> np.ndarray:
        """The tolerances (4,) of score, centre, size, yaw; (5,) with the velocity's."""
        fields = [self.score, self.centre_m, self.size_m, self.yaw_rad]
        return np.array(fields + [self.velocity_mps] if velocity else fields)


@dataclass(frozen=True)
class Agreement:
    """How closely two sets of per-frame boxes agree, pair by pair (see the module docstring)."""

    frames: int
    boxes: int  # reference boxes
    max_score_diff: float
    max_centre_diff_m: float
    max_size_diff_m: float
    max_yaw_diff_rad: float
    unmatched: int  # boxes of either side with no partner within tolerance (not at the cut)
    at_cut: int  # pairs excused as near-ties at the top-K cut
    swapped: int  # pairs matched out of score order (near-equal scores)
    tol: BoxTolerance = BoxTolerance()  # what the pairs were held to
    max_velocity_diff_mps: float | None = None  # boxes with velocity only

    def failures(self) -> list[str]:
        """What exceeds the tolerance, one phrase each; empty when the two sides agree."""
        t = self.tol
        out = []
        checks = [
            ("score", self.max_score_diff, t.score, ""),
            ("centre", self.max_centre_diff_m, t.centre_m, " m"),
            ("size", self.max_size_diff_m, t.size_m, " m"),
            ("yaw", self.max_yaw_diff_rad, t.yaw_rad, " rad"),
        ]
        if self.max_velocity_diff_mps is not None:
            checks.append(("velocity", self.max_velocity_diff_mps, t.velocity_mps, " m/s"))
        for name, value, allowed, unit in checks:
            if not value <= allowed:  # NaN fails too
                out.append(f"max {name} diff {value:.3g}{unit} (allowed {allowed:g}{unit})")
        if self.unmatched:
            out.append(f"{self.unmatched} box(es) without a partner (lost, added or duplicated)")
        return out

    def ok(self) -> bool:
        return not self.failures()

    def to_dict(self) -> dict[str, Any]:
        out = asdict(self)
        if self.max_velocity_diff_mps is None:  # the record of an export without velocity
            del out["max_velocity_diff_mps"], out["tol"]["velocity_mps"]
        return out


def yaw_diff(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """|a - b| as an angle in [0, pi] (headings: -pi + e and pi - e are 2 e apart)."""
    out: np.ndarray = np.abs(np.remainder(a - b + np.pi, 2.0 * np.pi) - np.pi)
    return out


def field_diffs(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Boxes a (N, 8) and b (M, 8) -> (N, M, 4): |score|, centre distance, max |size|, |yaw|;
    boxes of 10 columns -> (N, M, 5), then |v_a - v_b|."""
    score = np.abs(a[:, None, 0] - b[None, :, 0])  # (N, M)
    centre = np.linalg.norm(a[:, None, 1:4] - b[None, :, 1:4], axis=-1)  # (N, M)
    size = np.abs(a[:, None, 4:7] - b[None, :, 4:7]).max(axis=-1)  # (N, M)
    yaw = yaw_diff(a[:, None, 7], b[None, :, 7])  # (N, M)
    diffs = [score, centre, size, yaw]
    if a.shape[1] == VELOCITY_BOX_FIELDS:
        diffs.append(np.linalg.norm(a[:, None, 8:10] - b[None, :, 8:10], axis=-1))  # (N, M)
    return np.stack(diffs, axis=-1)


def pair_boxes(a: np.ndarray, b: np.ndarray, tol: BoxTolerance) -> tuple[np.ndarray, np.ndarray]:
    """One-to-one pairs (rows of a, rows of b) of least total cost, cost = worst diff / tol."""
    if len(a) == 0 or len(b) == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    velocity = a.shape[1] == VELOCITY_BOX_FIELDS
    cost = (field_diffs(a, b) / tol.as_array(velocity)).max(axis=-1)  # (N, M)
    cost = np.where(np.isfinite(cost), np.minimum(cost, _NO_PAIR), _NO_PAIR)
    rows, cols = linear_sum_assignment(cost)
    return rows, cols


def _check_frames(ours: Sequence[np.ndarray], ref: Sequence[np.ndarray]) -> bool:
    """Whether the boxes carry velocity (10 columns on both sides; 8: none)."""
    if len(ours) != len(ref) or not ours:
        raise ExportError(f"need the same, non-zero number of frames, got {len(ours)}, {len(ref)}")
    width = ref[0].shape[1] if ref[0].ndim == 2 else -1
    for a, b in zip(ours, ref, strict=True):
        if (
            a.ndim != 2
            or b.ndim != 2
            or width not in (BOX_FIELDS, VELOCITY_BOX_FIELDS)
            or a.shape[1] != width
            or b.shape[1] != width
        ):
            raise ExportError(
                f"boxes must be (K, 8) or (K, 10) alike on both sides, got {a.shape}, {b.shape}"
            )
    return width == VELOCITY_BOX_FIELDS


def compare_boxes(
    ours: Sequence[np.ndarray], ref: Sequence[np.ndarray], tol: BoxTolerance | None = None
) -> Agreement:
    """Compare per-frame (K, 8) boxes ``ours`` with ``ref`` (score, x, y, z, w, l, h, yaw),
    or (K, 10) boxes with their velocity (vx, vy) too."""
    t = tol or BoxTolerance()
    velocity = _check_frames(ours, ref)
    allowed = t.as_array(velocity)
    worst = np.zeros(len(allowed))  # score, centre, size, yaw (, velocity) over the pairs
    unmatched = at_cut = swapped = n_ref = 0
    for a_raw, b_raw in zip(ours, ref, strict=True):
        a = a_raw[np.argsort(-a_raw[:, 0], kind="stable")].astype(np.float64)
        b = b_raw[np.argsort(-b_raw[:, 0], kind="stable")].astype(np.float64)
        n_ref += len(b)
        rows, cols = pair_boxes(a, b, t)
        unmatched += len(a) + len(b) - 2 * len(rows)
        cut = max(a[:, 0].min(), b[:, 0].min()) + t.score if len(a) and len(b) else -np.inf
        for i, j in zip(rows, cols, strict=True):
            d = field_diffs(a[i : i + 1], b[j : j + 1])[0, 0]  # (4,) or (5,)
            d = np.where(np.isfinite(d), d, np.inf)  # a NaN field fails, never passes
            if np.all(d <= allowed):
                swapped += int(i != j)
            elif len(a) == len(b) and d[1] > t.centre_m and a[i, 0] <= cut and b[j, 0] <= cut:
                at_cut += 1  # two different boxes at the cut: a near-tie chose
                continue
            else:
                unmatched += 2
            worst = np.maximum(worst, d)
    s, c, z, y = (float(v) for v in worst[:4])
    v = float(worst[4]) if velocity else None
    return Agreement(len(ours), n_ref, s, c, z, y, unmatched, at_cut, swapped, t, v)


def ap_columns(boxes: Sequence[np.ndarray]) -> list[np.ndarray]:
    """Per-frame boxes as the AP reads them: the first 8 columns (velocity apart)."""
    return [b[:, :BOX_FIELDS] for b in boxes]


def ap_summary(metrics: dict[str, Any]) -> dict[str, float | None]:
    """The AP figures of ``training.eval.evaluate`` output, in percent (NaN as None)."""
    keys = ("ap3d", "ap3d_0_50", "ap3d_50_100", "apbev")
    out: dict[str, float | None] = {}
    for key in keys:
        value = metrics.get(key)
        out[key] = None if value is None or not np.isfinite(value) else float(value)
    return out


def ap_gap(ours: dict[str, Any], ref: dict[str, Any], key: str = "ap3d") -> float:
    """|AP exported - AP reference| of ``key`` in AP points (0 when both are undefined)."""
    a, b = ours.get(key), ref.get(key)
    if a is None and b is None:
        return 0.0
    if a is None or b is None:
        return float("inf")
    return abs(float(a) - float(b))
