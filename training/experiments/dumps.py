"""A run's test predictions as a small, exact dump: the AP it reports is the AP of the dump.

Predictions are cut to those scoring above ``MIN_SCORE``, scores are rounded to
``SCORE_DECIMALS`` and boxes to ``DECIMALS`` (millimetres, milliradians) before
anything is scored, so the file written by
:func:`write_dump` (gzip JSON lines, ``training.eval.preds``) holds exactly what was scored and
:func:`ap_of_dump` recomputes the reported AP to the last digit.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from deeperradar.training.eval.ap import evaluate
from deeperradar.training.eval.preds import (
    FramePredictions,
    ap_from_dump,
    read_predictions,
    write_predictions,
)

# On validation (150 frames, the pilot at 240 steps) cutting at 0.2 instead of 0.02 left every
# AP unchanged to 0.01 points; 0.15 keeps a margin for better-trained runs.
MIN_SCORE = 0.15
SCORE_DECIMALS = 3
DECIMALS = 3
_MIN_SIZE = 10.0**-DECIMALS  # a rounded size stays positive


def compact(pred: npt.ArrayLike, gt: npt.ArrayLike) -> tuple[np.ndarray, np.ndarray]:
    """One frame's predictions (P, 8) above MIN_SCORE and ground truth (G, 7), rounded."""
    p = np.asarray(pred, dtype=np.float64).reshape(-1, 8)
    p = p[p[:, 0] > MIN_SCORE]
    p = np.column_stack([np.round(p[:, :1], SCORE_DECIMALS), np.round(p[:, 1:], DECIMALS)])
    p[:, 4:7] = np.maximum(p[:, 4:7], _MIN_SIZE)
    g = np.round(np.asarray(gt, dtype=np.float64).reshape(-1, 7), DECIMALS)
    g[:, 3:6] = np.maximum(g[:, 3:6], _MIN_SIZE)
    return p, g


def score_frames(
    preds: Sequence[npt.ArrayLike],
    gts: Sequence[npt.ArrayLike],
    ignore: Sequence[npt.ArrayLike] | None = None,
) -> tuple[list[FramePredictions], dict[str, Any]]:
    """The compacted frames (with the ground truth's ignore flags, if given) and their AP
    metrics (``training.eval.ap.evaluate``: ignored boxes are DontCare)."""
    flags = [None] * len(gts) if ignore is None else list(ignore)
    frames = [
        FramePredictions(i, *compact(p, g), None if f is None else np.asarray(f, dtype=bool))
        for i, (p, g, f) in enumerate(zip(preds, gts, flags, strict=True))
    ]
    metrics = evaluate(
        [f.pred for f in frames],
        [f.gt for f in frames],
        ignore=None if ignore is None else [np.asarray(f.ignore, dtype=bool) for f in frames],
    )
    return frames, metrics


def write_dump(path: Path, frames: Sequence[FramePredictions]) -> int:
    """Write the frames as gzip JSON lines, atomically."""
    return write_predictions(path, frames)


def read_dump(path: Path) -> tuple[list[np.ndarray], list[np.ndarray], list[np.ndarray] | None]:
    """Predictions, ground truth and (if the dump has them) ignore flags per frame."""
    frames = read_predictions(path)
    has = any(f.ignore is not None for f in frames)
    ignore = [f.ignore if f.ignore is not None else np.zeros(len(f.gt), bool) for f in frames]
    return [f.pred for f in frames], [f.gt for f in frames], ignore if has else None


def ap_of_dump(path: Path) -> dict[str, Any]:
    """The AP metrics recomputed from a dump (its ignore flags honoured)."""
    return ap_from_dump(path)
