"""Known answers for the exported graph's constants (runtime.dsp.factored), in numpy alone."""

from __future__ import annotations

import numpy as np
import pytest

from deeperradar.hwconfig import load_profile
from deeperradar.hwconfig.errors import ConfigError
from deeperradar.hwconfig.geometry import steering_matrix
from deeperradar.runtime.dsp import log_compress
from deeperradar.runtime.dsp.factored import graph_constants, split
from deeperradar.runtime.dsp.ra_map import log_affine

pytestmark = pytest.mark.numeric  # float32 parity: CI reruns it with the ISA forced down


def _pairs_iq_first(z: np.ndarray) -> np.ndarray:
    """Complex (..., n) -> real (..., 2n) in (re/im, digit) order."""
    return np.concatenate([z.real, z.imag], axis=-1)


def _unpair(y: np.ndarray) -> np.ndarray:
    """Real (..., 2k) in (digit, re/im) order -> complex (..., k)."""
    return y[..., 0::2] + 1j * y[..., 1::2]


def test_split_is_as_square_as_possible() -> None:
    assert split(512) == (32, 16) and split(256) == (16, 16) and split(128) == (16, 8)
    assert split(13) == (13, 1)


@pytest.mark.parametrize("name", ["mini", "radial"])
def test_two_stages_are_the_dft(name: str) -> None:
    """Stage 1, twiddle-folded stage 2, digits in (k1, k2): the DFT of both axes, unwindowed."""
    p = load_profile(name)
    c = graph_constants(p, (0, 3))
    rng = np.random.default_rng(0)
    for n, (n1, n2), first, second in (
        (p.n_chirp, (p.slot_width, p.n_slots), c.doppler_first, c.doppler_second),
        (p.n_sample, c.range_split, c.range_first, c.range_second),
    ):
        x = rng.standard_normal(n) + 1j * rng.standard_normal(n)
        grid = x.reshape(n1, n2)  # [outer digit, inner digit]: index = n2 * i1 + i2
        u = first.astype(np.float64) @ _pairs_iq_first(grid.T).T  # (2K1, n2) rows (k1, iq)
        u = _unpair(u.T).T  # (K1, n2) complex
        y = np.stack([_unpair(second[k] @ _pairs_iq_first(u[k])) for k in range(n1)])  # (K1, K2)
        ref = np.fft.fft(x)  # bin k1 + n1 * k2
        np.testing.assert_allclose(y, ref.reshape(n2, n1).T, atol=1e-4 * np.abs(ref).max())


def test_dc_removal_touches_only_the_windows_spectral_support() -> None:
    p = load_profile("radial")
    n = p.n_sample
    assert graph_constants(p, (1,), "hann").dc_bins.tolist() == [0, 1, n - 1]
    assert graph_constants(p, (1,), "hamming").dc_bins.tolist() == [0, 1, n - 1]
    assert graph_constants(p, (1,), "rect").dc_bins.tolist() == [0]


def test_gap_matrix_sums_the_empty_slots() -> None:
    p = load_profile("mini")
    g = graph_constants(p, (0,)).gap
    assert g.shape == (p.n_slots, p.n_slots)
    for s in range(p.n_slots):
        assert sorted(np.flatnonzero(g[s]).tolist()) == sorted(
            (s + e) % p.n_slots for e in p.empty_slots
        )


@pytest.mark.parametrize("floor_db", [-40.0, 0.0, 25.0])
def test_log_affine_is_log_compress(floor_db: float) -> None:
    p = load_profile("mini")
    ra = np.logspace(-4, 6, 200, dtype=np.float32)[None]
    tiny, a, b = log_affine(p, floor_db)
    ours = np.clip(a * np.log(np.maximum(ra, tiny)) + b, 0.0, 1.0)
    np.testing.assert_allclose(ours, log_compress(ra, p, floor_db), atol=1e-6)


def test_bad_inputs_are_clear_errors() -> None:
    p = load_profile("mini")
    with pytest.raises(ConfigError, match="window"):
        graph_constants(p, (0, 1), "kaiser")
    with pytest.raises(ConfigError, match="ascending"):
        graph_constants(p, (3, 1))
    with pytest.raises(ConfigError, match="floor_db"):
        log_affine(p, 500.0)


@pytest.mark.parametrize("tx", [(2, 6, 9), (0,), (1, 3, 4, 5, 6, 7, 8, 9, 10, 11)])
def test_gap_matrix_of_a_tx_subset_sums_every_slot_it_leaves_free(tx: tuple[int, ...]) -> None:
    p = load_profile("mini")
    c = graph_constants(p, (0, 4), tx=tx)
    used = {p.tx_slots[t] for t in tx}
    free = [s for s in range(p.n_slots) if s not in used]  # slots relative to slot 0
    assert c.tx == tx and c.tx_slots.tolist() == [p.tx_slots[t] for t in tx]
    for s in range(p.n_slots):
        want = sorted((s + e) % p.n_slots for e in free)
        assert sorted(np.flatnonzero(c.gap[s]).tolist()) == want


def test_subset_steering_is_the_geometry_scaled_by_d_over_nt_nr() -> None:
    """Rows (t, re/im, r) of the enabled Tx only, times D / (n_T n_R) / W."""
    p = load_profile("mini")
    rx, tx = (0, 5, 13), (1, 4, 10)
    c = graph_constants(p, rx, tx=tx)
    n_t, n_r, n_a = len(tx), len(rx), p.n_angle
    st = c.steering.astype(np.float64).reshape(n_t, 2, n_r, 2, n_a)
    s = st[:, 0, :, 0] + 1j * st[:, 0, :, 1]  # re rows: (Re s, Im s) over (re, im) columns
    want = steering_matrix(p, rx=list(rx), tx=list(tx)).reshape(n_a, n_t, n_r).transpose(1, 2, 0)
    scale = p.n_virtual / (n_t * n_r * p.slot_width)
    np.testing.assert_allclose(s, want * scale, rtol=1e-6, atol=1e-6 * scale)


def test_a_repeating_tx_set_has_no_graph() -> None:
    with pytest.raises(ConfigError, match="repeats"):
        graph_constants(load_profile("mini"), (0, 1), tx=(0, 4))
