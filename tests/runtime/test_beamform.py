"""The beamformer sums the channels that share an azimuth position before its one cgemm."""

from __future__ import annotations

import numpy as np

from deeperradar.hwconfig import load_profile
from deeperradar.hwconfig.geometry import virtual_positions_m
from deeperradar.runtime.dsp.beamform import beamform_t, chain_constants, shared_rows


def test_the_cascade_has_86_azimuth_positions_and_every_channel_is_kept_once() -> None:
    p = load_profile("radial")
    s_t = chain_constants(p, tuple(range(p.n_rx)), "hann").steering_t  # (192, A)
    shared = shared_rows(s_t)
    positions = virtual_positions_m(p, list(range(p.n_rx)), None)[:, 0]
    assert len(shared.first) == len(np.unique(np.round(positions, 9))) == 86
    channels = np.concatenate([shared.first, *(cols for cols, _ in shared.levels)])
    assert sorted(channels.tolist()) == list(range(p.n_virtual))
    for cols, rows in shared.levels:
        assert len(set(rows.tolist())) == len(rows)  # one member per row and level
        np.testing.assert_array_equal(s_t[cols], s_t[shared.first[rows]])


def test_a_steering_matrix_without_shared_rows_has_no_levels() -> None:
    rng = np.random.default_rng(0)
    s_t = (rng.standard_normal((24, 8)) + 1j * rng.standard_normal((24, 8))).astype(np.complex64)
    shared = shared_rows(s_t)
    assert shared.first.tolist() == list(range(24)) and shared.levels == ()


def test_summing_shared_channels_first_is_the_same_beamformer() -> None:
    p = load_profile("radial")
    s_t = chain_constants(p, tuple(range(p.n_rx)), "hann").steering_t  # (T*R, A)
    rng = np.random.default_rng(1)
    shape = (64, p.slot_width, p.n_tx, p.n_rx)
    x = (rng.standard_normal(shape) + 1j * rng.standard_normal(shape)).astype(np.complex64)
    got = beamform_t(x, s_t)  # (64, W, A)
    flat = x.reshape(-1, p.n_virtual).astype(np.complex128)
    want = (flat @ s_t.astype(np.complex128)).reshape(got.shape)
    # float32 round-off of a complex sum of D products in any order: ~2 D eps sum |x||s|
    bound = 2 * p.n_virtual * np.finfo(np.float32).eps * (np.abs(flat) @ np.abs(s_t))
    assert np.all(np.abs(got - want) <= bound.reshape(got.shape))
