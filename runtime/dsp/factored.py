"""Constants of the exported front-end graph: factored DFTs, gap matrix, stacked steering.

The graph (``export.frontend_graph``) computes the RA map with real float32 matrix products
only, laid out so that ONNX Runtime never moves a large axis across the cube (see
docs/frontend.md, "The factored DFT"). Every complex linear stage is a real block matrix
acting on a re/im pair ``x`` that sits next to the digit it contracts; each stage writes its
output digit where the input digit was and moves ``x`` one digit inwards, so the next stage
finds ``x`` beside its own digit.

Cooley-Tukey with the slot structure of DDM: the Doppler length ``C = W * S`` is split as
chirp ``c = S * ch + cl`` (``ch`` < W, ``cl`` < S) and bin ``k = q + W * s``, so stage 1 (over
``ch``) yields the reduced bin ``q`` and stage 2 (over ``cl``, with the twiddle
``exp(-2 pi i cl q / C)`` folded in for each ``q``) yields the slot ``s`` -- the two digits the
gap test and the DDM gather index. The range length ``N = Na * Nb`` is split the same way:
sample ``n = Nb * na + nb``, bin ``k = ka + Na * kb``; stage 2 folds ``exp(-2 pi i nb ka / N)``.
The windows of both axes are one elementwise product on the input; DC removal (which only
changes the range bins where the window's spectrum is non-zero) is computed exactly for those
bins by a dense side product (``dc_bins``, ``dc_range``) whose map columns replace the main
path's.

With a Tx subset (``tx``) the radar transmitted only those Tx (``TX_EN_MASK``): the gap
matrix tests every slot they leave free (``hwconfig.ddm_code.empty_slots``), the gather reads
only their slots (offsets still counted from slot 0, the reference "Tx0" slot, whether Tx0
transmits or not), and the steering covers the Tx x Rx subset with the normalisation
D / (n_T * n_R) of ``runtime.dsp.range_azimuth(..., tx=)``, so the graph computes that chain.

Shapes: C chirps, N samples, R active Rx, T enabled Tx, A angles, W slot width, S slots.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
import numpy.typing as npt

from deeperradar.hwconfig.ddm_code import DecodableTx, as_decodable, empty_slots
from deeperradar.hwconfig.errors import ConfigError
from deeperradar.hwconfig.geometry import TxList, steering_matrix, validate_rx
from deeperradar.hwconfig.profile import Profile

from .spectra import fft_window, window_name

Float32Array = npt.NDArray[np.float32]
Float64Array = npt.NDArray[np.float64]
ComplexArray = npt.NDArray[np.complex128]
IntArray = npt.NDArray[np.int64]


def split(n: int) -> tuple[int, int]:
    """(Na, Nb) with Na * Nb = n and Na >= Nb as square as possible; (n, 1) for a prime n."""
    best = (n, 1)
    for nb in range(2, int(np.sqrt(n)) + 1):
        if n % nb == 0:
            best = (n // nb, nb)
    return best


def _dft(n: int) -> ComplexArray:
    k = np.arange(n)
    out: ComplexArray = np.exp(-2j * np.pi * np.outer(k, k) / n)  # (k, n)
    return out


def _pair_block(m: ComplexArray) -> Float64Array:
    """Real form of ``y = m x`` with (digit, re/im) rows in and (digit', re/im) rows out.

    ``m`` is (K, n) complex; the result (2K, 2n) acts on a column ``x[(n, iq)]`` stacked with the
    digit outer and re/im inner, and writes ``y[(k, iq)]`` the same way.
    """
    k_out, n_in = m.shape
    out = np.empty((k_out, 2, n_in, 2), dtype=np.float64)
    out[:, 0, :, 0], out[:, 0, :, 1] = m.real, -m.imag
    out[:, 1, :, 0], out[:, 1, :, 1] = m.imag, m.real
    return out.reshape(2 * k_out, 2 * n_in)


def _iq_first_block(m: ComplexArray) -> Float64Array:
    """As ``_pair_block`` but the input rows are (re/im, digit): x is outer in the input."""
    k_out, n_in = m.shape
    return _pair_block(m).reshape(2 * k_out, n_in, 2).transpose(0, 2, 1).reshape(2 * k_out, -1)


def _stage_pair(n_outer: int, n_inner: int) -> tuple[ComplexArray, ComplexArray]:
    """Stage 1 (K1, n1) and stage 2 per k1 (K1, K2, n2) of an n1 * n2 DFT, twiddle in stage 2."""
    n = n_outer * n_inner
    first = _dft(n_outer)  # (k1, n1)
    k1 = np.arange(n_outer)[:, None, None]
    n2 = np.arange(n_inner)[None, None, :]
    twiddle = np.exp(-2j * np.pi * k1 * n2 / n)  # (k1, 1, n2)
    second = _dft(n_inner)[None] * twiddle  # (k1, k2, n2)
    return first, second


@dataclass(frozen=True)
class GraphConstants:
    """The graph's constant tensors for one (profile, active Rx, window, enabled Tx); float32,
    read-only.

    window (C, 1, N, 2): Doppler x range window on the wire frame (C, R, N, re/im);
    doppler_first (2W, 2W): over (re/im, ch) -> (q, re/im);
    doppler_second (W, 2S, 2S): per q, over (re/im, cl) -> (s, re/im), twiddle folded;
    range_first (2Na, 2Na): over (re/im, na) -> (ka, re/im);
    range_second (Na, 2Nb, 2Nb): per ka, over (re/im, nb) -> (kb, re/im), twiddle folded;
    dc_bins (B,) int64 and dc_range (2N, 2B): the range bins DC removal changes and their exact
    spectrum (DC removal, range window, DFT) from one interleaved (n, re/im) wire line;
    doppler_dense (2C, 2C): window and DFT for the side path, rows (k, re/im) with k in
    (q, s) order, columns (chirp, re/im);
    gap (S, S) 0/1: row s sums the slots no enabled Tx uses, counted from candidate slot s;
    steering (T * 2R, 2A): rows (t, re/im, r) over the enabled Tx, columns (re/im, angle), with
    the normalisation D / (T * R) and the 1/W of the mean over candidates folded in;
    tx_slots (T,) int64: the slot of each enabled Tx.
    """

    rx: tuple[int, ...]
    tx: tuple[int, ...]
    range_split: tuple[int, int]
    window: Float32Array
    doppler_first: Float32Array
    doppler_second: Float32Array
    range_first: Float32Array
    range_second: Float32Array
    dc_bins: IntArray
    dc_range: Float32Array
    doppler_dense: Float32Array
    gap: Float32Array
    steering: Float32Array
    tx_slots: IntArray


def _dc_side(profile: Profile, w_range: Float64Array) -> tuple[IntArray, Float64Array]:
    n = profile.n_sample
    spectrum = np.fft.fft(w_range)  # DC removal subtracts mean * spectrum: non-zero bins only
    # the float32 window's rounding leaves ~1e-8 elsewhere; a real side lobe is far above 1e-5
    bins = np.flatnonzero(np.abs(spectrum) > 1e-5 * np.abs(spectrum).max()).astype(np.int64)
    m = _dft(n)[bins] * w_range[None, :]  # (B, n)
    m = m - m.sum(axis=1, keepdims=True) / n  # @ (I - 1/N): DC removal folded in
    block = _pair_block(m)  # (2B, 2n) rows (bin, iq), columns (n, iq)
    return bins, block.T  # (2n, 2B): a wire line (n, iq) @ it


def stacked_steering(
    profile: Profile, rx: Sequence[int], tx: DecodableTx | TxList = None
) -> Float64Array:
    """Steering of the Tx x Rx subset as a real (T * 2R, 2A) matrix: rows (t, re/im, r).

    Scaled by D / (T * R) (D = profile.n_virtual: one scale for every subset) and by 1 / W
    (the mean over the W candidates becomes the graph's sum)."""
    rx_idx = validate_rx(profile, rx)
    tx_idx = as_decodable(profile, tx).tx
    n_r, n_t, n_a = len(rx_idx), len(tx_idx), profile.n_angle
    s = steering_matrix(profile, rx=rx_idx, tx=tx_idx).astype(np.complex128)  # (A, T*R)
    s = s.reshape(n_a, n_t, n_r) * (profile.n_virtual / (n_t * n_r * profile.slot_width))
    out = np.empty((n_t, 2, n_r, 2, n_a), dtype=np.float64)
    re, im = s.real.transpose(1, 2, 0), s.imag.transpose(1, 2, 0)  # (T, R, A)
    out[:, 0, :, 0], out[:, 1, :, 0] = re, -im  # y_re = Re s x_re - Im s x_im
    out[:, 0, :, 1], out[:, 1, :, 1] = im, re  # y_im = Im s x_re + Re s x_im
    return out.reshape(n_t * 2 * n_r, 2 * n_a)


def gap_matrix(profile: Profile, tx: DecodableTx | TxList = None) -> Float64Array:
    """(S, S) 0/1: row s sums the empty slots ``(s + e) mod S`` of candidate Tx0 slot s.

    ``e`` runs over the slots no enabled Tx uses (``hwconfig.ddm_code.empty_slots``): with
    all Tx the profile's gap, and every disabled Tx adds its slot."""
    s = profile.n_slots
    gap = empty_slots(profile, as_decodable(profile, tx))
    if not gap:
        raise ConfigError("the gap test needs at least one empty slot")
    out = np.zeros((s, s), dtype=np.float64)
    for cand in range(s):
        for e in gap:
            out[cand, (cand + e) % s] += 1.0
    return out


@lru_cache(maxsize=32)
def graph_constants(
    profile: Profile,
    rx: tuple[int, ...],
    window: str | None = None,
    tx: DecodableTx | tuple[int, ...] | None = None,
) -> GraphConstants:
    """Build (LRU-cached, read-only) the constants for the active Rx ``rx`` (ascending) and
    the enabled Tx ``tx`` (ascending; all when None). A Tx set whose slot pattern repeats is
    refused (``hwconfig.ddm_code.check_decodable``): the gap test cannot decode it. A
    ``DecodableTx`` is used as checked."""
    name = window_name(profile, window)
    rx_idx = tuple(validate_rx(profile, rx))
    tx_set = as_decodable(profile, tx)
    tx_idx = tx_set.tx
    w, s, n = profile.slot_width, profile.n_slots, profile.n_sample
    if (np.asarray(profile.tx_offsets) % w).any():
        raise ConfigError(f"profile {profile.name!r}: Tx offsets must be whole slots")
    na, nb = split(n)
    w_r = fft_window(name, n).astype(np.float64)
    w_d = fft_window(name, profile.n_chirp).astype(np.float64)
    d1, d2 = _stage_pair(w, s)
    r1, r2 = _stage_pair(na, nb)
    dc_bins, dc_range = _dc_side(profile, w_r)
    q_order = (np.arange(w)[:, None] + w * np.arange(s)[None, :]).reshape(-1)  # (q, s) -> k
    dense = _dft(profile.n_chirp)[q_order] * w_d[None, :]  # (k in (q, s) order, c)
    arrays: dict[str, Float64Array] = {
        "window": np.repeat((w_d[:, None] * w_r[None, :])[:, None, :, None], 2, axis=3),
        "doppler_first": _iq_first_block(d1),
        "doppler_second": np.stack([_iq_first_block(m) for m in d2]),
        "range_first": _iq_first_block(r1),
        "range_second": np.stack([_iq_first_block(m) for m in r2]),
        "dc_range": dc_range,
        "doppler_dense": _pair_block(dense),
        "gap": gap_matrix(profile, tx_set),
        "steering": stacked_steering(profile, rx_idx, tx_set),
    }
    out: dict[str, Float32Array] = {k: v.astype(np.float32) for k, v in arrays.items()}
    slots: IntArray = np.asarray(profile.tx_slots, dtype=np.int64)[list(tx_idx)].copy()
    for arr in out.values():
        arr.flags.writeable = False
    dc_bins.flags.writeable = False
    slots.flags.writeable = False
    return GraphConstants(
        rx=rx_idx, tx=tx_idx, range_split=(na, nb), dc_bins=dc_bins, tx_slots=slots, **out
    )
