"""The RA-map cache: the radar branch's input computed once per frame while the masks are fixed.

The radar front-end (DDM decode, beamformer, |y|, Doppler mean, log compression) has no
parameters and no randomness. When a step's Rx mask (and Tx mask, where the model designs Tx)
is fixed — a heuristic or fixed layout, or a learned design in the recipe's final hard phase
(``MimoDesign.deployed``) — its output for a frame is a constant, so the cache computes every
training frame's RA map once for that mask and the steps read it instead of the range-Doppler
cube. A mask that can change (a learned design outside the hard phase) is never cached; a new
fixed mask rebuilds the cache.

The cached map is the same function of the same cube as the uncached step's; the two differ only
by float32 round-off of the batched GEMMs (the front-end runs on chunks of ``chunk`` frames here
and on the step's batch there).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch
from torch import Tensor

from .frames import FrameSet
from .model import DeeperRadarModel

MaskKey = tuple[tuple[int, ...], tuple[int, ...] | None]


def fixed_masks(model: DeeperRadarModel) -> MaskKey | None:
    """The fixed (Rx, Tx) indices this step's radar input uses, or None when the model has no
    radar branch or a mask is still a random sample."""
    if model.frontend is None:
        return None
    rx = model.mimo
    if rx.learned and not rx.deployed:
        return None
    tx = model.mimo_tx
    if tx is not None and tx.learned and not tx.deployed:
        return None
    return tuple(rx.selected_rx()), None if tx is None else tuple(tx.selected_rx())


class RaMapCache:
    """Every training frame's normalised RA map (F, A, N) for the model's current fixed masks."""

    def __init__(self, frames: FrameSet, chunk: int = 32) -> None:
        self.frames = frames
        self.chunk = chunk
        self.key: MaskKey | None = None
        self.maps: Tensor | None = None
        self.builds = 0  # how many times a fixed mask had to be computed (a new mask rebuilds)

    def lookup(
        self, model: DeeperRadarModel, idx: Sequence[int] | np.ndarray, device: torch.device
    ) -> Tensor | None:
        """The RA maps (B, A, N) of frames ``idx`` in ascending frame order (the order
        ``selection.to_tensors`` reads them), or None when the masks are not fixed."""
        key = fixed_masks(model)
        if key is None:
            return None
        if key != self.key or self.maps is None:
            self.maps = self._build(model, device)
            self.key = key
            self.builds += 1
        order = torch.from_numpy(np.sort(np.asarray(idx, dtype=np.int64)))
        return self.maps[order].to(device)

    def _build(self, model: DeeperRadarModel, device: torch.device) -> Tensor:
        """The RA maps of all frames for the model's hard masks, computed chunk by chunk."""
        rd_all = self.frames.rd
        n = len(rd_all)
        mask = model.mimo.hard_mask().to(device)[None]
        tx_mask = None if model.mimo_tx is None else model.mimo_tx.hard_mask().to(device)[None]
        parts = []
        with torch.no_grad():
            for lo in range(0, n, self.chunk):
                rd = torch.from_numpy(np.array(rd_all[lo : lo + self.chunk]))  # a writable copy
                b = rd.shape[0]
                tm = None if tx_mask is None else tx_mask.expand(b, -1)
                ra = model.radar_input_rd(rd.to(device), mask.expand(b, -1), tm)
                parts.append(ra.cpu())
        return torch.cat(parts)
