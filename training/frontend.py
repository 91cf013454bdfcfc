"""Differentiable torch radar front-end: ADC -> masked, normalised range-azimuth map.

The twin of the numpy reference ``deeperradar.runtime.dsp`` (DESIGN 3.3), tested against it
to float32 tolerance: DC removal, window and range FFT over samples, window and Doppler FFT
over chirps, DDM decoding (``full``: every Doppler bin is a Tx0 candidate; ``gap``: per range
bin and reduced Doppler bin, the Tx0 slot is the candidate whose following empty slots hold
the least energy), the receiver mask ``m`` (repeated per Tx), beamforming with the steering
matrix of ``hwconfig.geometry`` and the map ``RA = mean_k |S (m * x)| * D / sum(m * 1)``.

The mask enters the beamforming as a multiplier, so the gradient of any loss on the map
reaches the MIMO design module. The gap method's slot choice is discrete: it weighs each
Rx's empty-slot energy by the (detached) mask, which for a 0/1 mask is exactly what the
radar sees when only the kept Rx stream.

Shapes: ``B`` batch, ``C`` chirps, ``N`` samples (= range bins), ``R`` physical Rx,
``T`` Tx, ``D = T * R`` virtual channels (Tx-major), ``K`` Doppler candidates, ``A`` angles.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
import torch
from torch import Tensor, nn

from deeperradar.hwconfig.ddm_code import as_decodable
from deeperradar.hwconfig.ddm_code import empty_slots as ddm_empty_slots
from deeperradar.hwconfig.errors import ConfigError, FrameError
from deeperradar.hwconfig.geometry import steering_matrix
from deeperradar.hwconfig.profile import Profile
from deeperradar.runtime.dsp import METHODS, fft_window
from deeperradar.runtime.dsp.spectra import check_window


@dataclass(frozen=True)
class FrontendConfig:
    """Front-end options: DDM decoding method and window (None: the profile's window)."""

    method: str = "gap"
    window: str | None = None

    def __post_init__(self) -> None:
        if self.method not in METHODS:
            raise ConfigError(
                f"FrontendConfig.method must be one of {METHODS}, got {self.method!r}"
            )
        if self.window is not None:
            check_window(self.window)


# --------------------------------------------------------------------------- stages
def remove_dc(adc: Tensor) -> Tensor:
    """Subtract each chirp's mean over samples, per Rx. (..., C, N, R) -> same."""
    return adc - adc.mean(dim=-2, keepdim=True)


def range_doppler(adc: Tensor, win_range: Tensor, win_doppler: Tensor) -> Tensor:
    """Windowed range FFT over samples, then Doppler FFT over chirps.

    adc (..., C, N, R) complex -> range-Doppler cube (..., C, N, R) complex: (Doppler, range,
    Rx), the one RD layout of the project (docs/frontend.md).
    """
    x = adc * (win_doppler[:, None] * win_range[None, :])[:, :, None]  # both windows at once
    x = torch.fft.fft(x, dim=-2)  # range bins
    rd: Tensor = torch.fft.fft(x, dim=-3)  # (..., C, N, R) Doppler bins
    return rd


def ddm_full(rd: Tensor, tx_offsets: Tensor) -> Tensor:
    """Every Doppler bin k as a Tx0 candidate: x[..., n, k, t*R + r] = rd[..., (k + o_t) % C, n, r].

    rd (..., C, N, R) -> virtual snapshots (..., N, C, T*R).
    """
    n_chirp = rd.shape[-3]
    k = torch.arange(n_chirp, device=rd.device)
    idx = (k[:, None] + tx_offsets[None, :]) % n_chirp  # (C, T)
    x = rd[..., idx, :, :]  # (..., C, T, N, R)
    return x.movedim(-2, -4).flatten(-2)  # (..., N, C, T*R)


def gap_candidates(
    rd: Tensor, slot_width: int, empty_slots: tuple[int, ...], rx_weight: Tensor | None = None
) -> Tensor:
    """Tx0 Doppler bin per (range, reduced bin j): the slot with the least empty-slot energy.

    rd (..., C, N, R); ``rx_weight`` (..., R) weighs each Rx energy by w^2 (the mask; None = all
    ones). Returns the chosen bins ``k0 = j + s * slot_width``, int64 (..., N, slot_width).
    """
    n_chirp, n_range = rd.shape[-3], rd.shape[-2]
    n_slots = n_chirp // slot_width
    power = rd.real.square() + rd.imag.square()  # (..., C, N, R)
    if rx_weight is not None:
        power = power * rx_weight.detach().square()[..., None, None, :]  # as runtime.dsp: w^2
    power = power.sum(dim=-1)  # (..., C, N)
    power = power.reshape(*power.shape[:-2], n_slots, slot_width, n_range)  # (..., S, W, N)
    energy = torch.zeros_like(power)
    for e in empty_slots:  # energy in slot s + e, for each candidate slot s
        energy = energy + torch.roll(power, shifts=-e, dims=-3)
    slot = energy.argmin(dim=-3).transpose(-1, -2)  # (..., N, W)
    j = torch.arange(slot_width, device=rd.device)
    return slot * slot_width + j  # (..., N, W)


def ddm_gap(rd: Tensor, k0: Tensor, tx_offsets: Tensor) -> Tensor:
    """Virtual snapshots at the chosen Tx0 bins.

    rd (..., C, N, R), k0 (..., N, W) -> (..., N, W, T*R).
    """
    n_chirp, n_rx = rd.shape[-3], rd.shape[-1]
    n_w, n_t = k0.shape[-1], tx_offsets.shape[0]
    idx = (k0[..., None] + tx_offsets) % n_chirp  # (..., N, W, T)
    idx = idx.flatten(-2).transpose(-1, -2)  # (..., W*T, N)
    x = torch.gather(rd, -3, idx[..., None].expand(*idx.shape, n_rx))  # (..., W*T, N, R)
    x = x.reshape(*x.shape[:-3], n_w, n_t, x.shape[-2], n_rx).movedim(-2, -4)  # (..., N, W, T, R)
    return x.flatten(-2)  # (..., N, W, T*R): v = t*R + r


def beamform_ra(x: Tensor, steering: Tensor, mask: Tensor) -> Tensor:
    """RA map ``mean_k |S (m_v * x)| * D / sum(m_v)``.

    x (B, N, K, D) complex, steering (A, D) complex, mask (B, D) real -> (B, A, N) float.
    """
    b, n, k, d = x.shape
    s_masked = steering[None] * mask[:, None, :].to(steering.dtype)  # (B, A, D)
    y = x.reshape(b, n * k, d) @ s_masked.transpose(-1, -2)  # (B, N*K, A)
    mag = y.abs().reshape(b, n, k, -1).mean(dim=2)  # (B, N, A)
    scale = d / mask.sum(dim=-1).clamp_min(1e-12)  # (B,)
    return mag.transpose(1, 2) * scale[:, None, None]  # (B, A, N)


def log_compress(ra: Tensor, floor_db: float, ceil_db: float) -> Tensor:
    """Map a linear RA map to [0, 1]: ``(clip(20 log10 ra, floor, ceil) - floor) / range``."""
    tiny = 10.0 ** (floor_db / 20.0) * 1e-3
    db = 20.0 * torch.log10(ra.clamp_min(tiny))
    return (db.clamp(floor_db, ceil_db) - floor_db) / (ceil_db - floor_db)


# --------------------------------------------------------------------------- module
class RadarFrontend(nn.Module):
    """ADC (B, C, N, R) or range-Doppler (B, C, N, R) + Rx mask (B, R) -> RA map (B, A, N)."""

    win_range: Tensor  # (N,) buffers, registered in __init__
    win_doppler: Tensor  # (C,)
    steering: Tensor  # (A, D) complex64, Tx-major columns
    tx_offsets: Tensor  # (T,) int64 Doppler bins

    def __init__(
        self,
        profile: Profile,
        config: FrontendConfig | None = None,
        steering: npt.NDArray[np.complexfloating] | None = None,
    ) -> None:
        """``steering``: a Tx-major (n_angle, n_tx * n_rx) matrix to beamform with instead of
        the ideal geometry's (e.g. one calibrated for the radar's channel errors)."""
        super().__init__()
        self.profile = profile
        self.config = config or FrontendConfig()
        win = self.config.window or profile.window
        # The runtime's windows (periodic, divided by their sum): both chains share one scale.
        self.register_buffer("win_range", torch.tensor(fft_window(win, profile.n_sample)))
        self.register_buffer("win_doppler", torch.tensor(fft_window(win, profile.n_chirp)))
        if steering is None:
            steering = steering_matrix(profile)
        want = (profile.n_angle, profile.n_virtual)
        if steering.shape != want:
            raise ConfigError(
                f"steering must be (n_angle, n_tx * n_rx) = {want}, got {steering.shape}"
            )
        s = torch.from_numpy(np.ascontiguousarray(steering, dtype=np.complex64))
        self.register_buffer("steering", s)  # (A, D)
        self.register_buffer("tx_offsets", torch.from_numpy(profile.tx_offsets.copy()))  # (T,)

    def range_doppler(self, adc: Tensor) -> Tensor:
        """DC removal, windows and both FFTs: (B, C, N, R) complex -> (B, C, N, R) complex64."""
        p = self.profile
        if adc.shape[-3:] != (p.n_chirp, p.n_sample, p.n_rx):
            raise FrameError(
                f"ADC must end in (n_chirp, n_sample, n_rx) = {(p.n_chirp, p.n_sample, p.n_rx)}, "
                f"got {tuple(adc.shape)}"
            )
        adc = adc.to(torch.complex64)
        return range_doppler(remove_dc(adc), self.win_range, self.win_doppler)

    def virtual_snapshots(
        self, rd: Tensor, mask: Tensor, transmitted: Sequence[int] | None = None
    ) -> Tensor:
        """DDM decoding: rd (B, C, N, R), mask (B, R) -> (B, N, K, D), K = C or slot width.

        ``transmitted``: the Tx the radar ran (all when None, as in the simulated training
        data); the gap test then uses every slot they leave free (``hwconfig.ddm_code``).
        """
        if self.config.method == "full":
            return ddm_full(rd, self.tx_offsets)
        empty = self.profile.empty_slots
        if transmitted is not None:
            empty = ddm_empty_slots(self.profile, as_decodable(self.profile, transmitted))
        k0 = gap_candidates(rd, self.profile.slot_width, empty, mask)
        return ddm_gap(rd, k0, self.tx_offsets)

    def ra_from_rd(
        self,
        rd: Tensor,
        mask: Tensor,
        tx_mask: Tensor | None = None,
        transmitted: Sequence[int] | None = None,
    ) -> Tensor:
        """Masked, normalised RA map from range-Doppler: (B, C, N, R), (B, R) -> (B, A, N).

        ``tx_mask`` (B, T) or (T,) weighs each Tx's virtual channels (all 1 when None): the
        virtual mask is ``m[t * R + r] = tx_mask[t] * mask[r]``. ``transmitted``: see
        ``virtual_snapshots`` (a deployed radar that ran only the kept Tx).
        """
        p = self.profile
        if rd.dim() != 4 or tuple(rd.shape[1:]) != (p.n_chirp, p.n_sample, p.n_rx):
            raise FrameError(
                f"RD must be (B, n_chirp, n_range, n_rx) = (B, {p.n_chirp}, {p.n_sample}, "
                f"{p.n_rx}), got {tuple(rd.shape)} (a cache from before the (Doppler, range, Rx) "
                "layout must be rebuilt)"
            )
        mask = self._check_mask(mask, rd.shape[0])
        x = self.virtual_snapshots(rd, mask, transmitted)  # (B, N, K, D)
        if tx_mask is None:
            mask_v = mask.repeat(1, self.profile.n_tx)  # (B, D) Tx-major: v = t*R + r
        else:
            t_m = self._check_mask(tx_mask, rd.shape[0], self.profile.n_tx, "tx_mask")
            mask_v = (t_m[:, :, None] * mask[:, None, :]).reshape(rd.shape[0], -1)
        return beamform_ra(x, self.steering, mask_v)

    def forward(self, adc: Tensor, mask: Tensor | None = None) -> Tensor:
        """RA map (B, A, N) float32 from ADC (B, C, N, R); mask (B, R) or (R,), None = all Rx."""
        squeeze = adc.dim() == 3
        if squeeze:
            adc = adc[None]
        if mask is None:
            mask = torch.ones(adc.shape[0], self.profile.n_rx, device=adc.device)
        ra = self.ra_from_rd(self.range_doppler(adc), mask)
        return ra[0] if squeeze else ra

    def _check_mask(
        self, mask: Tensor, batch: int, n: int | None = None, name: str = "mask"
    ) -> Tensor:
        n = self.profile.n_rx if n is None else n
        if mask.dim() == 1:
            mask = mask[None].expand(batch, -1)
        if mask.shape != (batch, n):
            raise ConfigError(f"{name} must have shape ({batch}, {n}), got {tuple(mask.shape)}")
        return mask.to(torch.float32)
