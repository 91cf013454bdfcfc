"""DDM decoding: which Doppler bin is Tx0, and the virtual-channel snapshots it implies.

Under Doppler-division MIMO all Tx transmit at once and Tx t is shifted by o_t Doppler
bins, so a target with Doppler bin f_D shows up for Tx t at (f_D + o_t) mod n_chirp
(DESIGN 3.2). A *Tx0 candidate* k picks, for every Tx, the bin (k + o_t) mod n_chirp;
the snapshot it yields is the virtual-channel vector the beamformer sees.

Two candidate sets:

* ``full_tx0_bins`` -- the RADIal reference: every Doppler bin is a candidate. Most of
  them put one Tx's energy under another Tx's index, which smears the map, and the
  beamformer runs n_chirp times per range bin.
* ``gap_tx0_bins`` (default) -- for each range bin and reduced Doppler bin
  q = k mod slot_width, keep the one slot s whose *empty* slots (the slots no Tx uses,
  counted from Tx0's slot, e.g. 1..4 for RADIal) hold the least energy at the same q; the
  candidate is k = s * slot_width + q. That leaves n_chirp / n_slots = slot_width
  candidates per range bin.

Slot edges: the choice is made independently for every absolute Doppler bin of Tx0, never
for a "target". A target whose Doppler (with window leakage) spills across a slot edge
occupies, e.g., bins 31 and 32 = (slot 1, q 15) and (slot 2, q 0). Each of those bins is
its own candidate with its own gap test: bin 32's empty slots are 3..6 relative to slot 2,
which hold only noise, so bin 32 is chosen for q = 0 exactly as bin 31 is for q = 15, and
both spill bins are decoded with the right Tx alignment. What the gap method cannot do is
keep two targets in one range bin whose Tx0 bins share q but lie in different slots:
only the one whose empty slots are quieter (usually the weaker one loses) is beamformed;
the other's energy at that q is dropped from the map.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from deeperradar.hwconfig.errors import ConfigError, FrameError
from deeperradar.hwconfig.profile import Profile

Complex64Array = npt.NDArray[np.complex64]
Float32Array = npt.NDArray[np.float32]
IntArray = npt.NDArray[np.int64]


def doppler_power(rd: Complex64Array, weights: Float32Array | None = None) -> Float32Array:
    """Rx-summed power ``sum_r w_r^2 |rd[..., r]|^2`` for the gap test, (n_doppler, n_range).

    ``rd`` is the RD cube (n_doppler, n_range, n_r) complex64; ``weights`` (n_r,) are the
    mask values of the Rx (all 1 when None), so the gap test sees exactly the masked signal
    that is beamformed.
    """
    n_d, n_range, n_r = rd.shape
    v = np.ascontiguousarray(rd).view(np.float32).reshape(n_d, n_range, n_r, 2)  # re/im pairs
    if weights is None:
        out: Float32Array = np.einsum("dnri,dnri->dn", v, v)  # one pass, no |x| temporary
    else:
        w2 = weights.astype(np.float32) ** 2
        out = np.einsum("dnri,dnri,r->dn", v, v, w2)
    return out


def full_tx0_bins(n_range: int, n_chirp: int) -> IntArray:
    """Reference candidate set: every Doppler bin is a Tx0 candidate, (n_range, n_chirp)."""
    return np.broadcast_to(np.arange(n_chirp, dtype=np.int64), (n_range, n_chirp))


def gap_tx0_bins(
    power: Float32Array, profile: Profile, empty_slots: tuple[int, ...] | None = None
) -> IntArray:
    """Tx0 Doppler bin per (range bin, reduced bin q) by the empty-slot test, (n_range, W).

    ``power`` is (n_chirp, n_range) from ``doppler_power``; W = profile.slot_width. Entry
    [i, q] is s * W + q for the slot s in 0..n_slots-1 minimising
    ``sum_{e in empty_slots} power[((s + e) mod n_slots) * W + q, i]``, with ``empty_slots``
    the slots no transmitting Tx uses (``hwconfig.ddm_code.empty_slots``; the profile's, for
    all 12 Tx, when None). Ties (e.g. an all-zero range bin) go to the lowest slot.
    """
    empty = profile.empty_slots if empty_slots is None else empty_slots
    if not empty:
        raise ConfigError("the gap test needs at least one empty slot")
    n_chirp, n_range = power.shape
    if n_chirp != profile.n_chirp:
        raise FrameError(f"power must have {profile.n_chirp} Doppler bins, got {n_chirp}")
    n_slots, w = profile.n_slots, profile.slot_width
    p3 = power.reshape(n_slots, w, n_range)  # (slot, q, range)
    gap = np.zeros_like(p3)
    for e in empty:
        # gap[s] += p3[(s + e) % n_slots]: the energy e slots after candidate slot s
        gap += np.roll(p3, -e, axis=0)
    slot = np.argmin(gap, axis=0)  # (W, n_range)
    bins: IntArray = (slot.astype(np.int64) * w + np.arange(w, dtype=np.int64)[:, None]).T
    return np.ascontiguousarray(bins)


def ddm_decode(
    rd: Complex64Array, tx_offsets: IntArray, tx0_bins: IntArray, range_start: int = 0
) -> Complex64Array:
    """Gather the virtual-channel snapshots of the Tx0 candidates.

    ``x[i, c, t, r] = rd[(tx0_bins[i, c] + o_t) mod n_doppler, range_start + i, r]``.

    Shapes: ``rd`` (n_doppler, n_range, n_r) complex64; ``tx_offsets`` (n_tx,) Doppler
    bins; ``tx0_bins`` (n_i, n_cand) Tx0 bins of range bins ``range_start ..
    range_start + n_i - 1`` (``full_tx0_bins`` or ``gap_tx0_bins``; all of them by default).
    Returns (n_range, n_cand, n_tx, n_r) complex64: virtual channel v = t * n_r + r
    (hwconfig's Tx-major order) is ``x[..., t, r]``. Each (t) picks a whole Rx row, so the
    gather copies contiguous rows and its output is the beamformer's operand as it is.
    """
    n_dop, n_range, n_r = rd.shape
    if tx0_bins.ndim != 2 or not 0 <= range_start <= n_range - tx0_bins.shape[0]:
        raise ConfigError(
            f"tx0_bins must be (n_i, n_cand) for range bins {range_start}.. of {n_range}, "
            f"got {tx0_bins.shape}"
        )
    offs = np.asarray(tx_offsets, dtype=np.int64)
    dop = (tx0_bins[:, :, None] + offs[None, None, :]) % n_dop  # (n_i, n_cand, T)
    rng = np.arange(range_start, range_start + tx0_bins.shape[0], dtype=np.int64)
    rows = dop * n_range + rng[:, None, None]
    out: Complex64Array = np.take(rd.reshape(n_dop * n_range, n_r), rows, axis=0)
    return out
