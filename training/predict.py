"""Deploy-time predictions of a model on cached frames (the hard mask), and their AP."""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

from .eval.ap import evaluate
from .frames import FrameSet
from .model import DeeperRadarModel
from .selection import to_tensors


@torch.no_grad()
def predict(
    model: DeeperRadarModel, frames: FrameSet, batch_size: int = 16, device: str = "cpu"
) -> list[np.ndarray]:
    """Deploy-time predictions (hard mask) per frame: a list of (K, 8) arrays."""
    model.eval()
    dev = torch.device(device)
    out: list[np.ndarray] = []
    hard = model.mimo.hard_mask().to(dev)
    for start in range(0, len(frames), batch_size):
        idx = np.arange(start, min(start + batch_size, len(frames)))
        b = to_tensors(frames, idx, model, dev)
        mask = hard[None].expand(len(idx), -1) if model.frontend is not None else None
        boxes = model.predict(b["rd"], b["image"], b["lidar"], mask)  # (B, K, 8)
        out.extend(boxes.cpu().numpy().astype(np.float32))
    return out


def evaluate_model(
    model: DeeperRadarModel, frames: FrameSet, protocol: str = "coco", device: str = "cpu"
) -> tuple[dict[str, Any], list[np.ndarray]]:
    preds = predict(model, frames, device=device)
    return evaluate(preds, frames.boxes, protocol=protocol), preds
