"""Detection average precision (DESIGN 4.5): 3D and BEV AP at an IoU threshold, by range band.

Protocol ``"coco"`` (the project's own):

- Within each frame, predictions are matched greedily in descending score: each takes the
  not yet matched ground-truth box of highest IoU, if that IoU is at least the threshold
  (a tie at exactly the threshold matches; of boxes with equal IoU the later one is taken,
  as pycocotools does). Every other prediction is a false positive, including all
  predictions in frames without ground truth.
- Predictions of all frames are then ranked by score (a stable sort: ties keep frame order),
  precision is made monotone (each point takes the best precision at any higher recall) and
  read at the 101 recall points k / 100, k = 0..100 (the first rank reaching each recall; 0
  where the recall is never reached). AP is their mean, in percent. "Reaching" is decided in
  integers, ``100 tp >= k n_gt``: the float points of ``np.linspace(0, 1, 101)`` used by
  pycocotools-style code lie an ulp above k / 100 at k = 35, 41, 47, 57, 69, 70, 82, 83, 94,
  95, so there a recall of exactly 0.7 (7 of 10 cars) would not count as reaching 0.7.
- Range bands ``[0, 50)`` and ``[50, 100)`` m use the range of the box centre,
  ``sqrt(x^2 + y^2 + z^2)`` from the radar. A ground-truth box belongs to the band of its
  centre and so does a prediction, by its own centre; a band is evaluated on its own boxes
  alone. So a prediction at 49.9 m of a car at 50.1 m is a false positive in the near band
  and the car a miss in the far band: a band measures what a detector reports in that band.
  The overall AP uses every box, including any beyond 100 m.

Protocol ``"echofusion"`` reproduces EchoFusion's public RADIal evaluation for comparison:
the same matching, ranking and 101 points, but bands are open intervals ``(0, 50)`` and
``(50, 100)`` m of the same centre range, and a frame is skipped in a band (its ground truth
and its predictions ignored) when it holds no ground truth or no prediction in that band.
False positives in frames without ground truth therefore do not count, and neither do cars
in frames where the detector reported nothing. Its prediction reader also drops scores
<= 0.01: pass ``min_score=0.01`` for that. Two details of that code are not copied: it ranks
tied scores in no defined order (here: stably, as under ``"coco"``), and it marks a matched
ground-truth box by the matching prediction's running id, so a box matched by the
prediction with id 0 can be matched again.

An AP is ``None`` where its band holds no ground truth (it is undefined, not 0).

**Ignored ground truth** (KITTI's DontCare): ``ignore[i]`` (G_i,) flags boxes that no
sensor could observe. Under ``ignored="dontcare"`` (the default) such a box is not counted
in ``n_gt`` (missing it costs nothing), and a prediction that matches it is neither a true
nor a false positive: it leaves the evaluation. The matching still prefers the boxes that
count: in descending score each prediction takes the best free counted box at or above the
threshold, and only where there is none the best free ignored one (one prediction per box,
as for counted boxes; a second prediction on an ignored box is a false positive, as a
duplicate is). ``ignored="miss"`` is the earlier protocol: every box counts. Without
``ignore`` both give the same numbers.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from deeperradar.hwconfig.errors import ConfigError, DataError
from deeperradar.training.eval.boxes3d import BOX_DIM, check_boxes, iou_pairs

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]
IntArray = npt.NDArray[np.int64]

PRED_DIM = 8  # score, x, y, z, w, l, h, yaw
PROTOCOLS = ("coco", "echofusion")
IGNORE_MODES = ("dontcare", "miss")
N_RECALL_POINTS = 101
_RECALL_STEPS = np.arange(N_RECALL_POINTS)  # (101,) k of the recall point k / 100
RECALL_POINTS = _RECALL_STEPS / 100.0  # (101,) correctly rounded k / 100
# Key suffix -> range band in metres of the box centre; None is every box.
BANDS: dict[str, tuple[float, float] | None] = {
    "": None,
    "_0_50": (0.0, 50.0),
    "_50_100": (50.0, 100.0),
}
KINDS = ("3d", "bev")
# Prediction-GT pairs per vectorised IoU pass: bounds its memory to ~50 MB.
_PAIRS_PER_BLOCK = 1 << 18


@dataclass(frozen=True)
class PRCurve:
    """A precision-recall curve over ranked predictions.

    ``score``, ``recall`` and ``precision`` (monotone envelope) per rank, (D,);
    ``precision_101`` the envelope read at the 101 recall points, (101,); ``ap`` in percent,
    None where there is no ground truth.
    """

    score: FloatArray
    recall: FloatArray
    precision: FloatArray
    precision_101: FloatArray
    ap: float | None

    def to_dict(self) -> dict[str, Any]:
        return {
            "score": self.score.tolist(),
            "recall": self.recall.tolist(),
            "precision": self.precision.tolist(),
            "recall_101": RECALL_POINTS.tolist(),
            "precision_101": self.precision_101.tolist(),
            "ap": self.ap,
        }


def average_precision(
    scores: npt.ArrayLike,
    tp: npt.ArrayLike,
    n_gt: int,
    weights: npt.ArrayLike | None = None,
) -> PRCurve:
    """101-point interpolated AP of predictions with ``scores`` (D,) and true-positive flags
    ``tp`` (D,) against ``n_gt`` ground-truth boxes.

    ``weights`` (D,), non-negative integers, count each prediction that many times (a frame
    drawn twice by a bootstrap); ``n_gt`` is then the weighted count too.
    """
    s = np.asarray(scores, dtype=np.float64).reshape(-1)  # (D,)
    hit = np.asarray(tp, dtype=bool).reshape(-1)  # (D,)
    if s.shape != hit.shape:
        raise DataError(f"scores and tp flags must match, got {s.shape} and {hit.shape}")
    w = np.ones(len(s), dtype=np.int64) if weights is None else np.asarray(weights)
    if w.shape != s.shape or (w.size and (w.dtype.kind not in "iu" or w.min() < 0)):
        raise DataError(f"weights must be {s.shape} non-negative integers, got {w.shape} {w.dtype}")
    if n_gt < 0:
        raise DataError(f"n_gt must be >= 0, got {n_gt}")
    if int(w[hit].sum()) > n_gt:
        raise DataError(f"{int(w[hit].sum())} true positives exceed {n_gt} ground-truth boxes")
    order = np.argsort(-s, kind="stable")  # (D,)
    s, hit, w = s[order], hit[order], w[order].astype(np.int64)
    tp_cum = np.cumsum(w * hit)  # (D,)
    fp_cum = np.cumsum(w * ~hit)  # (D,)
    recall = tp_cum / max(n_gt, 1)  # (D,)
    precision = tp_cum / np.maximum(tp_cum + fp_cum, 1)  # (D,)
    envelope = np.maximum.accumulate(precision[::-1])[::-1]  # (D,) best precision from here on
    # (101,) first rank with tp / n_gt >= k / 100, compared exactly as 100 tp >= k n_gt
    at = np.searchsorted(100 * tp_cum, _RECALL_STEPS * max(n_gt, 1), side="left")
    p101 = np.zeros(N_RECALL_POINTS)  # (101,) 0 where the recall is never reached
    reached = at < len(envelope)
    p101[reached] = envelope[at[reached]]
    ap = float(100.0 * p101.mean()) if n_gt > 0 else None
    return PRCurve(s, recall.astype(np.float64), envelope.astype(np.float64), p101, ap)


def greedy_match(iou: npt.ArrayLike, threshold: float) -> BoolArray:
    """True-positive flags (P,) of one frame's predictions, given in descending score, from
    their IoU (P, G) with the frame's ground truth: each takes the best free box >= threshold."""
    m = np.asarray(iou, dtype=np.float64)
    tp = np.zeros(m.shape[0], dtype=bool)
    if m.size == 0:
        return tp
    ok = m >= threshold  # (P, G)
    rows = np.flatnonzero(ok.any(axis=1))
    if rows.size == 0:
        return tp
    if ok.sum(axis=0).max() <= 1 and ok.sum(axis=1).max() <= 1:
        tp[rows] = True  # no box wanted twice, no prediction with a choice: nothing to decide
        return tp
    taken = np.zeros(m.shape[1], dtype=bool)
    for p in rows:
        free = ok[p] & ~taken  # (G,)
        if not free.any():
            continue
        row = np.where(free, m[p], -1.0)[::-1]  # (G,) reversed: equal IoUs go to the later box
        g = len(row) - 1 - int(np.argmax(row))
        tp[p] = True
        taken[g] = True
    return tp


