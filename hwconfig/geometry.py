"""Antenna geometry, the virtual array and steering matrices.

Conventions (DESIGN 3.2): radar frame x forward, y left, z up; azimuth positions lie along
+y, elevation along +z. The profile stores positions in half-wavelength units at the
design frequency; they are converted to metres here, once. Virtual channel
``v = t * n_r + j`` (Tx-major) sits at ``p_t + p_r`` for the j-th selected Rx r.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import numpy.typing as npt

from .errors import ConfigError
from .profile import Profile

FloatArray = npt.NDArray[np.float64]
ComplexArray = npt.NDArray[np.complex64]
TxList = Sequence[int] | npt.NDArray[np.integer] | None


def _half_wave_m(profile: Profile) -> float:
    return profile.design_wavelength_m / 2.0


def tx_positions_m(profile: Profile) -> FloatArray:
    """Tx positions (azimuth along y, elevation along z) in metres, shape (n_tx, 2)."""
    return np.stack([profile.tx_az, profile.tx_el], axis=1).astype(np.float64) * _half_wave_m(
        profile
    )


def rx_positions_m(profile: Profile) -> FloatArray:
    """Rx positions (azimuth along y, elevation along z) in metres, shape (n_rx, 2)."""
    return np.stack([profile.rx_az, profile.rx_el], axis=1).astype(np.float64) * _half_wave_m(
        profile
    )


def validate_rx(profile: Profile, rx: Sequence[int] | npt.NDArray[np.integer] | None) -> list[int]:
    """Return a checked, ascending list of Rx indices (all Rx when ``rx`` is None)."""
    if rx is None:
        return list(range(profile.n_rx))
    out = [int(r) for r in rx]
    if len(out) < 1:
        raise ConfigError("Rx list is empty: at least one receiver is needed")
    if any(r < 0 or r >= profile.n_rx for r in out):
        raise ConfigError(f"Rx indices must lie in 0..{profile.n_rx - 1}, got {out}")
    if len(set(out)) != len(out):
        raise ConfigError(f"Rx indices must be distinct, got {out}")
    if out != sorted(out):
        raise ConfigError(f"Rx indices must be ascending (the radar streams them so), got {out}")
    return out


def validate_tx(profile: Profile, tx: TxList) -> list[int]:
    """Return a checked, ascending list of Tx indices (all Tx when ``tx`` is None)."""
    if tx is None:
        return list(range(profile.n_tx))
    out = [int(t) for t in tx]
    if not out:
        raise ConfigError("Tx list is empty: at least one transmitter is needed")
    if any(t < 0 or t >= profile.n_tx for t in out):
        raise ConfigError(f"Tx indices must lie in 0..{profile.n_tx - 1}, got {out}")
    if len(set(out)) != len(out) or out != sorted(out):
        raise ConfigError(f"Tx indices must be distinct and ascending, got {out}")
    return out


def virtual_positions_m(
    profile: Profile, rx: Sequence[int] | None = None, tx: Sequence[int] | None = None
) -> FloatArray:
    """Virtual-channel positions p_t + p_r, shape (n_t * n_r, 2), Tx-major."""
    rx_idx = validate_rx(profile, rx)
    tx_idx = validate_tx(profile, tx)
    pt = tx_positions_m(profile)[tx_idx]  # (T, 2)
    pr = rx_positions_m(profile)[rx_idx]  # (R, 2)
    return (pt[:, None, :] + pr[None, :, :]).reshape(-1, 2)  # (T*R, 2)


def virtual_index(profile: Profile, t: int, r: int) -> int:
    """Index of virtual channel (Tx t, Rx r) in the full array: t * n_rx + r."""
    return t * profile.n_rx + r


def azimuth_line_array(profile: Profile) -> npt.NDArray[np.int64]:
    """Distinct azimuth positions (half-wavelength units) of the elevation-0 virtual channels.

    For the TI cascade this is the classic 86-element virtual line array of the 9
    azimuth-only Tx.
    """
    tx = [t for t in range(profile.n_tx) if profile.tx_el[t] == 0]
    pos = {profile.tx_az[t] + profile.rx_az[r] for t in tx for r in range(profile.n_rx)}
    return np.asarray(sorted(pos), dtype=np.int64)


def steering_matrix(
    profile: Profile,
    angles: FloatArray | None = None,
    rx: Sequence[int] | None = None,
    tx: Sequence[int] | None = None,
) -> ComplexArray:
    """Azimuth steering matrix S, shape (n_angle, n_t * n_r), complex64.

    Row i is ``conj(a(theta_i))`` with ``a_v(theta) = exp(j 2 pi p_v sin(theta) / lambda)``
    over the virtual channels of the selected Tx and Rx (Tx-major, all Tx when ``tx`` is
    None), so ``S @ x`` beamforms a virtual-channel snapshot x. ``angles`` defaults to the
    profile's grid.
    """
    theta = profile.angles if angles is None else np.asarray(angles, dtype=np.float64)
    p_az = virtual_positions_m(profile, rx, tx)[:, 0]  # (D,)
    phase = 2.0 * np.pi * np.sin(theta)[:, None] * p_az[None, :] / profile.wavelength_m
    s: ComplexArray = np.exp(-1j * phase).astype(np.complex64)  # (n_angle, D)
    return s


def rx_chip_bits(profile: Profile, rx: Sequence[int]) -> list[int]:
    """Per-chip Rx enable masks (bit = chip-local Rx index) for the selected Rx."""
    masks = [0] * profile.n_chips
    for r in validate_rx(profile, rx):
        masks[profile.rx_chip[r]] |= 1 << profile.rx_bit[r]
    return masks


def tx_chip_bits(profile: Profile, tx: Sequence[int]) -> list[int]:
    """Per-chip Tx enable masks (bit = chip-local Tx index) for the selected Tx."""
    masks = [0] * profile.n_chips
    for t in tx:
        if not 0 <= t < profile.n_tx:
            raise ConfigError(f"Tx index {t} outside 0..{profile.n_tx - 1}")
        masks[profile.tx_chip[t]] |= 1 << profile.tx_bit[t]
    return masks
