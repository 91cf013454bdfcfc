"""The reconstruction task (paper Q1): a U-Net from the subsampled RA map to the full-array map.

Maps enter the network log-compressed to [0, 1] with a *fixed* data range
(:class:`DataRange`) that depends only on the profile and one task constant, never on the
target: the ceiling is ``20 log10(full_scale * n_virtual)`` dB (a full-scale tone
beamformed coherently over all virtual channels; 0 dB = 1 ADC count, as in
``runtime.dsp.log_compress``), the floor a configured ``floor_db``. PSNR is
``10 log10(1 / MSE)`` on those [0, 1] maps, i.e. a data range of ``ceil_db - floor_db``
decibels.
"""

from __future__ import annotations

import hashlib
from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor, nn

from deeperradar.hwconfig.errors import ConfigError
from deeperradar.hwconfig.physics import Scatterers, simulate_adc
from deeperradar.hwconfig.profile import Profile
from deeperradar.runtime.dsp import ceiling_db

from .data import SceneConfig, SyntheticDataset
from .frontend import FrontendConfig, RadarFrontend, log_compress


@dataclass(frozen=True)
class UNetConfig:
    """U-Net size: ``base`` channels at full resolution, doubled at each of ``depth`` levels."""

    base: int = 16
    depth: int = 2
    residual: bool = True

    def __post_init__(self) -> None:
        if self.base < 1 or self.depth < 1:
            raise ConfigError(f"UNetConfig base and depth must be >= 1, got {self}")


def _block(c_in: int, c_out: int) -> nn.Sequential:
    return nn.Sequential(
        nn.Conv2d(c_in, c_out, 3, padding=1),
        nn.GroupNorm(1, c_out),
        nn.SiLU(),
        nn.Conv2d(c_out, c_out, 3, padding=1),
        nn.SiLU(),
    )


class UNet(nn.Module):
    """Subsampled log RA map (B, 1, A, N) -> full-array log RA map (B, 1, A, N).

    A and N must be divisible by ``2 ** depth``. With ``residual`` the network predicts the
    correction to its input, which is already a blurred version of the target.
    """

    def __init__(self, config: UNetConfig | None = None) -> None:
        super().__init__()
        self.config = cfg = config or UNetConfig()
        widths = [cfg.base * 2**i for i in range(cfg.depth + 1)]
        self.enc = nn.ModuleList([_block(1, widths[0])])
        self.enc.extend(_block(widths[i], widths[i + 1]) for i in range(cfg.depth))
        self.up = nn.ModuleList(
            nn.ConvTranspose2d(widths[i + 1], widths[i], 2, stride=2) for i in range(cfg.depth)
        )
        self.dec = nn.ModuleList(_block(2 * widths[i], widths[i]) for i in range(cfg.depth))
        self.head = nn.Conv2d(widths[0], 1, 1)
        if cfg.residual:  # start as the identity map: the input is already a blurred target
            nn.init.zeros_(self.head.weight)
            nn.init.zeros_(self.head.bias)  # type: ignore[arg-type]  # Conv2d has a bias here

    def forward(self, x: Tensor) -> Tensor:
        factor = 2**self.config.depth
        if x.dim() != 4 or x.shape[1] != 1 or x.shape[2] % factor or x.shape[3] % factor:
            raise ConfigError(
                f"UNet input must be (B, 1, A, N) with A, N divisible by {factor}, "
                f"got {tuple(x.shape)}"
            )
        skips = []
        h = x
        for i, block in enumerate(self.enc):
            h = block(h if i == 0 else nn.functional.max_pool2d(h, 2))  # (B, w_i, A/2^i, N/2^i)
            skips.append(h)
        for i in reversed(range(self.config.depth)):
            h = self.up[i](h)  # (B, w_i, A/2^i, N/2^i)
            h = self.dec[i](torch.cat([h, skips[i]], dim=1))
        out: Tensor = self.head(h)  # (B, 1, A, N)
        return x + out if self.config.residual else out


# --------------------------------------------------------------------------- data range
@dataclass(frozen=True)
class DataRange:
    """Fixed dB window of the log-compressed maps: ``[ceil_db - dynamic_range_db, ceil_db]``."""

    floor_db: float
    ceil_db: float

    @property
    def dynamic_range_db(self) -> float:
        return self.ceil_db - self.floor_db

    def compress(self, ra: Tensor) -> Tensor:
        """Linear RA map -> [0, 1] (same shape)."""
        return log_compress(ra, self.floor_db, self.ceil_db)


def data_range(profile: Profile, floor_db: float) -> DataRange:
    """The task's fixed data range, the same dB window as ``runtime.dsp.log_compress``.

    ``ceil_db = 20 log10(full_scale * n_virtual)``: the beamformed magnitude of a full-scale
    tone on all virtual channels (windows are sum-normalised, so 1 ADC count = 0 dB).
    ``floor_db`` is a task constant. Nothing here looks at a map.
    """
    ceil_db = ceiling_db(profile)
    if not floor_db < ceil_db:
        raise ConfigError(f"floor_db must be below {ceil_db:.1f} dB, got {floor_db}")
    return DataRange(floor_db=float(floor_db), ceil_db=ceil_db)