def match_ignoring(
    iou: npt.ArrayLike, threshold: float, ignore: npt.ArrayLike
) -> tuple[BoolArray, BoolArray]:
    """True-positive and dropped flags (P,) of one frame's predictions (descending score)
    from their IoU (P, G) with its ground truth, ``ignore`` (G,) marking the boxes that do
    not count: each prediction takes the best free counted box >= threshold, else the best
    free ignored one, which drops it (see the module doc)."""
    ign = np.asarray(ignore, dtype=bool).reshape(-1)
    if not ign.any():
        m = np.asarray(iou, dtype=np.float64)
        if m.ndim != 2 or ign.shape != (m.shape[1],):
            raise DataError(f"ignore flags {ign.shape} do not match the IoU matrix {m.shape}")
        return greedy_match(m, threshold), np.zeros(m.shape[0], dtype=bool)
    box, dropped = assign(iou, threshold, ign)
    return (box >= 0) & ~dropped, dropped


def assign(
    iou: npt.ArrayLike, threshold: float, ignore: npt.ArrayLike
) -> tuple[IntArray, BoolArray]:
    """The ground-truth box (P,) each prediction (descending score) takes, -1 for none, and
    whether it took an ignored one (the matching ``match_ignoring`` scores)."""
    m = np.asarray(iou, dtype=np.float64)
    ign = np.asarray(ignore, dtype=bool).reshape(-1)
    if m.ndim != 2 or ign.shape != (m.shape[1],):
        raise DataError(f"ignore flags {ign.shape} do not match the IoU matrix {m.shape}")
    box = np.full(m.shape[0], -1, dtype=np.int64)
    dropped = np.zeros(m.shape[0], dtype=bool)
    ok = m >= threshold  # (P, G)
    taken = np.zeros(m.shape[1], dtype=bool)
    for p in np.flatnonzero(ok.any(axis=1)):
        for want_ignored in (False, True):
            free = ok[p] & ~taken & (ign == want_ignored)  # (G,)
            if free.any():
                row = np.where(free, m[p], -1.0)[::-1]  # equal IoUs go to the later box
                g = len(row) - 1 - int(np.argmax(row))
                taken[g] = True
                box[p], dropped[p] = g, want_ignored
                break
    return box, dropped


