"""Per-channel errors of one radar instance: gain, phase and element position.

A real cascade radar is never perfectly calibrated: each Tx and Rx chain has its own gain
and phase (LO distribution, PA and LNA spread, feed lines, the radome), and each antenna
sits a little off its drawn position. Virtual channel (t, r) then sees the complex error
``e_t * e_r`` and the position ``p_t + dp_t + p_r + dp_r``; beamforming with the ideal
geometry leaves the raised sidelobes a real array has. ``ArrayErrors`` holds one radar
instance's errors (drawn once, e.g. per dataset seed); ``hwconfig.physics.simulate_adc``
applies them, and ``calibrated_steering_matrix`` is the steering a user who measured them
(as RADIal's calibration table does) would beamform with.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from .errors import ConfigError
from .geometry import rx_positions_m, tx_positions_m, validate_rx
from .profile import Profile

FloatArray = npt.NDArray[np.float64]
ComplexArray = npt.NDArray[np.complex128]


@dataclass(frozen=True, eq=False)
class ArrayErrors:
    """One radar instance's channel errors, in profile order.

    ``tx_gain`` (n_tx,) and ``rx_gain`` (n_rx,) complex multipliers (1 = ideal);
    ``tx_offset_m`` (n_tx, 2) and ``rx_offset_m`` (n_rx, 2) position errors (y, z) in metres.
    """

    tx_gain: ComplexArray
    rx_gain: ComplexArray
    tx_offset_m: FloatArray
    rx_offset_m: FloatArray

    def __post_init__(self) -> None:
        n_tx, n_rx = len(self.tx_gain), len(self.rx_gain)
        shapes = {
            "tx_gain": (np.shape(self.tx_gain), (n_tx,)),
            "rx_gain": (np.shape(self.rx_gain), (n_rx,)),
            "tx_offset_m": (np.shape(self.tx_offset_m), (n_tx, 2)),
            "rx_offset_m": (np.shape(self.rx_offset_m), (n_rx, 2)),
        }
        for name, (got, want) in shapes.items():
            if got != want:
                raise ConfigError(f"ArrayErrors.{name} must have shape {want}, got {got}")
        for name in shapes:
            value = np.asarray(getattr(self, name))
            if not np.all(np.isfinite(value)):
                raise ConfigError(f"ArrayErrors.{name} holds non-finite values")
        if np.any(np.abs(self.tx_gain) == 0) or np.any(np.abs(self.rx_gain) == 0):
            raise ConfigError("ArrayErrors gains must be non-zero (a dead channel is not an error)")

    def check(self, profile: Profile) -> None:
        """Raise ConfigError unless these errors fit ``profile``'s array."""
        if len(self.tx_gain) != profile.n_tx or len(self.rx_gain) != profile.n_rx:
            raise ConfigError(
                f"ArrayErrors for {len(self.tx_gain)} Tx x {len(self.rx_gain)} Rx do not fit "
                f"profile {profile.name!r} ({profile.n_tx} x {profile.n_rx})"
            )

    def virtual_gain(self, rx: Sequence[int] | None = None) -> ComplexArray:
        """Complex error of each virtual channel, Tx-major (n_tx * n_r,)."""
        rx_idx = list(range(len(self.rx_gain))) if rx is None else [int(r) for r in rx]
        out: ComplexArray = (self.tx_gain[:, None] * self.rx_gain[None, rx_idx]).reshape(-1)
        return out

    @staticmethod
    def ideal(profile: Profile) -> ArrayErrors:
        """No error at all (the perfectly calibrated array)."""
        return ArrayErrors(
            tx_gain=np.ones(profile.n_tx, np.complex128),
            rx_gain=np.ones(profile.n_rx, np.complex128),
            tx_offset_m=np.zeros((profile.n_tx, 2)),
            rx_offset_m=np.zeros((profile.n_rx, 2)),
        )


def draw_array_errors(
    profile: Profile,
    rng: np.random.Generator,
    gain_std_db: float,
    phase_std_deg: float,
    position_std_m: float = 0.0,
) -> ArrayErrors:
    """Draw one radar instance: log-normal gains, Gaussian phases and positions per chain.

    Each std applies per physical Tx and per Rx, so a virtual channel's error has about
    sqrt(2) times the std. Positions move in azimuth (y) and elevation (z) alike.
    """
    for name, value in (
        ("gain_std_db", gain_std_db),
        ("phase_std_deg", phase_std_deg),
        ("position_std_m", position_std_m),
    ):
        if not (math.isfinite(value) and value >= 0):
            raise ConfigError(f"{name} must be a finite number >= 0, got {value}")
    n_tx, n_rx = profile.n_tx, profile.n_rx

    def gains(n: int) -> ComplexArray:
        mag = 10.0 ** (rng.normal(0.0, gain_std_db, n) / 20.0)
        phase = np.radians(rng.normal(0.0, phase_std_deg, n))
        out: ComplexArray = (mag * np.exp(1j * phase)).astype(np.complex128)
        return out

    tx_gain, rx_gain = gains(n_tx), gains(n_rx)
    return ArrayErrors(
        tx_gain=tx_gain,
        rx_gain=rx_gain,
        tx_offset_m=rng.normal(0.0, position_std_m, (n_tx, 2)),
        rx_offset_m=rng.normal(0.0, position_std_m, (n_rx, 2)),
    )


def calibrated_steering_matrix(
    profile: Profile,
    errors: ArrayErrors,
    angles: FloatArray | None = None,
    rx: Sequence[int] | None = None,
) -> npt.NDArray[np.complex64]:
    """Steering matrix that knows the errors, (n_angle, n_tx * n_r) complex64, Tx-major.

    Row theta is ``conj(a_true(theta)) / e_v``: the true response of each virtual channel
    (its real position) with its complex error divided out, so ``S @ x`` of a target at
    theta is exactly as coherent as the ideal array with ideal steering (elevation 0).
    Same layout as ``hwconfig.geometry.steering_matrix``.
    """
    errors.check(profile)
    rx_idx = validate_rx(profile, rx)
    theta = profile.angles if angles is None else np.asarray(angles, dtype=np.float64)
    pt = tx_positions_m(profile)[:, 0] + errors.tx_offset_m[:, 0]  # (T,)
    pr = rx_positions_m(profile)[rx_idx, 0] + errors.rx_offset_m[rx_idx, 0]  # (R,)
    p_az = (pt[:, None] + pr[None, :]).reshape(-1)  # (D,) Tx-major
    phase = 2.0 * np.pi * np.sin(theta)[:, None] * p_az[None, :] / profile.wavelength_m
    s = np.exp(-1j * phase) / errors.virtual_gain(rx_idx)[None, :]  # (n_angle, D)
    out: npt.NDArray[np.complex64] = s.astype(np.complex64)
    return out