# --------------------------------------------------------------------------- metrics
def psnr(pred: Tensor, target: Tensor, data_range: float = 1.0) -> Tensor:
    """PSNR in dB per map over the last two axes, ``10 log10(range^2 / MSE)``. (...)

    ``data_range`` is fixed by the caller (1.0 for maps compressed by :class:`DataRange`);
    it is never taken from the target. Identical maps give +inf.
    """
    if pred.shape != target.shape:
        raise ConfigError(
            f"psnr needs equal shapes, got {tuple(pred.shape)} and {tuple(target.shape)}"
        )
    mse = (pred - target).square().mean(dim=(-2, -1))
    return 10.0 * torch.log10(data_range**2 / mse)


# --------------------------------------------------------------------------- cached frames
@dataclass(frozen=True)
class FrameCache:
    """Range-Doppler cubes and full-array RA targets of one split, as stored in the .npz.

    ``rd`` (F, C, N, R) complex64 (after DC removal, windows and FFTs, all Rx) and
    ``target`` (F, A, N) float32 (linear full-array RA map, the DDM method of the run).
    """

    rd: np.ndarray
    target: np.ndarray


def point_scene_adc(profile: Profile, rng: np.random.Generator) -> np.ndarray:
    """Fallback frame when ``training.data`` is absent: random point scatterers -> ADC (C, N, R).

    1-6 "cars" of 2-6 scatterers within +-2 m, 5 m to 90 % of the maximum range, inside the
    angle grid, velocities within 80 % of the unambiguous limit; amplitude 1 % of full scale
    at 10 m falling as R^-2 (radar equation), thermal noise 1e-4 of full scale.
    """
    n_cars = int(rng.integers(1, 7))
    centres = rng.uniform(5.0, 0.9 * profile.max_range_m, n_cars)
    sin_fov = np.sin(profile.angles[-1])
    az_c = np.arcsin(rng.uniform(-0.95 * sin_fov, 0.95 * sin_fov, n_cars))
    v_c = rng.uniform(-0.8, 0.8, n_cars) * profile.slot_velocity_mps
    per = rng.integers(2, 7, n_cars)
    rng_m = np.concatenate([c + rng.uniform(-2, 2, k) for c, k in zip(centres, per, strict=True)])
    az = np.concatenate(
        [a + rng.uniform(-2, 2, k) / c for a, c, k in zip(az_c, centres, per, strict=True)]
    )
    vel = np.repeat(v_c, per)
    amp = 0.01 * profile.full_scale * (10.0 / rng_m) ** 2 * rng.exponential(1.0, rng_m.size)
    amp = amp * np.exp(2j * np.pi * rng.random(rng_m.size))
    scat = Scatterers(np.abs(rng_m), az, vel, amp)
    adc: np.ndarray = simulate_adc(profile, scat, noise_std=1e-4 * profile.full_scale, rng=rng)
    return adc


def _radar_only_scenes() -> SceneConfig:
    """The simulator's default scenes, radar only (the reconstruction task needs no more)."""
    return SceneConfig(modalities=("radar",))


def frame_source(
    profile: Profile, split: str, n_frames: int, seed: int, source: str
) -> Iterator[np.ndarray]:
    """Iterator of ADC frames (C, N, R) complex64: ``synthetic`` (training.data) or ``points``."""
    if source == "synthetic":
        ds = SyntheticDataset(profile, split, seed=seed, size=n_frames, config=_radar_only_scenes())
        return (ds[i].adc for i in range(n_frames))
    if source == "points":
        rng = np.random.default_rng([seed, {"train": 0, "val": 1, "test": 2}[split]])
        return (point_scene_adc(profile, rng) for _ in range(n_frames))
    raise ConfigError(f"frame source must be 'synthetic' or 'points', got {source!r}")


def source_fingerprint(profile: Profile, source: str, seed: int) -> str:
    """Short hash of a frame source: its settings and its first train and test frames.

    Keys the frame cache, so that changing the simulator (defaults or physics) gives a new
    cache instead of silently reusing frames from the old one. Costs two frames.
    """
    digest = hashlib.sha256(f"{source}|{seed}|".encode())
    if source == "synthetic":
        digest.update(repr(_radar_only_scenes()).encode())
    for split in ("train", "test"):
        adc = np.ascontiguousarray(next(iter(frame_source(profile, split, 1, seed, source))))
        digest.update(adc.tobytes())
    return digest.hexdigest()[:10]


def build_cache(
    profile: Profile, split: str, n_frames: int, seed: int, source: str, method: str
) -> FrameCache:
    """Run the front-end once per frame: range-Doppler cube and full-array target map."""
    frontend = RadarFrontend(profile, FrontendConfig(method=method))
    rds, targets = [], []
    with torch.no_grad():
        for adc in frame_source(profile, split, n_frames, seed, source):
            rd = frontend.range_doppler(torch.from_numpy(np.asarray(adc))[None])  # (1, C, N, R)
            ones = torch.ones(1, profile.n_rx)
            targets.append(frontend.ra_from_rd(rd, ones)[0].numpy())  # (A, N)
            rds.append(rd[0].numpy())
    return FrameCache(rd=np.stack(rds), target=np.stack(targets).astype(np.float32))