def _check_ignore(
    ignore: Sequence[npt.ArrayLike] | None, gts: list[FloatArray], ignored: str
) -> list[BoolArray]:
    """Per-frame ignore flags (G_i,) under mode ``ignored`` (all False for ``"miss"``)."""
    if ignored not in IGNORE_MODES:
        raise ConfigError(f"ignored must be one of {IGNORE_MODES}, got {ignored!r}")
    if ignore is None or ignored == "miss":
        return [np.zeros(len(g), dtype=bool) for g in gts]
    if len(ignore) != len(gts):
        raise DataError(f"need one ignore array per frame: {len(ignore)} for {len(gts)} frames")
    out = []
    for i, (flags, g) in enumerate(zip(ignore, gts, strict=True)):
        arr = np.asarray(flags)
        if arr.size == 0:
            arr = arr.reshape(0)
        if arr.shape != (len(g),) or arr.dtype.kind not in "bui":
            raise DataError(
                f"frame {i}: ignore flags must be ({len(g)},) booleans, got {arr.shape} {arr.dtype}"
            )
        out.append(arr.astype(bool))
    return out


def _check_frames(
    preds: Sequence[npt.ArrayLike], gts: Sequence[npt.ArrayLike]
) -> tuple[list[FloatArray], list[FloatArray]]:
    if len(preds) != len(gts):
        raise DataError(f"need one prediction array per frame: {len(preds)} for {len(gts)} frames")
    out_p, out_g = [], []
    for i, (p, g) in enumerate(zip(preds, gts, strict=True)):
        try:
            arr = np.asarray(p, dtype=np.float64)
        except (TypeError, ValueError) as err:
            raise DataError(f"frame {i}: predictions are not numbers") from err
        if arr.size == 0 and arr.ndim <= 2 and (arr.ndim < 2 or arr.shape[1] in (0, PRED_DIM)):
            arr = arr.reshape(0, PRED_DIM)
        if arr.ndim != 2 or arr.shape[1] != PRED_DIM:
            raise DataError(
                f"frame {i}: predictions must have shape (P, 8) = "
                f"(score, x, y, z, w, l, h, yaw), got {arr.shape}"
            )
        if not np.all(np.isfinite(arr[:, 0])):
            raise DataError(f"frame {i}: prediction scores hold non-finite values")
        check_boxes(arr[:, 1:], f"frame {i}: predicted boxes")
        out_p.append(arr)
        out_g.append(check_boxes(g, f"frame {i}: ground-truth boxes"))
    return out_p, out_g


