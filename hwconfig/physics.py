"""ADC physics: point scatterers -> the complex baseband ADC of the enabled receivers.

Implements the signal model of DESIGN 3.2 exactly. A scatterer k at range R, radial
velocity v (positive = receding), azimuth theta, elevation phi and complex amplitude a
gives on chirp c, sample n, Tx t, Rx r::

    a * exp(j 2 pi (n R / (n_sample dR) + c 2 v T_chirp / lambda
                     + (y_t + y_r) sin(theta) cos(phi) / lambda + (z_t + z_r) sin(phi) / lambda))
      * exp(j 2 pi o_t c / n_chirp)

and each Rx sees the sum over the enabled Tx (DDM: all transmit at once). With phi = 0 the
elevation term vanishes and this is the design's formula. The sum over scatterers is two
matrix products (slow-time x space, then x fast-time), never a Python loop over samples.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from .adc import IqArray, quantize
from .array_errors import ArrayErrors
from .errors import ConfigError
from .geometry import rx_positions_m, tx_positions_m, validate_rx
from .profile import Profile

FloatArray = npt.NDArray[np.float64]
ComplexArray = npt.NDArray[np.complex64]


@dataclass(frozen=True)
class Scatterers:
    """K point scatterers in the radar frame; every field has shape (K,)."""

    range_m: FloatArray
    azimuth_rad: FloatArray
    velocity_mps: FloatArray
    amplitude: npt.NDArray[np.complexfloating] | FloatArray
    elevation_rad: FloatArray | None = None

    def __post_init__(self) -> None:
        k = np.shape(self.range_m)
        fields = {
            "azimuth_rad": self.azimuth_rad,
            "velocity_mps": self.velocity_mps,
            "amplitude": self.amplitude,
        }
        if self.elevation_rad is not None:
            fields["elevation_rad"] = self.elevation_rad
        if len(k) != 1:
            raise ConfigError(f"Scatterers.range_m must be 1-D, got shape {k}")
        for name, value in fields.items():
            if np.shape(value) != k:
                raise ConfigError(f"Scatterers.{name} must have shape {k}, got {np.shape(value)}")
        for name, value in {"range_m": self.range_m, **fields}.items():
            if not np.all(np.isfinite(value)):
                raise ConfigError(f"Scatterers.{name} holds non-finite values")
        if np.any(np.asarray(self.range_m) < 0):
            raise ConfigError("Scatterers.range_m must be >= 0")

    def __len__(self) -> int:
        return int(np.shape(self.range_m)[0])

    @staticmethod
    def concat(parts: Sequence[Scatterers]) -> Scatterers:
        """Join several scatterer sets into one."""
        elev = [p.elevation_rad if p.elevation_rad is not None else np.zeros(len(p)) for p in parts]
        return Scatterers(
            range_m=np.concatenate([p.range_m for p in parts]),
            azimuth_rad=np.concatenate([p.azimuth_rad for p in parts]),
            velocity_mps=np.concatenate([p.velocity_mps for p in parts]),
            amplitude=np.concatenate([np.asarray(p.amplitude, np.complex128) for p in parts]),
            elevation_rad=np.concatenate(elev),
        )


def simulate_adc(
    profile: Profile,
    scatterers: Scatterers,
    rx: Sequence[int] | None = None,
    tx: Sequence[int] | None = None,
    noise_std: float = 0.0,
    rng: np.random.Generator | None = None,
    errors: ArrayErrors | None = None,
) -> ComplexArray:
    """Complex ADC counts of the selected Rx, shape (n_chirp, n_sample, len(rx)), complex64.

    ``tx`` lists the transmitting Tx (all when None); ``noise_std`` is the standard deviation
    of the complex thermal noise per sample (I and Q each get ``noise_std / sqrt(2)``),
    drawn from ``rng`` (required when ``noise_std > 0``, so results stay reproducible).
    ``errors``: the radar instance's per-channel gain, phase and position errors (None:
    the ideal array).
    """
    if errors is not None:
        errors.check(profile)
    rx_idx = validate_rx(profile, rx)
    tx_idx = list(range(profile.n_tx)) if tx is None else [int(t) for t in tx]
    if any(t < 0 or t >= profile.n_tx for t in tx_idx) or len(set(tx_idx)) != len(tx_idx):
        raise ConfigError(f"Tx indices must be distinct in 0..{profile.n_tx - 1}, got {tx_idx}")
    if noise_std < 0:
        raise ConfigError(f"noise_std must be >= 0, got {noise_std}")

    out_shape = (profile.n_chirp, profile.n_sample, len(rx_idx))
    if len(scatterers) == 0:
        adc = np.zeros(out_shape, dtype=np.complex64)
    else:
        adc = _scatterer_sum(profile, scatterers, rx_idx, tx_idx, errors)
    if noise_std > 0:
        if rng is None:
            raise ConfigError("noise_std > 0 needs an explicit rng for reproducibility")
        scale = noise_std / np.sqrt(2.0)
        noise = rng.standard_normal((*out_shape, 2), dtype=np.float32) * np.float32(scale)
        adc += noise[..., 0] + 1j * noise[..., 1]
    result: ComplexArray = adc.astype(np.complex64, copy=False)
    return result


def simulate_frame_int16(
    profile: Profile,
    scatterers: Scatterers,
    rx: Sequence[int] | None = None,
    tx: Sequence[int] | None = None,
    noise_std: float = 0.0,
    rng: np.random.Generator | None = None,
    errors: ArrayErrors | None = None,
) -> IqArray:
    """The radar's output for one frame: int16 I/Q (n_chirp, n_sample, len(rx), 2), saturated."""
    return quantize(simulate_adc(profile, scatterers, rx, tx, noise_std, rng, errors), profile)


