"""Detection losses: penalty-reduced focal loss on the heat map and L1 on the regression.

Both return *sums*; the caller divides by the number of box centres in the global batch,
so one process and a data-parallel run on the same global batch give the same gradient.
"""

from __future__ import annotations

import torch
from torch import Tensor


def focal_sum(logits: Tensor, target: Tensor, alpha: float = 2.0, beta: float = 4.0) -> Tensor:
    """Focal loss summed over cells: logits and target (B, 1, A', N'), target 1 at centres."""
    log_p = torch.nn.functional.logsigmoid(logits)
    log_1mp = torch.nn.functional.logsigmoid(-logits)
    p = torch.sigmoid(logits)
    pos = target.eq(1.0).to(logits.dtype)
    pos_term = -((1.0 - p) ** alpha) * log_p * pos
    neg_term = -((1.0 - target) ** beta) * (p**alpha) * log_1mp * (1.0 - pos)
    return (pos_term + neg_term).sum()


def l1_sum(pred: Tensor, target: Tensor, mask: Tensor) -> Tensor:
    """L1 over the regression channels at box centres: (B, 8, A', N'), mask (B, A', N')."""
    return ((pred - target).abs() * mask[:, None]).sum()


def total_loss(terms: dict[str, Tensor], n_pos: Tensor | float, reg_weight: float) -> Tensor:
    """(focal + reg_weight * L1) / n_pos, with n_pos the global number of centres (>= 1);
    with the velocity head its L1 (``terms["l1_vel"]``) joins the box L1, one weight for
    both: its channels are in units of ``VELOCITY_SCALE_MPS``, near the box channels' scale."""
    norm = torch.clamp(torch.as_tensor(n_pos, dtype=terms["focal"].dtype), min=1.0)
    l1 = terms["l1"] + terms["l1_vel"] if "l1_vel" in terms else terms["l1"]
    out: Tensor = (terms["focal"] + reg_weight * l1) / norm
    return out