def _block_ious(
    preds: list[FloatArray], gts: list[FloatArray], out: dict[str, list[FloatArray]]
) -> None:
    """Append each frame's 3D and BEV IoU matrices (P_i, G_i) to ``out``, in one pass."""
    pi, gi = [], []
    p_off = g_off = 0
    for p, g in zip(preds, gts, strict=True):
        a, b = np.meshgrid(np.arange(len(p)), np.arange(len(g)), indexing="ij")  # (P_i, G_i)
        pi.append(p_off + a.ravel())
        gi.append(g_off + b.ravel())
        p_off += len(p)
        g_off += len(g)
    all_p = np.concatenate([p[:, 1:] for p in preds] + [np.zeros((0, BOX_DIM))])  # (sum P, 7)
    all_g = np.concatenate(gts + [np.zeros((0, BOX_DIM))])  # (sum G, 7)
    ip = np.concatenate(pi + [np.zeros(0, dtype=np.int64)]).astype(np.int64)
    ig = np.concatenate(gi + [np.zeros(0, dtype=np.int64)]).astype(np.int64)
    bev, iou3d = iou_pairs(all_p[ip], all_g[ig])  # (sum P_i G_i,)
    start = 0
    for p, g in zip(preds, gts, strict=True):
        stop = start + len(p) * len(g)
        out["3d"].append(iou3d[start:stop].reshape(len(p), len(g)))
        out["bev"].append(bev[start:stop].reshape(len(p), len(g)))
        start = stop


def _frame_ious(preds: list[FloatArray], gts: list[FloatArray]) -> dict[str, list[FloatArray]]:
    """Per frame, the 3D and BEV IoU matrices (P_i, G_i), vectorised over blocks of frames
    of at most ``_PAIRS_PER_BLOCK`` pairs (or one frame), so memory stays bounded."""
    out: dict[str, list[FloatArray]] = {"3d": [], "bev": []}
    start = 0
    while start < len(preds):
        stop, n_pairs = start, 0
        while stop < len(preds):
            size = len(preds[stop]) * len(gts[stop])
            if n_pairs > 0 and n_pairs + size > _PAIRS_PER_BLOCK:
                break
            n_pairs += size
            stop += 1
        _block_ious(preds[start:stop], gts[start:stop], out)
        start = stop
    return out


def _in_band(
    centre_range: FloatArray, band: tuple[float, float] | None, protocol: str
) -> BoolArray:
    if band is None:
        return np.ones(len(centre_range), dtype=bool)
    lo, hi = band
    if protocol == "echofusion":
        inside: BoolArray = (centre_range > lo) & (centre_range < hi)
    else:
        inside = (centre_range >= lo) & (centre_range < hi)
    return inside


