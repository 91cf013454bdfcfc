"""Beamforming of DDM virtual snapshots, and the per-(profile, Rx) constants it needs.

The beamformer is one complex64 matrix product ``y = X @ S^T``: X the snapshots of
``ddm_decode`` flattened to (n_range * n_cand, n_tx * n_r) in hwconfig's Tx-major order, S the
steering matrix of the selected Rx (``hwconfig.geometry.steering_matrix``). numpy hands it to
BLAS ``cgemm`` with the long axis as rows, the shape it runs fastest (bench/profile_frontend.py).
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from functools import lru_cache

import numpy as np
import numpy.typing as npt

from deeperradar.hwconfig.ddm_code import empty_slots
from deeperradar.hwconfig.errors import ConfigError
from deeperradar.hwconfig.geometry import steering_matrix
from deeperradar.hwconfig.profile import Profile

from .spectra import fft_window

Complex64Array = npt.NDArray[np.complex64]
Float32Array = npt.NDArray[np.float32]
IntArray = npt.NDArray[np.int64]


@dataclass(frozen=True)
class ChainConstants:
    """Everything the chain precomputes for one (profile, Rx subset, window, Tx subset).

    Read-only. ``tx`` lists the Tx that transmitted (all for training data); ``empty_slots``
    are the slots none of them uses, the gap the decoder tests (``hwconfig.ddm_code``).

    window (n_chirp, n_sample, 1) float32 is the Doppler x range window (each sum-normalised);
    dc_bins (B,) the range bins DC removal changes and dc_spectrum (B,) complex64 the window's
    spectrum there (the chain removes DC after the range FFT, at those bins only);
    steering_t (n_t * n_r, n_angle) complex64 is S^T; tx_offsets (n_t,) Doppler
    bins of the listed Tx.
    """

    rx: tuple[int, ...]
    window: str
    window_2d: Float32Array
    doppler_window: Float32Array
    dc_bins: IntArray
    dc_spectrum: Complex64Array
    steering_t: Complex64Array
    tx_offsets: IntArray
    tx: tuple[int, ...] = ()
    empty_slots: tuple[int, ...] = ()


def _dc_terms(range_window: Float32Array) -> tuple[IntArray, Complex64Array]:
    spectrum = np.fft.fft(range_window.astype(np.float64))
    # the float32 window's rounding leaves ~1e-8 elsewhere; a real side lobe is far above 1e-5
    bins = np.flatnonzero(np.abs(spectrum) > 1e-5 * np.abs(spectrum).max()).astype(np.int64)
    return bins, spectrum[bins].astype(np.complex64)


@lru_cache(maxsize=64)
def chain_constants(
    profile: Profile, rx: tuple[int, ...], window: str, tx: tuple[int, ...] | None = None
) -> ChainConstants:
    """Build (once per key, LRU-cached) the constants for ``rx`` and ``tx`` (ascending profile
    indices; ``tx`` None: all Tx)."""
    tx_t = tuple(range(profile.n_tx)) if tx is None else tx
    s_t = np.ascontiguousarray(steering_matrix(profile, rx=list(rx), tx=list(tx_t)).T)  # (T*R, A)
    offs = np.asarray(profile.tx_offsets, dtype=np.int64)[list(tx_t)].copy()
    w_r = fft_window(window, profile.n_sample)
    w_d = fft_window(window, profile.n_chirp)
    w2 = (w_d[:, None] * w_r[None, :])[:, :, None].astype(np.float32)
    bins, spec = _dc_terms(w_r)
    for arr in (s_t, offs, w2, bins, spec):
        arr.flags.writeable = False
    return ChainConstants(
        rx=rx,
        window=window,
        window_2d=w2,
        doppler_window=w_d,
        dc_bins=bins,
        dc_spectrum=spec,
        steering_t=s_t,
        tx_offsets=offs,
        tx=tx_t,
        empty_slots=empty_slots(profile, tx_t),
    )


def with_steering(
    consts: ChainConstants, profile: Profile, steering: npt.ArrayLike
) -> ChainConstants:
    """``consts`` with another Tx-major steering matrix (n_angle, n_t * len(consts.rx)),
    e.g. one calibrated for a radar's channel errors (``hwconfig.array_errors``)."""
    s = np.asarray(steering)
    expected = (profile.n_angle, len(consts.tx) * len(consts.rx))
    if s.shape != expected or not np.iscomplexobj(s):
        raise ConfigError(
            f"steering must be complex (n_angle, n_t * n_r) = {expected}, got {s.dtype} {s.shape}"
        )
    s_t = np.ascontiguousarray(s.astype(np.complex64).T)
    s_t.flags.writeable = False
    return replace(consts, steering_t=s_t)


