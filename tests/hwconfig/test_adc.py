"""ADC layout: int16 I/Q pack/unpack, the wire byte order, sizes, quantisation."""

from __future__ import annotations

import dataclasses
import struct

import numpy as np
import pytest

from deeperradar.hwconfig import load_profile
from deeperradar.hwconfig.adc import (
    frame_nbytes,
    pack_frame,
    quantize,
    quantize_with_stats,
    to_complex,
    unpack_frame,
)
from deeperradar.hwconfig.errors import FrameError
from deeperradar.hwconfig.profile import Profile


@pytest.fixture(scope="module")
def tiny() -> Profile:
    """A 16-chirp, 2-sample profile so a frame can be written out by hand."""
    return dataclasses.replace(load_profile("mini"), name="tiny", n_chirp=16, n_sample=2)


def test_byte_layout_known_answer(tiny: Profile) -> None:
    n_r = 2
    iq = np.zeros((16, 2, n_r, 2), np.int16)  # (chirp, sample, rx, iq)
    c, n, r, k = np.indices(iq.shape)
    iq[...] = 1000 * c + 100 * r + 10 * n + k
    iq[0, 1, 0, 1] = -2  # a negative value, two's complement on the wire
    buf = pack_frame(iq)
    assert len(buf) == frame_nbytes(tiny, n_r) == 16 * 2 * n_r * 4
    # (chirp 0, rx 0): s0 I, s0 Q, s1 I, s1 Q; then (chirp 0, rx 1); then chirp 1.
    assert buf[:8] == struct.pack("<4h", 0, 1, 10, -2)
    assert buf[8:16] == struct.pack("<4h", 100, 101, 110, 111)
    assert buf[16:24] == struct.pack("<4h", 1000, 1001, 1010, 1011)
    expected = [
        int(iq[cc, nn, rr, kk])
        for cc in range(16)
        for rr in range(n_r)
        for nn in range(2)
        for kk in range(2)
    ]
    assert list(struct.unpack(f"<{len(expected)}h", buf)) == expected


def test_round_trip(tiny: Profile) -> None:
    rng = np.random.default_rng(0)
    for n_r in (1, 5, 16):
        iq = rng.integers(-32768, 32768, size=(16, 2, n_r, 2)).astype(np.int16)
        back = unpack_frame(pack_frame(iq), tiny, n_r)
        assert back.dtype == np.int16 and back.flags.writeable
        np.testing.assert_array_equal(back, iq)


def test_round_trip_real_size() -> None:
    p = load_profile("mini")
    iq = np.random.default_rng(1).integers(-500, 500, (64, 128, 7, 2)).astype(np.int16)
    np.testing.assert_array_equal(unpack_frame(bytearray(pack_frame(iq)), p, 7), iq)


def test_wrong_sizes_and_types_rejected(tiny: Profile) -> None:
    iq = np.zeros((16, 2, 3, 2), np.int16)
    buf = pack_frame(iq)
    with pytest.raises(FrameError, match=f"{len(buf)} bytes, got {len(buf) - 1}"):
        unpack_frame(buf[:-1], tiny, 3)
    with pytest.raises(FrameError):
        unpack_frame(buf, tiny, 2)
    with pytest.raises(FrameError, match="n_R must be in"):
        frame_nbytes(tiny, 17)
    with pytest.raises(FrameError, match="int16"):
        pack_frame(iq.astype(np.int32))  # type: ignore[arg-type]
    with pytest.raises(FrameError, match="shape"):
        pack_frame(iq[..., 0])
    with pytest.raises(FrameError, match="shape"):
        quantize(np.zeros((16, 2), np.complex64), tiny)


def test_to_complex() -> None:
    iq = np.array([[[[3, -4]], [[0, 7]]]], np.int16)  # (1, 2, 1, 2)
    z = to_complex(iq)
    assert z.dtype == np.complex64 and z.shape == (1, 2, 1)
    np.testing.assert_array_equal(z[0, :, 0], [3 - 4j, 7j])


def test_quantize_rounds_and_counts_saturation(tiny: Profile) -> None:
    fs = tiny.full_scale
    adc = np.array([[[1.4 - 2.6j], [fs + 10 + 0j], [-(fs + 0.7) + 1j * (fs + 3)]]], np.complex64)
    iq, stats = quantize_with_stats(adc, tiny)
    assert iq.dtype == np.int16
    np.testing.assert_array_equal(iq[0, :, 0], [[1, -3], [fs, 0], [-fs, fs]])
    assert (stats.saturated, stats.total) == (3, 6)
    assert stats.saturated_fraction == pytest.approx(0.5)