@dataclass(frozen=True)
class Matches:
    """The matched predictions behind one AP (one kind, one band), frame by frame.

    ``frame``, ``score`` and ``tp`` (D,) for every prediction of the frames that entered the
    evaluation, in frame order and descending score within a frame; ``n_gt`` (F,) the
    ground-truth boxes each frame contributes (0 for a frame left out); ``used`` (F,) which
    frames entered (all but under ``"echofusion"``).
    """

    frame: IntArray
    score: FloatArray
    tp: BoolArray
    n_gt: IntArray
    used: BoolArray

    def curve(self, frame_weights: npt.ArrayLike | None = None) -> PRCurve:
        """The PR curve and AP, each frame counted ``frame_weights[f]`` times (default 1)."""
        if frame_weights is None:
            return average_precision(self.score, self.tp, int(self.n_gt.sum()))
        fw = np.asarray(frame_weights)  # (F,)
        if fw.shape != self.n_gt.shape:
            raise DataError(f"need one weight per frame {self.n_gt.shape}, got {fw.shape}")
        return average_precision(self.score, self.tp, int(fw @ self.n_gt), fw[self.frame])


def _options(iou: float, protocol: str) -> float:
    if protocol not in PROTOCOLS:
        raise ConfigError(f"protocol must be one of {PROTOCOLS}, got {protocol!r}")
    try:
        threshold = float(iou)
    except (TypeError, ValueError) as err:
        raise ConfigError(f"IoU threshold must be a number, got {iou!r}") from err
    if not (0.0 < threshold <= 1.0):
        raise ConfigError(f"IoU threshold must lie in (0, 1], got {iou}")
    return threshold


def match_frames(
    preds: Sequence[npt.ArrayLike],
    gts: Sequence[npt.ArrayLike],
    iou: float = 0.5,
    protocol: str = "coco",
    min_score: float | None = None,
    ignore: Sequence[npt.ArrayLike] | None = None,
    ignored: str = "dontcare",
) -> dict[str, Matches]:
    """The per-frame matching behind :func:`evaluate`, under its AP keys (``ap3d``, ...).
    Predictions dropped on ignored boxes are left out of the matches."""
    threshold = _options(iou, protocol)
    p_list, g_list = _check_frames(preds, gts)
    ign_list = _check_ignore(ignore, g_list, ignored)
    if min_score is not None:
        p_list = [p[p[:, 0] > min_score] for p in p_list]
    # Within a frame, predictions in descending score (stable): the order the matching takes.
    p_list = [p[np.argsort(-p[:, 0], kind="stable")] for p in p_list]
    ious = _frame_ious(p_list, g_list)
    p_range = [np.linalg.norm(p[:, 1:4], axis=1) for p in p_list]  # (P_i,)
    g_range = [np.linalg.norm(g[:, 0:3], axis=1) for g in g_list]  # (G_i,)
    out: dict[str, Matches] = {}
    for suffix, band in BANDS.items():
        p_masks = [_in_band(r, band, protocol) for r in p_range]
        g_masks = [_in_band(r, band, protocol) for r in g_range]
        used = np.array(
            [
                protocol == "coco" or (bool(pm.any()) and bool(gm.any()))
                for pm, gm in zip(p_masks, g_masks, strict=True)
            ],
            dtype=bool,
        )  # (F,)
        counted = [gm & ~ig for gm, ig in zip(g_masks, ign_list, strict=True)]
        n_gt = np.array([c.sum() for c in counted], dtype=np.int64) * used  # (F,)
        frames = np.flatnonzero(used)
        frame_of = np.concatenate(
            [np.full(int(p_masks[f].sum()), f) for f in frames] + [np.zeros(0)]
        ).astype(np.int64)  # (D,)
        scores = np.concatenate([p_list[f][p_masks[f], 0] for f in frames] + [np.zeros(0)])
        for kind in KINDS:
            flags = [
                match_ignoring(
                    ious[kind][f][p_masks[f]][:, g_masks[f]], threshold, ign_list[f][g_masks[f]]
                )
                for f in frames
            ]  # per frame (P_band,) tp and dropped, from the IoU (P_band, G_band)
            tp = np.concatenate([t for t, _ in flags] + [np.zeros(0, dtype=bool)])  # (D,)
            keep = ~np.concatenate([d for _, d in flags] + [np.zeros(0, dtype=bool)])
            m = Matches(frame_of[keep], scores[keep], tp[keep], n_gt, used)
            out[f"ap{kind}{suffix}"] = m
    return out