def beamform(snapshots: Complex64Array, steering: Complex64Array) -> Complex64Array:
    """Beamform DDM snapshots with a Tx-major steering matrix (as hwconfig builds it).

    ``snapshots`` (n_range, n_cand, n_tx, n_r) complex64 from ``ddm_decode``; ``steering``
    (n_angle, n_tx * n_r) complex64, column v = t * n_r + r, row conj(a(theta)). Returns y
    (n_range, n_cand, n_angle) complex64 with
    ``y[i, c, a] = sum_{t, r} steering[a, t*n_r + r] * snapshots[i, c, t, r]``.
    """
    return beamform_t(snapshots, np.ascontiguousarray(steering.T))


@dataclass(frozen=True)
class SharedRows:
    """Virtual channels whose steering rows are equal (one azimuth position), for summing first.

    ``first`` (U,): one channel of each of the U distinct rows of S^T, in order of appearance;
    ``levels``: for the 2nd, 3rd, ... channel of every row that has one, (channels, their
    row's index in ``first``). A TI cascade's 12 x 16 channels sit at 86 positions.
    """

    first: IntArray
    levels: tuple[tuple[IntArray, IntArray], ...]


def shared_rows(steering_t: Complex64Array) -> SharedRows:
    """The channels of S^T (D, A) that share a row, compared exactly (a calibrated matrix,
    whose rows all differ, gives U = D and no levels)."""
    index: dict[bytes, int] = {}
    member: list[tuple[int, int, int]] = []  # (level, channel, row)
    count: list[int] = []
    for v, row in enumerate(np.ascontiguousarray(steering_t)):
        k = index.setdefault(row.tobytes(), len(index))
        if k == len(count):
            count.append(0)
        member.append((count[k], v, k))
        count[k] += 1
    first = np.array([v for lvl, v, _ in member if lvl == 0], dtype=np.int64)
    levels = tuple(
        (
            np.array([v for lvl, v, _ in member if lvl == j], dtype=np.int64),
            np.array([k for lvl, _, k in member if lvl == j], dtype=np.int64),
        )
        for j in range(1, max(count, default=1))
    )
    return SharedRows(first=first, levels=levels)


# Summing shared channels first pays when it cuts the GEMM's K by at least this much: the sums
# are fancy-indexed column copies of every channel. Radial, bench/dsp.py's Rx spreads, paired
# in one process (load ~6): 16 Rx (86 of 192 rows) 17.7 vs 20.8 ms, 12 Rx (76 of 144) 14.9 vs
# 17.1, 9 Rx (66 of 108) 17.3 vs 18.6, 7 Rx (62 of 84) 8.7 vs 8.3, 5 Rx (40 of 60) 10.3 vs 7.1.
_SHARED_MIN_SAVING = 0.45


def beamform_t(snapshots: Complex64Array, steering_t: Complex64Array) -> Complex64Array:
    """``beamform`` with S^T (n_tx * n_r, n_angle) given: one cgemm, (n_range, n_cand, A).

    Channels at one azimuth position have equal steering rows: their snapshots are summed
    first (``shared_rows``), so the cgemm runs over the U distinct rows instead of all D;
    the same sum of the same products, in another order.
    """
    n_range, n_cand, n_tx, n_r = snapshots.shape
    if steering_t.shape[0] != n_r * n_tx:
        raise ConfigError(
            f"steering has {steering_t.shape[0]} columns, snapshots give "
            f"{n_tx}*{n_r}={n_r * n_tx} virtual channels"
        )
    x = snapshots.reshape(n_range * n_cand, n_tx * n_r)  # contiguous from the gather
    shared = shared_rows(steering_t)
    if len(shared.first) <= (1.0 - _SHARED_MIN_SAVING) * x.shape[1]:
        xs = x[:, shared.first]  # (M, U) the first channel of each position
        for cols, rows in shared.levels:
            xs[:, rows] += x[:, cols]  # rows are distinct within a level
        y: Complex64Array = np.matmul(xs, steering_t[shared.first])  # (M, A), K = U
    else:
        y = np.matmul(x, steering_t)  # (M, A) via BLAS cgemm
    return y.reshape(n_range, n_cand, -1)


def mean_magnitude(y: Complex64Array) -> Float32Array:
    """RA magnitude, mean |y| over candidates: (n_range, n_cand, A) -> (A, n_range)."""
    out: Float32Array = np.abs(y).mean(axis=1, dtype=np.float32).T  # middle-axis mean: fast
    return out
