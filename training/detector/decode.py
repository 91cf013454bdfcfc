"""Box decoding: heat map peaks -> a fixed number of 3D boxes, in ops ONNX Runtime runs.

3 x 3 max-pool peak picking (a cell is kept where it equals the pooled maximum), a flat top-K
over the grid, then each regression channel is gathered at the peaks and turned into a box
``(score, x, y, z, w, l, h, yaw)`` in the radar frame. No threshold and no NMS: the caller
(AP, the runtime's sinks) decides what score to trust, so the output shape is fixed (B, K, 8).
With the velocity head (a regression of 10 channels) each box also carries its velocity over
ground, ``vx, vy`` in m/s on the radar frame's axes: (B, K, 10), columns
``VELOCITY_BOX_COLUMNS``.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor
from torch.nn import functional as F

from deeperradar.hwconfig.errors import ConfigError

from .head import REG_CHANNELS, VELOCITY_CHANNELS, VELOCITY_SCALE_MPS

BOX_COLUMNS = ("score", "x", "y", "z", "w", "l", "h", "yaw")
VELOCITY_BOX_COLUMNS = (*BOX_COLUMNS, "vx", "vy")


def decode_boxes(
    heat: Tensor,
    reg: Tensor,
    sin_centres: Tensor,
    range_centres: Tensor,
    sin_step: float,
    range_step: float,
    top_k: int,
) -> Tensor:
    """Heat logits (B, 1, A', N') and regression (B, 8, A', N') -> boxes (B, K, 8); a
    regression of 10 channels (the velocity head's two last) -> (B, K, 10).

    ``sin_centres`` (A',) and ``range_centres`` (N',) are the BEV cell centres; ``top_k`` is
    capped at the number of cells.
    """
    b, _, n_a, n_r = heat.shape
    score = torch.sigmoid(heat)  # (B, 1, A', N')
    pooled = F.max_pool2d(score, 3, stride=1, padding=1)
    peaks = score * (pooled == score).to(score.dtype)  # (B, 1, A', N')
    k = min(top_k, n_a * n_r)
    top, idx = torch.topk(peaks.reshape(b, -1), k, dim=1)  # (B, K)
    a = torch.div(idx, n_r, rounding_mode="floor")  # (B, K)
    r = idx - a * n_r
    n_ch = reg.shape[1]
    if n_ch not in (len(REG_CHANNELS), len(REG_CHANNELS) + len(VELOCITY_CHANNELS)):
        raise ConfigError(f"regression must have 8 or 10 channels, got {n_ch}")
    flat = reg.reshape(b, n_ch, -1)  # (B, 8|10, A'*N')
    vals = torch.gather(flat, 2, idx[:, None, :].expand(-1, n_ch, -1))  # (B, 8|10, K)
    box_vals = vals if n_ch == len(REG_CHANNELS) else vals[:, : len(REG_CHANNELS)]
    dr, ds, z, log_w, log_l, log_h, s_yaw, c_yaw = box_vals.unbind(1)  # each (B, K)
    sin_az = (sin_centres[a] + ds * sin_step).clamp(-1.0, 1.0)
    rho = (range_centres[r] + dr * range_step).clamp_min(0.0)
    cos_az = torch.sqrt((1.0 - sin_az * sin_az).clamp_min(0.0))
    azimuth = torch.asin(sin_az)
    yaw = torch.atan2(s_yaw, c_yaw) + azimuth
    yaw = torch.atan2(torch.sin(yaw), torch.cos(yaw))  # wrap to (-pi, pi]
    columns = [
        top,
        rho * cos_az,
        rho * sin_az,
        z,
        torch.exp(log_w.clamp(max=math.log(50.0))),
        torch.exp(log_l.clamp(max=math.log(50.0))),
        torch.exp(log_h.clamp(max=math.log(50.0))),
        yaw,
    ]
    if n_ch > len(REG_CHANNELS):  # along and across the line of sight -> (vx, vy)
        along, across = (VELOCITY_SCALE_MPS * vals[:, 8:]).unbind(1)  # each (B, K)
        columns += [along * cos_az - across * sin_az, along * sin_az + across * cos_az]
    boxes = torch.stack(columns, dim=-1)  # (B, K, 8|10)
    return boxes
