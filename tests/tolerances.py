"""Tolerances from error bounds: what two float32 implementations of one computation may differ by.

Every comparison between two implementations (numpy, torch, ONNX Runtime) states its bound here,
derived from the computation, so that it holds whatever kernels a CPU picks (AVX2, AVX-512,
FMA or not, any summation order): float32 unit round-off ``u = 2**-24`` times the accumulation
length times the data's magnitude, propagated stage by stage from a float64 reference. The
bounds are first-order worst cases (Higham, *Accuracy and Stability of Numerical Algorithms*,
ch. 3: an inner product of length n computed in any order is within ``gamma_n * |a|^T |b|``,
``gamma_n = n u / (1 - n u)``); docs/tolerances.md lists each one and why.

``assert_within`` checks a comparison against its bound and also that the bound is not vacuous:
the same comparison with one value moved just past its bound must fail, and the bound must be
small against the data's scale.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from deeperradar.hwconfig.ddm_code import check_decodable, empty_slots
from deeperradar.hwconfig.geometry import steering_matrix, validate_rx
from deeperradar.hwconfig.profile import Profile
from deeperradar.runtime.dsp import chain_constants, fft_window, window_name
from deeperradar.runtime.dsp.ra_map import log_affine

F64 = npt.NDArray[np.float64]

U32 = 2.0**-24  # float32 unit round-off (round to nearest)
# A complex product c z computed in real arithmetic rounds Re and Im each within
# gamma * (|Re c||Re z| + |Im c||Im z|) <= gamma |c| |z| (Cauchy-Schwarz): in true moduli, a
# complex stage costs sqrt(2) x the real bound of an accumulation twice as long (Re and Im
# terms). DFT entries, twiddles and steering entries all have modulus 1.
COMPLEX_GROWTH = np.sqrt(2.0)
# rounding of the constants themselves (window, stage matrix, twiddle, steering entry) and of
# the product with them: two more roundings per term
CONSTANT_OPS = 2


def dft_levels(n: int) -> tuple[int, ...]:
    """The contraction lengths along one path of the longest DFT form the implementations use:
    the exported graph's Cooley-Tukey pair (``runtime.dsp.factored.split``); an FFT's path
    (log2 n levels of 2) is shorter."""
    from deeperradar.runtime.dsp.factored import split

    na, nb = split(n)
    return (na, nb) if nb > 1 else (n,)


def dft_rel(levels: tuple[int, ...]) -> float:
    """Relative componentwise bound of one complex DFT computed in float32 as the listed
    contraction levels (first order: the levels' bounds add)."""
    return COMPLEX_GROWTH * sum(gamma(2 * n + CONSTANT_OPS) for n in levels)


def gamma(n: int) -> float:
    """``gamma_n = n u / (1 - n u)``: the relative bound of n float32 roundings in a row."""
    nu = n * U32
    if nu >= 1.0:
        raise ValueError(f"accumulation length {n} is too long for a float32 bound")
    return nu / (1.0 - nu)


@dataclass(frozen=True)
class Bound:
    """An elementwise bound on ``|a - b|`` with the reason it holds."""

    value: F64
    why: str


def assert_within(
    actual: npt.ArrayLike,
    expected: npt.ArrayLike,
    bound: Bound,
    what: str,
    scale: float,
    tight_where: npt.ArrayLike | None = None,
    max_median_fraction: float = 2e-3,
) -> float:
    """Assert ``|actual - expected| <= bound`` elementwise; return the largest ``|diff| / bound``.

    Also proves the bound is not vacuous: its median over ``tight_where`` (all values when
    None; e.g. ``RaReference.content``, the cells that carry the targets) is at most
    ``max_median_fraction`` of ``scale`` (the data's range, 1 for a map in [0, 1]), and the same
    comparison with its worst value moved 1 % past its bound fails.
    """
    a = np.asarray(actual, dtype=np.float64)
    e = np.asarray(expected, dtype=np.float64)
    if a.shape != e.shape:
        raise AssertionError(f"{what}: shape {a.shape} against {e.shape}")
    b = np.broadcast_to(np.asarray(bound.value, dtype=np.float64), e.shape)
    tight = np.ones(e.shape, bool) if tight_where is None else np.broadcast_to(tight_where, e.shape)
    if not np.isfinite(b).all() or not tight.any():
        raise AssertionError(f"{what}: the bound is not finite or has no cells to be tight on")
    median = float(np.median(b[tight]))
    if median > max_median_fraction * scale:
        raise AssertionError(
            f"{what}: the bound is vacuous (median {median:.3g} where it must be tight, "
            f"against a data scale of {scale:.3g})"
        )
    diff = np.abs(a - e)
    ratio = np.where(b > 0, diff / np.where(b > 0, b, 1.0), np.where(diff > 0, np.inf, 0.0))
    worst = np.unravel_index(int(np.argmax(ratio)), e.shape)
    if ratio[worst] > 1.0:
        raise AssertionError(
            f"{what}: {int((ratio > 1.0).sum())} of {e.size} values exceed the bound "
            f"({bound.why}); worst at {tuple(int(i) for i in worst)}: |diff| {diff[worst]:.3g} "
            f"> bound {b[worst]:.3g}"
        )
    # the same check with the worst value moved just past its bound must fail: it is live
    moved = abs(e[worst] + np.copysign(1.01 * b[worst] + 1e-300, a[worst] - e[worst]) - e[worst])
    if not moved > b[worst]:
        raise AssertionError(f"{what}: a value moved past its bound still passes")
    return float(ratio[worst])


# ---------------------------------------------------------------- the RA front-end chain


@dataclass(frozen=True)
class RaReference:
    """The RA map in float64 with the interval any float32 implementation of the chain lies in.

    ``ra`` (A, n_range) is the exact linear map. Any float32 implementation (numpy
    ``range_azimuth``, the torch twin, the ONNX graph) lies in ``[lo - delta, hi + delta]``:
    ``delta`` bounds its round-off, and ``lo``/``hi`` span the maps of every gap-test choice that
    round-off could make (where the test's margin is below its bound, two slots are admissible
    and each implementation may take either; elsewhere ``lo = hi = ra``). ``undecided`` counts
    those (reduced bin, range bin) choices.
    """

    ra: F64
    lo: F64
    hi: F64
    delta: F64
    undecided: int
    profile: Profile

    def linear_pair(self) -> Bound:
        """Two float32 implementations of the linear map."""
        return Bound(
            self.hi - self.lo + 2.0 * self.delta,
            "gap-test choices within round-off + 2 x the float32 RA-chain bound",
        )

    def _log(self, v: F64, floor_db: float) -> F64:
        tiny, a, b = log_affine(self.profile, floor_db)
        out: F64 = np.clip(a * np.log(np.maximum(v, tiny)) + b, 0.0, 1.0)
        return out

    def _log_rounding(self, floor_db: float) -> F64:
        tiny, a, b = log_affine(self.profile, floor_db)
        # float32 Log (a few ulp), the Mul and the Add, each a relative u of its value
        lnv = np.abs(np.log(np.maximum(self.hi + self.delta, tiny)))
        return 4.0 * U32 * (a * lnv + abs(b) + 1.0)

    def log_pair(self, floor_db: float) -> Bound:
        """Two float32 implementations of ``log_compress(ra)``: the image of
        ``[lo - delta, hi + delta]`` under the (monotone) compression, plus each one's rounding
        of the Log, Mul and Add."""
        lo = self._log(np.maximum(self.lo - self.delta, 0.0), floor_db)
        hi = self._log(self.hi + self.delta, floor_db)
        return Bound(
            hi - lo + 2.0 * self._log_rounding(floor_db),
            "image of the RA-chain interval under log_compress + 2 x its float32 rounding",
        )

    def log_exact(self, floor_db: float) -> F64:
        """The exact log-compressed map (A, n_range)."""
        return self._log(self.ra, floor_db)

    def content(self, floor_db: float, below_peak_db: float = 30.0) -> npt.NDArray[np.bool_]:
        """Cells within ``below_peak_db`` of the map's peak: where the targets are, and where a
        bound must be tight to mean anything."""
        out: npt.NDArray[np.bool_] = self.ra >= self.ra.max() * 10.0 ** (-below_peak_db / 20.0)
        return out


def rd_reference(p: Profile, x: npt.NDArray[np.complex128], rx: tuple[int, ...]) -> tuple[F64, F64]:
    """Exact RD cube (C, n_range, R) of complex ADC (C, N, R) and the bound (n_range, R) of any
    float32 implementation's |RD32 - RD| at each bin."""
    n_c, n_s, _ = x.shape
    win = window_name(p, None)
    w_r = fft_window(win, n_s).astype(np.float64)
    w_d = fft_window(win, n_c).astype(np.float64)
    xc = x - x.mean(axis=1, keepdims=True)
    rd = np.fft.fft(np.fft.fft(xc * (w_d[:, None, None] * w_r[None, :, None]), axis=1), axis=0)
    # |x - mean| <= |x| + |mean| + the mean's own rounding (gamma_N mean |x|)
    abs_x = np.abs(x)
    abs_in = abs_x + np.abs(x.mean(axis=1, keepdims=True))
    abs_in += gamma(n_s + CONSTANT_OPS) * abs_x.mean(axis=1, keepdims=True)
    chain = np.einsum("c,n,cnr->r", w_d, w_r, abs_in)  # (R,): |F_C| |F_N| |x| (unit entries)
    # main path: Cooley-Tukey pairs; the range bins DC removal changes: dense products
    rel = np.full(n_s, dft_rel(dft_levels(n_s)) + dft_rel(dft_levels(n_c)))
    rel[chain_constants(p, rx, win).dc_bins] = dft_rel((n_s,)) + dft_rel((n_c,))
    return rd, rel[:, None] * chain[None, :]


def ra_reference(
    profile: Profile,
    adc: npt.ArrayLike,
    rx: tuple[int, ...] | None = None,
    tx: tuple[int, ...] | None = None,
    weights: npt.ArrayLike | None = None,
    method: str = "gap",
) -> RaReference:
    """The float64 RA chain (DESIGN 3.3) of complex ADC (C, N, len(rx)) with its float32 bound.

    ``tx``: the Tx that transmitted (all when None); ``weights``: soft Rx mask values of the
    listed Rx (1 when None). Accumulation lengths are those
    of the longest form any implementation uses (the graph's factored DFTs, its dense DC side
    path, a GEMM over the kept virtual channels).
    """
    p = profile
    rx_idx = tuple(int(r) for r in validate_rx(p, None if rx is None else list(rx)))
    tx_idx = tuple(range(p.n_tx)) if tx is None else tuple(check_decodable(p, tx))
    x = np.asarray(adc).astype(np.complex128)  # (C, N, R)
    if x.shape != (p.n_chirp, p.n_sample, len(rx_idx)):
        raise ValueError(f"adc must be (n_chirp, n_sample, n_r), got {x.shape}")
    m = np.ones(len(rx_idx)) if weights is None else np.asarray(weights, dtype=np.float64)
    rd, d_rd = rd_reference(p, x, rx_idx)  # (C, n_range, R), (n_range, R)
    n_c, n_range, _ = rd.shape
    w_slot, n_slots = p.slot_width, p.n_slots

    # every candidate Tx0 bin k, beamformed: y (n_range, C, A) and its bound (n_range, C)
    offs = np.asarray(p.tx_offsets)[list(tx_idx)]
    s = steering_matrix(p, rx=list(rx_idx), tx=list(tx_idx)).astype(np.complex128)  # (A, T*R)
    dop = (np.arange(n_c)[:, None] + offs[None, :]) % n_c  # (C, T)
    xv = rd[dop, :, :].transpose(2, 0, 1, 3) * m  # (n_range, C, T, R), masked
    y = (xv.reshape(n_range * n_c, -1) @ s.T).reshape(n_range, n_c, -1)
    abs_xv = np.abs(xv).reshape(n_range, n_c, -1)
    d_xv = np.broadcast_to((d_rd * m)[:, None, None, :], xv.shape).reshape(abs_xv.shape)
    rel_bf = COMPLEX_GROWTH * gamma(2 * abs_xv.shape[-1] + CONSTANT_OPS + 1)  # +1: the mask
    d_y = (d_xv + rel_bf * (abs_xv + d_xv)).sum(axis=-1)  # (n_range, C): |S| entries are 1
    mag = np.abs(y)  # (n_range, C, A)
    d_mag = d_y[:, :, None] + 2.0 * U32 * mag  # the modulus and its root round too

    if method == "full":
        k = n_c
        pick = lo_mag = hi_mag = mag
        undecided = 0
    elif method == "gap":
        gap_slots = empty_slots(p, tx_idx)
        amp = np.abs(rd)  # (C, n_range, R)
        power = np.einsum("cir,r->ci", amp**2, m**2)
        d_power = np.einsum("cir,r->ci", 2.0 * amp * d_rd + d_rd**2, m**2)
        d_power += gamma(2 * len(rx_idx) + CONSTANT_OPS) * power
        p3, d3 = power.reshape(n_slots, w_slot, -1), d_power.reshape(n_slots, w_slot, -1)
        gap = sum(np.roll(p3, -e, axis=0) for e in gap_slots)  # (S, W, n_range)
        d_gap = sum(np.roll(d3, -e, axis=0) for e in gap_slots) + gamma(len(gap_slots)) * gap
        best = np.argmin(gap, axis=0)  # (W, n_range): the exact choice
        top = np.take_along_axis(gap + d_gap, best[None], axis=0)
        admissible = gap - d_gap <= top  # (S, W, n_range): a choice round-off could make
        undecided = int((admissible.sum(axis=0) > 1).sum())
        adm = admissible.transpose(2, 0, 1).reshape(n_range, n_c)  # bin k = s * W + q
        chosen = np.zeros((n_slots, w_slot, n_range), bool)
        np.put_along_axis(chosen, best[None], True, axis=0)
        sel = chosen.transpose(2, 0, 1).reshape(n_range, n_c)
        # per reduced bin q: the smallest / largest |y| over the admissible slots
        m4 = mag.reshape(n_range, n_slots, w_slot, -1)
        a4 = adm.reshape(n_range, n_slots, w_slot, 1)
        lo_mag = np.where(a4, m4, np.inf).min(axis=1)  # (n_range, W, A)
        hi_mag = np.where(a4, m4, -np.inf).max(axis=1)
        d_mag = np.where(a4, d_mag.reshape(m4.shape), 0.0).max(axis=1)
        pick = np.where(sel.reshape(n_range, n_slots, w_slot, 1), m4, 0.0).sum(axis=1)
        k = w_slot
    else:
        raise ValueError(f"method must be gap or full, got {method!r}")

    # mean over candidates and the D / sum(m) normalisation
    norm = p.n_virtual / (len(tx_idx) * float(m.sum()))
    ra = norm * pick.mean(axis=1).T  # (A, n_range)
    lo = norm * lo_mag.mean(axis=1).T
    hi = norm * hi_mag.mean(axis=1).T
    d_ra = norm * d_mag.mean(axis=1).T + gamma(k + CONSTANT_OPS) * hi
    return RaReference(ra=ra, lo=lo, hi=hi, delta=d_ra, undecided=undecided, profile=p)
