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
from deeperradar.training.eval.preds import FramePredictions, read_predictions, write_predictions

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
    preds: Sequence[npt.ArrayLike], gts: Sequence[npt.ArrayLike]
) -> tuple[list[FramePredictions], dict[str, Any]]:
    """The compacted frames and their AP metrics (``training.eval.ap.evaluate``)."""
    frames = [
        FramePredictions(i, *compact(p, g)) for i, (p, g) in enumerate(zip(preds, gts, strict=True))
    ]
    metrics = evaluate([f.pred for f in frames], [f.gt for f in frames])
    return frames, metrics


def write_dump(path: Path, frames: Sequence[FramePredictions]) -> int:
    """Write the frames as gzip JSON lines, atomically."""
    return write_predictions(path, frames)


def read_dump(path: Path) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """Predictions and ground truth per frame of a dump, in frame order."""
    frames = read_predictions(path)
    return [f.pred for f in frames], [f.gt for f in frames]


def ap_of_dump(path: Path) -> dict[str, Any]:
    """The AP metrics recomputed from a dump."""
    preds, gts = read_dump(path)
    return evaluate(preds, gts)
