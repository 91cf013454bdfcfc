"""The INT8 gate: an INT8 graph ships only if it finds what the verified fp32 graph finds.

Checked on the held-out frames, against the fp32 graph (itself within ``verify.AP_TOL`` of
PyTorch), with tolerances fit for 8-bit arithmetic rather than for float rounding:

- **AP**: AP3D and APBEV of INT8 within ``ap_tol`` (1 point) of fp32's;
- **matched boxes**: the boxes a user sees are those scoring >= ``min_score`` (0.3, the
  demo's threshold). Recall is the fraction of fp32's visible boxes that an INT8 box pairs
  with one to one (BEV IoU >= ``match_iou`` or centres within ``centre_tol_m``), among INT8
  boxes scoring >= ``min_score - score_margin``; precision the same the other way round;
  both must be >= ``min_matched`` (0.95);
- **box count**: the fraction of frames whose visible boxes are the same both ways (every box
  paired, under the same margin) must be >= ``min_same_frames`` (0.9);
- **evidence**: at least ``min_frames`` (8) frames and ``min_boxes`` (8) visible fp32 boxes,
  so that "recall 1.0" never means "1.0 of nothing".

The margin is hysteresis: INT8 moves scores by a few hundredths, so a box at 0.31 in fp32 and
0.29 in INT8 is the same detection, while a box that INT8 drops to noise or invents is not.
The raw count change (frames whose number of boxes >= ``min_score`` differs, no margin) is
reported beside it: it is what a stream shows, but it flips on any box sitting at the threshold.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np
from scipy.optimize import linear_sum_assignment

from deeperradar.hwconfig.errors import ConfigError, ExportError
from deeperradar.training.eval.boxes3d import iou_bev

from .verify import ap_gap

_FAR = 1e9  # cost of a pair outside the match tolerance


@dataclass(frozen=True)
class Int8Gate:
    """The INT8 gate's thresholds (see the module docstring for why these)."""

    ap_tol: float = 1.0  # AP points, INT8 vs fp32
    min_score: float = 0.3
    score_margin: float = 0.05
    match_iou: float = 0.5  # BEV
    centre_tol_m: float = 0.5
    min_matched: float = 0.95  # recall and precision of the visible boxes
    min_same_frames: float = 0.9
    # A verdict needs evidence: on too few frames, or with (next to) no box the fp32 graph
    # shows, recall and precision are "1.0" of nothing and the gate would pass anything.
    min_frames: int = 8
    min_boxes: int = 8  # fp32 boxes scoring >= min_score, over all frames

    def __post_init__(self) -> None:
        if not 0.0 <= self.min_score <= 1.0:
            raise ConfigError(f"the INT8 gate's min_score must be in [0, 1], got {self.min_score}")
        for name in ("min_frames", "min_boxes"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ConfigError(f"the INT8 gate's {name} must be an integer >= 1, got {value!r}")


@dataclass(frozen=True)
class Int8Agreement:
    """How the INT8 graph's boxes and AP compare with the fp32 graph's on the same frames."""

    frames: int
    fp32_boxes: int  # visible (>= min_score) over all frames
    int8_boxes: int
    recall: float  # fp32 visible boxes paired with an INT8 box
    precision: float  # INT8 visible boxes paired with an fp32 box
    same_frames: float  # fraction of frames whose visible boxes agree both ways
    count_changed_frames: int  # frames whose raw count >= min_score differs
    max_score_diff: float  # over the pairs
    max_centre_diff_m: float
    ap: dict[str, float | None]  # ap3d/apbev of fp32 and int8, and the larger gap
    gate: Int8Gate = field(default_factory=Int8Gate)

    def failures(self) -> list[str]:
        """What the gate refuses, one phrase each; empty when INT8 may ship."""
        g, out = self.gate, []
        if self.frames < g.min_frames:
            out.append(
                f"only {self.frames} held-out frames (a verdict needs >= {g.min_frames}: "
                "--ap-frames)"
            )
        if self.fp32_boxes < g.min_boxes:
            out.append(
                f"the fp32 graph shows only {self.fp32_boxes} boxes >= {g.min_score:g} on "
                f"{self.frames} frames (a verdict needs >= {g.min_boxes}): recall and precision "
                "would be vacuous (lower --int8-min-score, or more --ap-frames)"
            )
        gap = self.ap["gap"]
        if gap is None or not gap <= g.ap_tol:
            apart = "one of them undefined" if gap is None else f"{gap:.2f} points apart"
            a = {k: "undefined" if v is None else f"{v:.2f}" for k, v in self.ap.items()}
            out.append(
                f"AP3D {a['ap3d_int8']} / APBEV {a['apbev_int8']} vs fp32 "
                f"{a['ap3d_fp32']} / {a['apbev_fp32']}: {apart} (allowed {g.ap_tol:g})"
            )
        matched = (
            ("recall", self.recall, self.fp32_boxes),
            ("precision", self.precision, self.int8_boxes),
        )
        for name, value, n in matched:
            if not value >= g.min_matched:
                out.append(
                    f"matched-box {name} {value:.3f} of {n} boxes >= {g.min_score:g} "
                    f"(needs {g.min_matched:g})"
                )
        if not self.same_frames >= g.min_same_frames:
            out.append(
                f"the boxes differ on {1.0 - self.same_frames:.0%} of {self.frames} frames "
                f"(allowed {1.0 - g.min_same_frames:.0%})"
            )
        return out

    def ok(self) -> bool:
        return not self.failures()

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def pair_visible(
    ref: np.ndarray, cand: np.ndarray, gate: Int8Gate
) -> tuple[np.ndarray, np.ndarray]:
    """One-to-one pairs of boxes ref (N, 8) and cand (M, 8) within the match tolerance."""
    if len(ref) == 0 or len(cand) == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    centre = np.linalg.norm(ref[:, None, 1:4] - cand[None, :, 1:4], axis=-1)  # (N, M)
    near = (iou_bev(ref[:, 1:8], cand[:, 1:8]) >= gate.match_iou) | (centre <= gate.centre_tol_m)
    rows, cols = linear_sum_assignment(np.where(near, centre, _FAR))
    keep = near[rows, cols]
    return rows[keep], cols[keep]


def _visible_pairs(
    ref: np.ndarray, other: np.ndarray, gate: Int8Gate
) -> tuple[int, np.ndarray, np.ndarray]:
    """Visible boxes of ``ref``, and their pairs among ``other``'s boxes above the margin."""
    seen = ref[ref[:, 0] >= gate.min_score]
    cand = other[other[:, 0] >= gate.min_score - gate.score_margin]
    rows, cols = pair_visible(seen, cand, gate)
    return len(seen), seen[rows], cand[cols]


def int8_agreement(
    int8: Sequence[np.ndarray],
    fp32: Sequence[np.ndarray],
    ap_int8: dict[str, Any],
    ap_fp32: dict[str, Any],
    gate: Int8Gate | None = None,
) -> Int8Agreement:
    """Compare the INT8 graph's per-frame boxes (K, 8) and AP with the fp32 graph's."""
    g = gate or Int8Gate()
    if len(int8) != len(fp32) or not int8:
        raise ExportError(f"need the same, non-zero number of frames, got {len(int8)}, {len(fp32)}")
    n_f = n_q = hit_f = hit_q = same = changed = 0
    score = centre = 0.0
    for q_raw, f_raw in zip(int8, fp32, strict=True):
        q, f = np.asarray(q_raw, np.float64), np.asarray(f_raw, np.float64)
        if not np.all(np.isfinite(q)):
            raise ExportError("the INT8 graph gives non-finite boxes")
        nf, f_pair, q_of_f = _visible_pairs(f, q, g)
        nq, q_pair, _ = _visible_pairs(q, f, g)
        n_f, n_q, hit_f, hit_q = n_f + nf, n_q + nq, hit_f + len(f_pair), hit_q + len(q_pair)
        same += int(len(f_pair) == nf and len(q_pair) == nq)
        changed += int(nf != int(np.sum(q[:, 0] >= g.min_score)))
        if len(f_pair):
            score = max(score, float(np.abs(f_pair[:, 0] - q_of_f[:, 0]).max()))
            d = np.linalg.norm(f_pair[:, 1:4] - q_of_f[:, 1:4], axis=1)
            centre = max(centre, float(d.max()))
    gap = max(ap_gap(ap_int8, ap_fp32, "ap3d"), ap_gap(ap_int8, ap_fp32, "apbev"))
    ap = {
        "ap3d_fp32": ap_fp32.get("ap3d"),
        "ap3d_int8": ap_int8.get("ap3d"),
        "apbev_fp32": ap_fp32.get("apbev"),
        "apbev_int8": ap_int8.get("apbev"),
        "gap": gap if np.isfinite(gap) else None,
    }
    recall = hit_f / n_f if n_f else 1.0  # nothing visible in fp32: nothing to lose
    precision = hit_q / n_q if n_q else 1.0
    frames = len(int8)
    return Int8Agreement(
        frames, n_f, n_q, recall, precision, same / frames, changed, score, centre, ap, g
    )
