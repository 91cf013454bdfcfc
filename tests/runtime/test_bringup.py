"""Bring-up writer, the consume loop and the zlib PNG writer."""

from __future__ import annotations

import json
import struct
import zlib
from pathlib import Path

import numpy as np
import pytest

from deeperradar.hwconfig import load_profile
from deeperradar.hwconfig.emu.adc_sources import SimulatedSource
from deeperradar.hwconfig.errors import FrameError
from deeperradar.hwconfig.udp_packets import FRAME_HEADER_NBYTES, FrameHeader, indices_to_mask
from deeperradar.runtime import pictures
from deeperradar.runtime.bringup import BringupWriter, RaMaps
from deeperradar.runtime.frame_queue import FrameQueue
from deeperradar.runtime.pipeline import consume, drain_unconsumed
from deeperradar.runtime.png import encode_png, ra_image
from deeperradar.runtime.reassembly import AssembledFrame
from deeperradar.runtime.stats import DropReason, LinkStats

MINI = load_profile("mini")
RX = (0, 5, 10, 15)


def _frame(counter: int) -> AssembledFrame:
    adc = SimulatedSource(MINI, seed=0).frame(counter, RX, tuple(range(12)))
    h = FrameHeader(counter, indices_to_mask(RX), 0xFFF, len(adc), MINI.profile_id, 0)
    return AssembledFrame(h, bytearray(FRAME_HEADER_NBYTES) + bytearray(adc), 0, 0, 0, 1)


def _decode_png(raw: bytes) -> tuple[int, int, int, bytes]:
    assert raw[:8] == b"\x89PNG\r\n\x1a\n"
    pos, idat, ihdr = 8, b"", b""
    while pos < len(raw):
        (n,) = struct.unpack(">I", raw[pos : pos + 4])
        kind, body = raw[pos + 4 : pos + 8], raw[pos + 8 : pos + 8 + n]
        (crc,) = struct.unpack(">I", raw[pos + 8 + n : pos + 12 + n])
        assert crc == zlib.crc32(kind + body)
        ihdr = body if kind == b"IHDR" else ihdr
        idat += body if kind == b"IDAT" else b""
        pos += 12 + n
    w, h, _, color = struct.unpack(">IIBB", ihdr[:10])
    return w, h, color, zlib.decompress(idat)


def test_png_known_pixels() -> None:
    img = np.array([[0, 255], [10, 20]], np.uint8)
    w, h, color, data = _decode_png(encode_png(img))
    assert (w, h, color) == (2, 2, 0) and data == b"\x00\x00\xff\x00\x0a\x14"
    rgb = np.zeros((1, 3, 3), np.uint8)
    assert _decode_png(encode_png(rgb))[:3] == (3, 1, 2)
    with pytest.raises(FrameError):
        encode_png(np.zeros((2, 2), np.float32))  # type: ignore[arg-type]


def test_ra_image_orientation() -> None:
    ra = np.zeros((MINI.n_angle, MINI.n_range), np.float32)
    ra[-1, -1] = 1.0  # largest angle (+fov, left) at the farthest range
    img = ra_image(ra, min_px=1)
    assert img.shape == (MINI.n_range, MINI.n_angle, 3)
    assert img[0, 0].tolist() == [253, 231, 37]  # peak colour top-left
    assert img[-1, -1].tolist() == [68, 1, 84]


def test_bringup_writer_and_consume(tmp_path: Path) -> None:
    stats = LinkStats()
    q: FrameQueue[AssembledFrame] = FrameQueue(8)
    for c in range(3):
        q.put(_frame(c))
    writer = BringupWriter(tmp_path, MINI, RX)
    checks: list[int] = []

    def check() -> str | None:
        checks.append(1)
        return "radar rebooted" if len(checks) == 1 else None

    n = consume(q, stats, RaMaps(MINI), [writer], check=check, max_frames=2)
    assert n == 2 and checks and stats.events == ["radar rebooted"]
    assert drain_unconsumed(q, stats) == 1 and stats.drops[DropReason.UNCONSUMED] == 1
    writer.close({"frames_delivered": stats.delivered})
    summary = json.loads(writer.summary_path.read_text())
    assert summary["frames_written"] == 2 and summary["rx"] == list(RX)
    assert summary["run"] == {"frames_delivered": 2} and summary["dsp_ms_mean"] > 0
    with np.load(tmp_path / "ra_000001.npz") as z:
        assert int(z["frame_counter"]) == 1 and z["ra"].shape == (MINI.n_angle, MINI.n_range)
        peak_range = z["range_m"][np.argmax(z["ra"].max(axis=0))]
    assert abs(peak_range - 0.2 * MINI.max_range_m) < 2 * MINI.range_bin_m  # strongest target
    assert (tmp_path / "latest.png").exists()
    if pictures.available():  # the labelled picture of the last map, where matplotlib is
        assert (tmp_path / "bringup.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_consume_stops_on_duration() -> None:
    q: FrameQueue[AssembledFrame] = FrameQueue(2)
    assert consume(q, LinkStats(), duration_s=0.05) == 0