def evaluate(
    preds: Sequence[npt.ArrayLike],
    gts: Sequence[npt.ArrayLike],
    iou: float = 0.5,
    protocol: str = "coco",
    min_score: float | None = None,
    curves: bool = False,
    ignore: Sequence[npt.ArrayLike] | None = None,
    ignored: str = "dontcare",
) -> dict[str, Any]:
    """3D and BEV AP of per-frame predictions against ground truth, overall and by range band.

    ``preds[i]`` (P_i, 8) = (score, x, y, z, w, l, h, yaw) and ``gts[i]`` (G_i, 7) boxes of
    frame i in the radar frame. ``protocol`` is ``"coco"`` or ``"echofusion"`` (see the module
    doc); ``min_score`` drops predictions scoring <= it before matching. Returns AP in percent
    as ``ap3d``, ``ap3d_0_50``, ``ap3d_50_100``, ``apbev``, ``apbev_0_50``, ``apbev_50_100``,
    the counts ``n_frames`` and, overall and per band (``_0_50``, ``_50_100``), ``n_gt``,
    ``n_pred`` and ``frames_used`` (frames that entered the evaluation; fewer than all, and
    counts of only their boxes, under ``"echofusion"`` alone), and with
    ``curves=True`` a ``curves`` dict of PR curves under the same AP keys. ``ignore[i]``
    (G_i,) bool flags frame i's unobservable boxes, honoured under ``ignored="dontcare"``
    and not under ``"miss"`` (see the module doc); ``n_gt`` then counts the other boxes and
    ``n_ignored`` (overall and per band) the flagged ones, ``n_pred`` the predictions left
    after those dropped on them.
    """
    threshold = _options(iou, protocol)
    matches = match_frames(preds, gts, threshold, protocol, min_score, ignore, ignored)
    result: dict[str, Any] = {
        "protocol": protocol,
        "iou": threshold,
        "n_frames": len(gts),
        "ignored": ignored,
    }
    flagged = _flagged_by_band(gts, ignore, ignored, protocol, matches)
    pr_curves: dict[str, Any] = {}
    for suffix in BANDS:
        m = matches[f"ap3d{suffix}"]  # the counts are those of either kind
        result[f"n_gt{suffix}"] = int(m.n_gt.sum())
        result[f"n_ignored{suffix}"] = flagged[suffix]
        result[f"n_pred{suffix}"] = len(m.score)
        result[f"frames_used{suffix}"] = int(m.used.sum())
        for kind in KINDS:
            key = f"ap{kind}{suffix}"
            curve = matches[key].curve()
            result[key] = curve.ap
            if curves:
                pr_curves[key] = curve.to_dict()
    if curves:
        result["curves"] = pr_curves
    return result


def _flagged_by_band(
    gts: Sequence[npt.ArrayLike],
    ignore: Sequence[npt.ArrayLike] | None,
    ignored: str,
    protocol: str,
    matches: dict[str, Matches],
) -> dict[str, int]:
    """How many flagged boxes each band holds in the frames that entered it (0 for "miss")."""
    g_list = [check_boxes(g, f"frame {i}: ground-truth boxes") for i, g in enumerate(gts)]
    flags = _check_ignore(ignore, g_list, ignored)
    out = {}
    for suffix, band in BANDS.items():
        used = matches[f"ap3d{suffix}"].used
        out[suffix] = int(
            sum(
                (fl & _in_band(np.linalg.norm(g[:, :3], axis=1), band, protocol)).sum()
                for g, fl, u in zip(g_list, flags, used, strict=True)
                if u
            )
        )
    return out
