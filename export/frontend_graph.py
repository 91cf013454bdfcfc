"""The deploy radar front-end as a torch module built for ONNX export: int16 wire ADC -> RA map.

Computes what ``runtime.dsp.range_azimuth`` (gap method) followed by ``runtime.dsp.log_compress``
computes, from the int16 wire frame of the active Rx, with real float32 tensors only: one
MatMul per DFT stage (Cooley-Tukey, twiddles folded into the stage matrices of
``runtime.dsp.factored``), ArgMin for the gap test, one Gather of whole (re/im, Rx) rows for the
DDM decoding and one MatMul for the beamformer. The layout (docs/frontend.md) keeps the re/im
pair beside the digit each stage contracts, so the only permutation on the whole frame is the
first one, on the int16 input.

With ``tx`` (the Tx the radar transmits, ``TX_EN_MASK``) the graph decodes a frame in which
only those Tx transmitted, as ``range_azimuth(..., tx=tx)`` does: the gap test uses every slot
they leave free, the gather reads only their slots and the beamformer's steering is the
Tx x Rx subset's, normalised by D / (n_T * n_R).

Shapes: C = W * S chirps (slot width W, S slots), N = Na * Nb samples (= range bins), R active
Rx, T enabled Tx, A angles, B range bins that DC removal changes.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import Tensor, nn

from deeperradar.hwconfig.ddm_code import DecodableTx
from deeperradar.hwconfig.profile import Profile
from deeperradar.runtime.dsp.factored import graph_constants
from deeperradar.runtime.dsp.ra_map import log_affine


class RadarFrontendGraph(nn.Module):
    """int16 ADC (C, R, N, 2) in the wire layout of the active Rx -> RA map (1, A, N) in [0, 1]."""

    window: Tensor  # (C, 1, N, 2)
    doppler_first: Tensor  # (2W, 2W)
    doppler_second: Tensor  # (W, 2S, 2S)
    range_first: Tensor  # (2Na, 2Na)
    range_second: Tensor  # (Na, 2Nb, 2Nb)
    dc_range: Tensor  # (2N, 2B)
    doppler_dense: Tensor  # (2C, 2C)
    gap: Tensor  # (S, S)
    steering: Tensor  # (T*2R, 2A)
    tx_slots: Tensor  # (T,) int64
    splice: Tensor  # (N,) int64: map column of each natural range bin in [main | side]
    candidate_sum: Tensor  # (1, W) ones: the sum over the W candidates as one product

    def __init__(
        self,
        profile: Profile,
        rx: tuple[int, ...],
        floor_db: float,
        window: str | None = None,
        tx: DecodableTx | tuple[int, ...] | None = None,
        log_scale: bool = True,
    ) -> None:
        super().__init__()
        if tx is not None and not isinstance(tx, DecodableTx):
            tx = tuple(tx)  # hashable: the constants are cached by it
        consts = graph_constants(profile, tuple(rx), window, tx)
        self.profile = profile
        self.rx = consts.rx
        self.tx = consts.tx
        self.range_split = consts.range_split
        self.log_scale = log_scale
        self.tiny, self.log_a, self.log_b = log_affine(profile, floor_db)
        for name in (
            "window",
            "doppler_first",
            "doppler_second",
            "range_first",
            "range_second",
            "dc_range",
            "doppler_dense",
            "gap",
            "steering",
            "tx_slots",
        ):
            self.register_buffer(name, torch.from_numpy(np.array(getattr(consts, name))))
        n = profile.n_sample
        splice = np.arange(n, dtype=np.int64)
        splice[consts.dc_bins] = n + np.arange(len(consts.dc_bins))
        self.register_buffer("splice", torch.from_numpy(splice))
        self.register_buffer("candidate_sum", torch.ones(1, profile.slot_width))

    @property
    def shape(self) -> tuple[int, int, int, int]:
        """The radar input's shape: (n_chirp, n_r, n_sample, 2)."""
        p = self.profile
        return (p.n_chirp, len(self.rx), p.n_sample, 2)

    def range_doppler(self, adc: Tensor) -> Tensor:
        """int16 (C, R, N, 2) -> RD (W, S, Na, Nb, 2, R): [q, s, ka, kb, re/im, rx].

        Doppler bin ``q + W s``, range bin ``ka + Na kb``. Without DC removal: the range bins
        it changes come from ``dc_side``.
        """
        p = self.profile
        n_c, n_r, n_s, _ = self.shape
        w, s = p.slot_width, p.n_slots
        na, nb = self.range_split
        x = adc.to(torch.float32) * self.window  # (C, R, N, 2), both windows at once
        x = x.permute(3, 0, 1, 2)  # (2, C, R, N): re/im to the front (one cheap move)
        x = self.doppler_first @ x.reshape(2 * w, s * n_r * n_s)  # (2W, S*R*N) rows (q, iq)
        x = self.doppler_second @ x.reshape(w, 2 * s, n_r * n_s)  # (W, 2S, R*N) rows (s, iq)
        x = x.reshape(w * s * 2, n_r, n_s).transpose(1, 2)  # (W*S*2, N, R): Rx to the back
        x = self.range_first @ x.reshape(w * s, 2 * na, nb * n_r)  # (W*S, 2Na, Nb*R) (ka, iq)
        x = self.range_second @ x.reshape(w * s, na, 2 * nb, n_r)  # (W*S, Na, 2Nb, R) (kb, iq)
        return x.reshape(w, s, na, nb, 2, n_r)

    def dc_side(self, adc: Tensor) -> Tensor:
        """The exact RD of the B range bins DC removal changes: (W, S, B, 2, R)."""
        p = self.profile
        n_c, n_r, n_s, _ = self.shape
        n_b = self.dc_range.shape[1] // 2
        x = adc.to(torch.float32).reshape(n_c * n_r, 2 * n_s) @ self.dc_range  # (C*R, 2B)
        x = x.reshape(n_c, n_r, n_b, 2).permute(0, 3, 2, 1)  # (C, 2, B, R) small
        x = self.doppler_dense @ x.reshape(2 * n_c, n_b * n_r)  # (2C, B*R) rows (q, s, iq)
        x = x.reshape(p.slot_width, p.n_slots, 2, n_b, n_r)
        return x.permute(0, 1, 3, 2, 4)  # (W, S, B, 2, R)

    def ra_from_rd(self, rd: Tensor) -> Tensor:
        """Gap-decoded, beamformed, normalised linear RA (M, A) from RD (W, S, M, 2, R)."""
        w, s, m, _, n_r = rd.shape
        power = (rd * rd).sum(dim=(3, 4))  # (W, S, M)
        slot = (self.gap @ power).argmin(dim=1)  # (W, M) Tx0 slot per (q, range)
        q = torch.arange(w, device=rd.device).reshape(w, 1, 1)
        rng = torch.arange(m, device=rd.device).reshape(1, m, 1)
        tx_slot = (slot[:, :, None] + self.tx_slots) % s  # (W, M, T)
        rows = (q * s + tx_slot) * m + rng  # (W, M, T) rows of (q, s, range)
        x = rd.reshape(w * s * m, 2 * n_r).index_select(0, rows.flatten())  # the DDM gather
        y = x.reshape(w * m, -1) @ self.steering  # (W*M, 2A) [re | im]
        n_a = y.shape[1] // 2
        re, im = y[:, :n_a], y[:, n_a:]  # one Split of the two contiguous halves
        mag = torch.sqrt(re * re + im * im)  # (W*M, A): Mul, not Pow; no ReduceSum over re/im
        # the sum over the W candidates as one GEMV: ORT's ReduceSum over the leading axis
        # ran at a tenth of copy speed (bench/graph_speed.py profiles it)
        return (self.candidate_sum @ mag.reshape(w, -1)).reshape(m, -1)  # (M, A)

    def forward(self, adc: Tensor) -> Tensor:
        na, nb = self.range_split
        main = self.ra_from_rd(self.range_doppler(adc).flatten(2, 3))  # (Na*Nb, A) ka-major
        main = main.reshape(na, nb, -1).transpose(0, 1).reshape(na * nb, -1)  # natural order
        side = self.ra_from_rd(self.dc_side(adc))  # (B, A)
        ra = torch.cat([main, side], dim=0).index_select(0, self.splice).T  # (A, N)
        if self.log_scale:
            ra = (ra.clamp_min(self.tiny).log() * self.log_a + self.log_b).clamp(0.0, 1.0)
        return ra[None]  # (1, A, N)