def _scatterer_sum(
    profile: Profile,
    scatterers: Scatterers,
    rx_idx: list[int],
    tx_idx: list[int],
    errors: ArrayErrors | None,
) -> ComplexArray:
    """Noise-free ADC (n_chirp, n_sample, n_r) complex64 of the scatterers.

    Scatterers that share direction and velocity exactly (a distributed return drawn on a
    direction grid) share their slow-time x space factor, so they are summed over fast time
    first: the cost is (groups x n_chirp n_r) @ (groups x n_sample) plus K x n_sample.
    """
    n_c, n_s, lam = profile.n_chirp, profile.n_sample, profile.wavelength_m
    r = np.asarray(scatterers.range_m, np.float64)  # (K,)
    theta = np.asarray(scatterers.azimuth_rad, np.float64)
    phi = (
        np.zeros_like(r)
        if scatterers.elevation_rad is None
        else np.asarray(scatterers.elevation_rad, np.float64)
    )
    v = np.asarray(scatterers.velocity_mps, np.float64)
    amp = np.asarray(scatterers.amplitude, np.complex128)

    keys = np.stack([theta, phi, v], axis=1)  # (K, 3)
    uniq, inverse = np.unique(keys, axis=0, return_inverse=True)
    grouped = len(uniq) < len(r)
    if grouped:
        order = np.argsort(inverse, kind="stable")
        r, amp = r[order], amp[order]
        theta, phi, v = uniq[:, 0], uniq[:, 1], uniq[:, 2]
    # Fast time per scatterer, laid out (N, K) so that the group sums run along contiguous
    # memory: the phase per sample in turns, reduced to one turn before float32 (exact to
    # ~1e-5 rad), then cos/sin.
    step = np.mod(r / (n_s * profile.range_bin_m), 1.0).astype(np.float32)  # (K,)
    turns = np.arange(n_s, dtype=np.float32)[:, None] * step[None, :]  # (N, K)
    arg = np.float32(2.0 * np.pi) * (turns - np.floor(turns))
    fast_t = np.empty(arg.shape, dtype=np.complex64)
    fast_t.real = np.cos(arg)
    fast_t.imag = np.sin(arg)
    fast_t *= amp.astype(np.complex64)[None, :]
    if grouped:
        starts = np.flatnonzero(np.r_[True, np.diff(inverse[order]) != 0])
        fast_t = np.add.reduceat(fast_t, starts, axis=1)  # (N, G)

    pt = tx_positions_m(profile)[tx_idx]  # (T, 2) y, z
    pr = rx_positions_m(profile)[rx_idx]  # (R, 2)
    if errors is not None:
        pt = pt + errors.tx_offset_m[tx_idx]
        pr = pr + errors.rx_offset_m[rx_idx]
    dir_yz = np.stack([np.sin(theta) * np.cos(phi), np.sin(phi)], axis=1)  # (G, 2)
    tx_phase = np.exp(2j * np.pi * (dir_yz @ pt.T) / lam)  # (G, T)
    rx_phase = np.exp(2j * np.pi * (dir_yz @ pr.T) / lam)  # (G, R)
    if errors is not None:
        tx_phase *= errors.tx_gain[tx_idx][None, :]
        rx_phase *= errors.rx_gain[rx_idx][None, :]

    c = np.arange(n_c)
    f_dop = 2.0 * v * profile.chirp_period_s / lam  # (G,) cycles per chirp
    # Sum over Tx: the Doppler ramp times the DDM codes weighted by each Tx's spatial phase,
    # exp(2 pi j f c) * sum_t tx_phase[t] exp(2 pi j o_t c / n_chirp) -> (G, C).
    ddm = np.exp(2j * np.pi * np.outer(profile.tx_offsets[tx_idx] / n_c, c))  # (T, C)
    chirp_tx = np.exp(2j * np.pi * np.outer(f_dop, c)) * (tx_phase @ ddm)  # (G, C)
    # (C, R, G) -> (C*R, G), built in complex64 straight in the layout of the product.
    space_time = np.multiply(
        chirp_tx.T.astype(np.complex64)[:, None, :], rx_phase.T.astype(np.complex64)[None, :, :]
    ).reshape(n_c * len(rx_idx), -1)
    cube = space_time @ fast_t.T  # (C*R, N)
    out: ComplexArray = cube.reshape(n_c, len(rx_idx), n_s).transpose(0, 2, 1).copy()
    return out
