"""Deploy-time predictions of a model on cached frames (the hard mask), and their AP."""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

from deeperradar.hwconfig.errors import DataError

from .eval.ap import PRED_DIM, evaluate
from .eval.velocity import VelocityTruth, velocity_metrics
from .frames import FrameSet
from .model import DeeperRadarModel
from .selection import to_tensors


@torch.no_grad()
def predict(
    model: DeeperRadarModel, frames: FrameSet, batch_size: int = 16, device: str = "cpu"
) -> list[np.ndarray]:
    """Deploy-time predictions (hard masks) per frame: a list of (K, 8) arrays, (K, 10) with
    the velocity head (vx, vy last).

    Frames simulated with only some Tx transmitting (``frames.meta["tx"]``, what a deployed
    radar delivers) are decoded as the radar's runtime decodes them (the gap of the silent
    slots); they must be the model's own Tx set. Frames of all Tx use the training decoding.
    """
    model.eval()
    dev = torch.device(device)
    out: list[np.ndarray] = []
    hard = model.mimo.hard_mask().to(dev)
    transmitted = transmitted_tx(model, frames)
    tx_hard = None if model.mimo_tx is None else model.mimo_tx.hard_mask().to(dev)
    for start in range(0, len(frames), batch_size):
        idx = np.arange(start, min(start + batch_size, len(frames)))
        b = to_tensors(frames, idx, model, dev)
        radar = model.frontend is not None
        mask = hard[None].expand(len(idx), -1) if radar else None
        tx_mask = tx_hard[None].expand(len(idx), -1) if radar and tx_hard is not None else None
        boxes = model.predict(b["rd"], b["image"], b["lidar"], mask, tx_mask, transmitted)
        out.extend(boxes.cpu().numpy().astype(np.float32))
    return out


def transmitted_tx(model: DeeperRadarModel, frames: FrameSet) -> list[int] | None:
    """The Tx the frames' radar ran (None: all), checked against the model's Tx set."""
    tx = frames.meta.get("tx")
    if tx is None or model.frontend is None:
        return None
    tx = [int(t) for t in tx]
    if tx != model.selected_tx():
        raise DataError(
            f"frames were simulated with Tx {tx} transmitting, the model runs Tx "
            f"{model.selected_tx()}: evaluate it on frames of its own Tx set"
        )
    return tx


def evaluate_model(
    model: DeeperRadarModel,
    frames: FrameSet,
    protocol: str = "coco",
    device: str = "cpu",
    ignored: str = "dontcare",
) -> tuple[dict[str, Any], list[np.ndarray]]:
    """AP of the deploy-time predictions on ``frames`` and the predictions themselves.

    The frames' ignore flags (cars no sensor could observe) are honoured as KITTI's DontCare
    under ``ignored="dontcare"``; ``"miss"`` is the earlier protocol (every car counts). The
    metrics name the protocol (``ignored``), the flagged cars per band (``n_ignored``,
    ``n_ignored_0_50``, ``n_ignored_50_100``) and whether the data had flags at all
    (``ignore_flags``: False for RADIal's recordings, whose flags are all False). A model
    with the velocity head, on frames with velocity labels, adds ``velocity``
    (``training.eval.velocity.velocity_metrics``: errors on true positives, velocity AP).
    """
    preds = predict(model, frames, device=device)
    boxes = [p[:, :PRED_DIM] for p in preds]  # the AP's columns (velocity apart)
    metrics = evaluate(
        boxes, frames.boxes, protocol=protocol, ignore=frames.ignore, ignored=ignored
    )
    metrics["ignore_flags"] = bool(frames.meta.get("ignore_flags", False))
    truth = velocity_truth(frames)
    if model.config.detector.velocity and truth is not None:
        ignore = frames.ignore if ignored == "dontcare" else None
        metrics["velocity"] = velocity_metrics(preds, frames.boxes, truth, ignore=ignore)
    return metrics, preds


def velocity_truth(frames: FrameSet) -> list[VelocityTruth] | None:
    """The frames' velocity labels per frame (None: frames cached without them)."""
    if frames.velocity is None or frames.radial is None or frames.ego_speed is None:
        return None
    return [
        VelocityTruth(g, r, float(e))
        for g, r, e in zip(frames.velocity, frames.radial, frames.ego_speed, strict=True)
    ]
