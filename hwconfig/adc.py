"""The one ADC byte layout: int16 I/Q of the enabled receivers, as the radar sends it.

Logical frame (everything in Python): complex ``(n_chirp, n_sample, n_r)``, the
active Rx in ascending profile order. Integer frame: int16 ``(n_chirp, n_sample,
n_r, 2)`` with I then Q on the last axis.

Wire and disk layout (UDP payloads, replay files): int16 little-endian in the order
``(chirp, rx, sample, iq)`` -- per chirp, per active Rx, every sample as I then Q. That is
how a cascade front-end emits a chirp channel by channel, so one chirp is one contiguous
block of ``n_r * n_sample * 4`` bytes.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from .errors import FrameError
from .profile import Profile

BYTES_PER_SAMPLE = 4  # int16 I + int16 Q
WIRE_DTYPE = np.dtype("<i2")

IqArray = npt.NDArray[np.int16]
ComplexArray = npt.NDArray[np.complex64]


def frame_nbytes(profile: Profile, n_r: int) -> int:
    """Bytes of one frame of ``n_r`` receivers on the wire."""
    if not 1 <= n_r <= profile.n_rx:
        raise FrameError(f"n_R must be in 1..{profile.n_rx}, got {n_r}")
    return profile.n_chirp * profile.n_sample * n_r * BYTES_PER_SAMPLE


def _check_iq(iq: npt.NDArray[np.generic]) -> None:
    if iq.ndim != 4 or iq.shape[-1] != 2:
        raise FrameError(f"expected int16 I/Q (n_chirp, n_sample, n_r, 2), got shape {iq.shape}")
    if iq.dtype != np.int16:
        raise FrameError(f"expected dtype int16, got {iq.dtype}")


def pack_frame(iq: IqArray) -> bytes:
    """Serialise int16 I/Q ``(n_chirp, n_sample, n_r, 2)`` to the wire layout."""
    _check_iq(iq)
    wire = np.ascontiguousarray(iq.transpose(0, 2, 1, 3), dtype=WIRE_DTYPE)  # (C, R, N, 2)
    return wire.tobytes()


def unpack_frame(buf: bytes | bytearray | memoryview, profile: Profile, n_r: int) -> IqArray:
    """Parse one wire-layout frame into int16 I/Q ``(n_chirp, n_sample, n_r, 2)``."""
    expected = frame_nbytes(profile, n_r)
    if len(buf) != expected:
        raise FrameError(
            f"frame of {n_r} Rx on profile {profile.name!r} must be {expected} bytes, "
            f"got {len(buf)}"
        )
    wire = np.frombuffer(buf, dtype=WIRE_DTYPE).reshape(
        profile.n_chirp, n_r, profile.n_sample, 2
    )  # (C, R, N, 2)
    out: IqArray = wire.transpose(0, 2, 1, 3).astype(np.int16)  # (C, N, R, 2), native order
    return out


def to_complex(iq: IqArray) -> ComplexArray:
    """int16 I/Q ``(..., 2)`` -> complex64 ``(...)`` in ADC counts."""
    _check_iq(iq)
    out: ComplexArray = iq[..., 0].astype(np.complex64)
    out.imag = iq[..., 1]
    return out


@dataclass(frozen=True)
class QuantizeStats:
    """What the ADC did to a frame: how many I or Q values clipped at full scale."""

    saturated: int
    total: int

    @property
    def saturated_fraction(self) -> float:
        return self.saturated / self.total if self.total else 0.0


def quantize_with_stats(adc: ComplexArray, profile: Profile) -> tuple[IqArray, QuantizeStats]:
    """Complex ADC counts -> int16 I/Q, rounded and clipped at +-``profile.full_scale``."""
    if adc.ndim != 3:
        raise FrameError(f"expected complex (n_chirp, n_sample, n_r), got shape {adc.shape}")
    parts = np.stack([adc.real, adc.imag], axis=-1)  # (C, N, R, 2)
    fs = profile.full_scale
    saturated = int(np.count_nonzero(np.abs(parts) > fs))
    iq: IqArray = np.clip(np.rint(parts), -fs, fs).astype(np.int16)
    return iq, QuantizeStats(saturated=saturated, total=parts.size)


def quantize(adc: ComplexArray, profile: Profile) -> IqArray:
    """Complex ADC counts -> int16 I/Q (see ``quantize_with_stats``)."""
    return quantize_with_stats(adc, profile)[0]
