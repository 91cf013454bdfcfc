"""Polar BEV decoder and the dense polar head: a heat map and a box regression per cell.

Regression channels (``REG_CHANNELS``), per BEV cell (a, r) with centre (s_a, rho_r):
``dr`` and ``ds`` the box centre's offset in ground range and sin(azimuth) in cell units,
``z`` the centre height in metres, ``log w``, ``log l``, ``log h`` in log metres, and
``sin``/``cos`` of the yaw relative to the cell's azimuth (so a car driving away looks the
same anywhere in the field of view). With the velocity head two more channels follow
(``VELOCITY_CHANNELS``): the box's velocity over ground along and across the cell's line of
sight, in units of ``VELOCITY_SCALE_MPS`` (rotation-equivariant like the yaw).
"""

from __future__ import annotations

import math

import torch
from torch import Tensor, nn

from .backbones import conv_block

REG_CHANNELS = ("dr", "ds", "z", "log_w", "log_l", "log_h", "sin_yaw", "cos_yaw")
VELOCITY_CHANNELS = ("v_along", "v_across")
VELOCITY_SCALE_MPS = 10.0  # the regressed velocity channels are in these units
HEAT_PRIOR = 0.01  # initial probability of a box centre per cell (keeps the focal loss sane)


class PolarHead(nn.Module):
    """BEV features (B, C, A', N') -> heat logits (B, 1, A', N'), regression (B, 8, A', N'),
    or (B, 10, A', N') with the velocity branch (its own layers, so a model without it has
    exactly the weights it always had)."""

    def __init__(self, width: int, depth: int, velocity: bool = False) -> None:
        super().__init__()
        self.decoder = nn.Sequential(*[conv_block(width, width) for _ in range(depth)])
        self.heat_body = conv_block(width, width)
        self.heat_out = nn.Conv2d(width, 1, 1)
        self.reg = nn.Sequential(conv_block(width, width), nn.Conv2d(width, len(REG_CHANNELS), 1))
        self.vel: nn.Module | None = None
        if velocity:
            vel_out = nn.Conv2d(width, len(VELOCITY_CHANNELS), 1)
            self.vel = nn.Sequential(conv_block(width, width), vel_out)
        bias = self.heat_out.bias
        if bias is not None:
            nn.init.constant_(bias, -math.log((1.0 - HEAT_PRIOR) / HEAT_PRIOR))

    def forward(self, bev: Tensor) -> tuple[Tensor, Tensor]:
        x = self.decoder(bev)
        heat: Tensor = self.heat_out(self.heat_body(x))
        reg: Tensor = self.reg(x)
        if self.vel is not None:
            reg = torch.cat([reg, self.vel(x)], dim=1)  # (B, 10, A', N')
        return heat, reg
