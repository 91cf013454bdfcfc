"""One differentiable training step as a module (what DDP wraps), and the design's state.

``TrainStep`` runs the design module(s), the front-end and the detector on one batch;
``mimo_summary`` is the design's state as the metrics and checkpoints record it.
"""

from __future__ import annotations

from typing import Any

from torch import Tensor, nn

from .mimo import MimoDesign
from .model import DeeperRadarModel


class TrainStep(nn.Module):
    """The whole differentiable step as one module, so DDP can wrap it."""

    def __init__(self, model: DeeperRadarModel) -> None:
        super().__init__()
        self.model = model

    def forward(
        self,
        rd: Tensor | None,
        image: Tensor | None,
        lidar: Tensor | None,
        radar_map: Tensor | None = None,
    ) -> tuple[Tensor, Tensor, Tensor]:
        """``radar_map``: the batch's RA maps for fixed masks (``training.ra_cache``), in
        place of ``rd``; the masks are then neither sampled nor applied here."""
        feats = [x for x in (rd, image, lidar, radar_map) if x is not None]
        b = feats[0].shape[0]
        radar = self.model.frontend is not None and radar_map is None
        mask = self.model.mimo(1).expand(b, -1) if radar else None
        tx_mask = self.model.tx_mask(b) if radar else None
        heat, reg = self.model(rd, image, lidar, mask, tx_mask, radar_map=radar_map)
        return heat, reg, self.model.budget_loss()


def mimo_summary(model: DeeperRadarModel) -> dict[str, Any]:
    """The Rx design's state (mode, kappa, kept Rx and their count n_R, scores), with the Tx
    design's under "tx" when the model has one."""
    out = _design_summary(model.mimo, "n_r", "rx")
    if model.mimo_tx is not None:
        out["tx"] = _design_summary(model.mimo_tx, "n_tx", "tx")
    return out


def _design_summary(m: MimoDesign, n_key: str, list_key: str) -> dict[str, Any]:
    return {
        "mode": m.config.mode,
        "kappa": float(m.kappa().detach()),
        n_key: m.n_deploy() if m.learned else len(m.selected_rx()),
        list_key: m.selected_rx(),
        "log_alpha": [round(float(v), 4) for v in m.log_alpha.detach()],
    }


def designs(model: DeeperRadarModel) -> list[MimoDesign]:
    return [d for d in (model.mimo, model.mimo_tx) if d is not None]
