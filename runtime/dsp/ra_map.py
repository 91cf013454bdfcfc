"""ADC frame -> normalised range-azimuth (RA) map: the numpy reference chain (DESIGN 3.3).

Chain, for the complex ADC ``(n_chirp, n_sample, n_r)`` of the selected Rx, which stays in
that axis order throughout (docs/frontend.md: the RD cube is (Doppler, range, Rx)):

1. both windows (sum-normalised, the profile's kind) in one product;
2. range FFT over samples, in place; DC removal (each (Rx, chirp)'s mean over samples) as
   the exact correction it is in the spectrum: only the range bins where the window's spectrum
   is non-zero change (0, 1 and N-1 for Hann);
3. Doppler FFT over chirps, in place -> RD cube (n_chirp, n_range, n_r);
4. DDM decoding: Tx0 candidates by the gap test (``method="gap"``, default; slot_width
   candidates per range bin) or every Doppler bin (``method="full"``, the RADIal
   reference), then the virtual-channel gather of whole Rx rows (see ``ddm``);
5. beamforming ``y = S (m ⊙ x)`` with the (sub)steering matrix of the selected Rx, one
   complex64 matmul;
   With a Tx subset (``tx``), only those Tx transmitted: their offsets are gathered and
   every slot they leave free joins the gap the test uses (``hwconfig.ddm_code``).
6. ``RA[theta, range] = (D / sum(m ⊙ 1)) * mean_c |y|`` over the method's candidates c,
   with D = n_tx * n_rx (the full array) and m the virtual mask, m[t * n_rx + r] = m_t * m_r.

Normalisation: a subset of n_T transmitters and n_R receivers is a 0/1 mask with
sum(m ⊙ 1) = n_T * n_R, so its map is scaled by D / (n_T * n_R); masking the full array
with that 0/1 mask gives the same map (to float32 rounding), and a point target's peak
stays on one scale for every n_T, n_R (coherent gain restored; the noise floor rises as
sqrt(D / (n_T * n_R))). The mean runs over the candidates the method beamforms
(slot_width for ``gap``, n_chirp for ``full``), so the two methods' maps are not on one
scale: for a lone point target with 16 Rx the ``full`` peak is about 2.5x lower than
``gap``'s (it averages over n_slots times more candidates, but the Tx-mixing ones add part
of the target's energy back, as smear).
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import replace

import numpy as np
import numpy.typing as npt

from deeperradar.hwconfig.ddm_code import as_decodable
from deeperradar.hwconfig.errors import ConfigError, FrameError
from deeperradar.hwconfig.geometry import TxList, validate_rx
from deeperradar.hwconfig.profile import Profile

from .beamform import (
    ChainConstants,
    beamform_t,
    chain_constants,
    mean_magnitude,
    with_steering,
)
from .ddm import ddm_decode, doppler_power, full_tx0_bins, gap_tx0_bins
from .spectra import fft_inplace, window_name

Complex64Array = npt.NDArray[np.complex64]
Float32Array = npt.NDArray[np.float32]
RxList = Sequence[int] | npt.NDArray[np.integer] | None

METHODS = ("gap", "full")
# Candidate rows per beamforming call in the "full" method: bounds the gathered operand
# to ~n_tx*n_rx*8192*8 B (12.6 MB at 16 Rx) while keeping the matmul large.
_FULL_ROWS_PER_BLOCK = 8192


def _check_adc(adc: object, profile: Profile, n_r: int) -> Complex64Array:
    if not isinstance(adc, np.ndarray):
        raise FrameError(f"ADC must be a numpy array, got {type(adc).__name__}")
    expected = (profile.n_chirp, profile.n_sample, n_r)
    if adc.shape != expected:
        raise FrameError(
            f"ADC for profile {profile.name!r} with {n_r} Rx must have shape "
            f"(n_chirp, n_sample, n_r)={expected}, got {adc.shape}"
        )
    if adc.dtype != np.complex64:
        raise FrameError(
            f"ADC must be complex64 (hwconfig.adc.to_complex converts int16 I/Q), got {adc.dtype}"
        )
    return adc


def _check_options(profile: Profile, method: str, window: str | None) -> str:
    if method not in METHODS:
        raise ConfigError(f"method must be one of {METHODS}, got {method!r}")
    return window_name(profile, window)


def range_doppler(
    adc: Complex64Array, profile: Profile, rx: RxList = None, window: str | None = None
) -> Complex64Array:
    """Range-Doppler cube of the listed Rx, complex64 (n_chirp, n_range, n_r).

    ``adc`` is complex64 (n_chirp, n_sample, n_r), validated as in ``range_azimuth``.

    Steps 1-3 of the chain; Doppler bins unshifted (bin k = k / n_chirp cycles per chirp),
    so Tx t of a target with Doppler bin f_D sits at (f_D + o_t) mod n_chirp.
    """
    rx_idx = validate_rx(profile, rx)
    win = _check_options(profile, "gap", window)
    _check_adc(adc, profile, len(rx_idx))
    consts = chain_constants(profile, tuple(rx_idx), win)
    return _range_doppler(adc, consts, None)


def _range_doppler(
    adc: Complex64Array, consts: ChainConstants, times: dict[str, float] | None
) -> Complex64Array:
    t0 = time.perf_counter()
    cube = np.multiply(adc, consts.window_2d, dtype=np.complex64)  # (C, N, R) windowed
    fft_inplace(cube, axis=1)  # range bins
    # DC removal, exact: sum_n w_d w_r (x - m) = (the windowed FFT) - w_d m * W_r(k)
    mean = np.einsum("cnr->cr", adc) * np.float32(1.0 / adc.shape[1])  # (C, R)
    dc = (consts.doppler_window[:, None] * mean)[:, None, :]  # (C, 1, R)
    cube[:, consts.dc_bins, :] -= dc * consts.dc_spectrum[None, :, None]
    t1 = time.perf_counter()
    fft_inplace(cube, axis=0)  # Doppler bins: (C, n_range, R)
    if times is not None:
        times["range_fft"] = t1 - t0
        times["doppler_fft"] = time.perf_counter() - t1
    return cube


def _ra_core(
    adc: Complex64Array,
    profile: Profile,
    consts: ChainConstants,
    weights: Float32Array | None,
    method: str,
    times: dict[str, float] | None,
    tx_weights: Float32Array | None = None,
) -> Float32Array:
    rd = _range_doppler(adc, consts, times)  # (C, n_range, R)
    s_t = consts.steering_t  # (T*R, A), row t*R + r
    n_chirp, n_range, n_r = rd.shape
    n_t = len(consts.tx)
    if weights is not None or tx_weights is not None:
        # m ⊙ x folded into the steering: the smallest operand of the largest product
        w_r = np.ones(n_r, np.float32) if weights is None else weights
        w_t = np.ones(n_t, np.float32) if tx_weights is None else tx_weights
        s_t = s_t * np.outer(w_t, w_r).reshape(-1)[:, None].astype(np.complex64)
    sum_r = float(n_r if weights is None else weights.sum())
    sum_t = float(n_t if tx_weights is None else tx_weights.sum())
    norm = np.float32(profile.n_virtual / (sum_t * sum_r))  # D / sum(m ⊙ 1)
    t_ddm = t_bf = 0.0
    if method == "gap":
        t0 = time.perf_counter()
        power = doppler_power(rd, weights)
        bins = gap_tx0_bins(power, profile, consts.empty_slots)  # (n_range, W)
        x = ddm_decode(rd, consts.tx_offsets, bins)  # (n_range, W, T, R)
        t1 = time.perf_counter()
        ra = mean_magnitude(beamform_t(x, s_t))  # (A, n_range)
        t_ddm, t_bf = t1 - t0, time.perf_counter() - t1
    else:
        ra = np.empty((s_t.shape[1], n_range), dtype=np.float32)
        block = max(1, _FULL_ROWS_PER_BLOCK // n_chirp)
        for i0 in range(0, n_range, block):
            i1 = min(n_range, i0 + block)
            t0 = time.perf_counter()
            x = ddm_decode(rd, consts.tx_offsets, full_tx0_bins(i1 - i0, n_chirp), i0)
            t1 = time.perf_counter()
            ra[:, i0:i1] = mean_magnitude(beamform_t(x, s_t))
            t_ddm += t1 - t0
            t_bf += time.perf_counter() - t1
    ra *= norm
    if times is not None:
        times["ddm_decode"] = t_ddm
        times["beamform"] = t_bf
    return ra


def range_azimuth(
    adc: Complex64Array,
    profile: Profile,
    rx: RxList = None,
    method: str = "gap",
    window: str | None = None,
    stage_times: dict[str, float] | None = None,
    steering: npt.ArrayLike | None = None,
    tx: TxList = None,
) -> Float32Array:
    """Normalised RA map of one frame from the ADC of the listed Rx, float32 (n_angle, n_range).

    ``adc``: complex64 (n_chirp, n_sample, len(rx)) of the Rx ``rx`` (ascending profile
    indices; all n_rx when None), as the radar streams them. ``method``: ``"gap"``
    (default) or ``"full"`` (see ``ddm``). ``window``: overrides the profile's window
    kind for both FFTs. Rows follow ``profile.angles``, columns ``profile.range_bins``.
    Scale: see the module docstring (linear magnitude, ADC counts). When
    ``stage_times`` is a dict it is filled with seconds per stage (range_fft,
    doppler_fft, ddm_decode, beamform) for benchmarks. ``steering``: a Tx-major steering
    matrix (n_angle, len(tx) * len(rx)) to beamform with instead of the ideal geometry's, e.g.
    ``hwconfig.array_errors.calibrated_steering_matrix`` for a radar with known errors.
    ``tx``: the Tx that transmitted (ascending; all when None) -- the radar ran with
    ``TX_EN_MASK`` set to them, so their slots carry signal and every other slot is part of
    the gap the decoder tests; a set whose slot pattern repeats is refused
    (``hwconfig.ddm_code.check_decodable``; a ``DecodableTx`` is used as checked).
    Raises ConfigError for bad ``rx``/``tx``/``method``/``window`` and FrameError for an
    ADC of the wrong type, shape or dtype.
    """
    rx_idx = validate_rx(profile, rx)
    tx_idx = None if tx is None else as_decodable(profile, tx).tx
    win = _check_options(profile, method, window)
    _check_adc(adc, profile, len(rx_idx))
    consts = chain_constants(profile, tuple(rx_idx), win, tx_idx)
    if steering is not None:
        consts = with_steering(consts, profile, steering)
    return _ra_core(adc, profile, consts, None, method, stage_times)


def range_azimuth_masked(
    adc: Complex64Array,
    profile: Profile,
    mask: Sequence[float] | npt.NDArray[np.floating],
    method: str = "gap",
    window: str | None = None,
    tx_mask: Sequence[float] | npt.NDArray[np.floating] | None = None,
) -> Float32Array:
    """RA map of the full array under a soft Rx mask m in [0, 1]^n_rx, float32 (n_angle, n_range).

    ``adc``: complex64 (n_chirp, n_sample, n_rx), all Rx, with all Tx transmitting (the
    training data). Computes ``(D / sum(m ⊙ 1)) * mean_c |S (m ⊙ x)|`` with the virtual
    mask ``m[t * n_rx + r] = tx_mask[t] * mask[r]`` (``tx_mask`` all 1 when None); the gap
    test weighs each Rx's power by m_r^2 and tests the profile's empty slots, because every Tx
    transmitted. Rx and Tx with weight 0 are skipped entirely, so a 0/1 Rx mask equals
    ``range_azimuth(adc[..., rx], profile, rx)`` for the Rx it keeps; a 0/1 Tx mask is what
    the training twin computes for the Tx it keeps (the deployed radar, which transmits only
    those, is ``range_azimuth(..., tx=kept)``: the same map where the gap test chooses alike).
    """
    m = _unit_weights(mask, profile.n_rx, "mask")
    active = [int(r) for r in np.flatnonzero(m > 0)]
    if not active:
        raise ConfigError("mask is all zero: at least one receiver must be kept")
    mt = np.ones(profile.n_tx)
    if tx_mask is not None:
        mt = _unit_weights(tx_mask, profile.n_tx, "tx_mask")
    tx_active = tuple(int(t) for t in np.flatnonzero(mt > 0))
    if not tx_active:
        raise ConfigError("tx_mask is all zero: at least one transmitter must be kept")
    win = _check_options(profile, method, window)
    _check_adc(adc, profile, profile.n_rx)
    # every Tx transmitted: the gap is the profile's, whatever the weights keep
    consts = replace(
        chain_constants(profile, tuple(active), win, tx_active), empty_slots=profile.empty_slots
    )
    weights = m[active].astype(np.float32)
    tx_w = None if tx_mask is None else mt[list(tx_active)].astype(np.float32)
    return _ra_core(adc[:, :, active], profile, consts, weights, method, None, tx_w)


def _unit_weights(values: object, n: int, name: str) -> npt.NDArray[np.float64]:
    w = np.asarray(values, dtype=np.float64)
    if w.shape != (n,):
        raise ConfigError(f"{name} must have shape ({n},), got {w.shape}")
    if not np.all(np.isfinite(w)) or np.any(w < 0) or np.any(w > 1):
        raise ConfigError(f"{name} values must lie in [0, 1], got {w.tolist()}")
    return w


def ceiling_db(profile: Profile) -> float:
    """Top of the RA map's dB window: a full-scale tone beamformed on all virtual channels.

    The one home of that number: ``log_compress``, the exported graph (``log_affine``) and the
    torch twin all take it from here.
    """
    return 20.0 * float(np.log10(float(profile.full_scale) * profile.n_virtual))


def _check_floor(profile: Profile, floor_db: float) -> float:
    ceil_db = ceiling_db(profile)
    if not floor_db < ceil_db:
        raise ConfigError(f"floor_db must be below {ceil_db:.1f} dB, got {floor_db}")
    return ceil_db


def log_affine(profile: Profile, floor_db: float) -> tuple[float, float, float]:
    """``log_compress`` as ``clip(a * ln(max(ra, tiny)) + b, 0, 1)``: returns (tiny, a, b).

    Same fixed dB window as ``log_compress``, written with a natural log so a graph needs one
    Log, one Mul and one Add.
    """
    span = _check_floor(profile, floor_db) - floor_db
    a = 20.0 / (float(np.log(10.0)) * span)
    return float(10.0 ** (floor_db / 20.0)), a, -floor_db / span


def log_compress(ra: Float32Array, profile: Profile, floor_db: float = -40.0) -> Float32Array:
    """Map an RA map to [0, 1] on a fixed dB scale (for the network), float32, same shape.

    ``db = 20 log10(ra)`` in dB re one ADC count (a tone of amplitude 1 count on an exact
    bin has RD magnitude 1 after the sum-normalised windows). The output is
    ``(db - floor_db) / (ceil_db - floor_db)`` clipped to [0, 1] with
    ``ceil_db = 20 log10(profile.full_scale * profile.n_virtual)``, the beamformed
    magnitude of a full-scale tone on all virtual channels. Uses no statistic of the
    frame, so maps of different frames and n_R stay comparable.
    """
    ceil_db = _check_floor(profile, floor_db)
    tiny = np.float32(10.0 ** (floor_db / 20.0))
    db = 20.0 * np.log10(np.maximum(ra, tiny, dtype=np.float32))
    out: Float32Array = np.clip((db - floor_db) / (ceil_db - floor_db), 0.0, 1.0).astype(np.float32)
    return out
