"""evaluate_model honours the frames' ignore flags: DontCare by default, the old protocol on ask.

A constructed case on a tiny untrained model: the ground truth of one frame is a copy of its
top prediction (counted), a copy of a later prediction that overlaps none before it
(flagged) and a box that no prediction touches (flagged). The APs are worked out by hand.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
import torch

from deeperradar.hwconfig import load_profile
from deeperradar.training.detector import DetectorConfig
from deeperradar.training.detector.grid import PolarGrid
from deeperradar.training.eval.boxes3d import iou_pairs
from deeperradar.training.frames import build_frames
from deeperradar.training.mimo import MimoConfig
from deeperradar.training.model import DeeperRadarModel, ModelConfig
from deeperradar.training.predict import evaluate_model, predict

MINI = load_profile("mini")


class _OneFrame:
    """One frame of noise ADC (the model's predictions on it are what they are)."""

    def __len__(self) -> int:
        return 1

    def __getitem__(self, i: int) -> object:
        rng = np.random.default_rng(3)
        adc = (rng.standard_normal((64, 128, 16)) * 50.0).astype(np.complex64)
        box = np.array([[20.0, 0.0, 0.8, 1.9, 4.5, 1.6, 0.0]], np.float32)
        return type(
            "Item",
            (),
            {
                "adc": adc,
                "image": np.zeros((128, 256, 3), np.uint8),
                "lidar_grid": np.zeros((4, 64, 128), np.float32),
                "boxes": box,
            },
        )()


def _iou3d(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """3D IoU of box ``a`` (7,) with each of ``b`` (K, 7)."""
    return iou_pairs(np.repeat(a[None], len(b), axis=0), b)[1]


def test_dontcare_and_miss_give_the_hand_computed_aps() -> None:
    torch.manual_seed(0)
    config = ModelConfig(
        detector=DetectorConfig(stack="R", width=8),
        mimo=MimoConfig(mode="heuristic", n_active=16),
    )
    model = DeeperRadarModel(MINI, config)
    grid = PolarGrid.for_profile(MINI, config.detector.bev_stride)
    frames = build_frames(_OneFrame(), MINI, grid, {"what": "ignore test"}, None)
    (pred,) = predict(model, frames)
    p = pred[np.argsort(-pred[:, 0], kind="stable"), 1:].astype(np.float64)  # (K, 7) ranked
    # j: the first prediction that overlaps none ranked above it (below the threshold)
    j = next(k for k in range(1, len(p)) if _iou3d(p[k], p[:k]).max() < 0.5)
    far = np.array([-30.0, 0.0, 0.8, 1.9, 4.5, 1.6, 0.0])  # behind the radar: no prediction
    assert _iou3d(far, p).max() == 0.0
    gt = np.stack([p[0], p[j], far]).astype(np.float32)
    flags = np.array([False, True, True])
    case = replace(frames, boxes=[gt], ignore=[flags])

    dontcare, _ = evaluate_model(model, case)
    # one counted car, found by the top prediction: precision 1 at every recall point;
    # the prediction on the flagged copy leaves the evaluation
    assert dontcare["ignored"] == "dontcare"
    assert dontcare["ap3d"] == pytest.approx(100.0, abs=1e-9)
    assert dontcare["n_gt"] == 1 and dontcare["n_ignored"] == 2
    assert dontcare["n_pred"] == len(p) - 1

    miss, _ = evaluate_model(model, case, ignored="miss")
    # three cars: rank 1 a hit (recall 1/3, precision 1), rank j + 1 a hit (recall 2/3,
    # precision 2 / (j + 1)), the far car never found. Recall points k/100 for k = 0..33
    # read 1, k = 34..66 read 2 / (j + 1), the rest 0.
    expected = 100.0 * (34 * 1.0 + 33 * 2.0 / (j + 1)) / 101
    assert miss["ignored"] == "miss"
    assert miss["ap3d"] == pytest.approx(expected, abs=1e-9)
    assert miss["n_gt"] == 3 and miss["n_ignored"] == 0 and miss["n_pred"] == len(p)
    assert dontcare["ap3d"] != miss["ap3d"]
    # frames without flags (all False): both protocols are the old one
    plain = replace(frames, boxes=[gt], ignore=[])
    assert evaluate_model(model, plain)[0]["ap3d"] == pytest.approx(expected, abs=1e-9)
