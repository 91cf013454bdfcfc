"""The ADC streamer and its sources: frames of the enabled Rx only, paced, faults seeded."""

from __future__ import annotations

import socket
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from deeperradar.hwconfig import load_profile
from deeperradar.hwconfig.adc import frame_nbytes, pack_frame, unpack_frame
from deeperradar.hwconfig.adc_sources import ReplaySource, ReplayWriter, write_replay
from deeperradar.hwconfig.adc_stream import (
    AdcStreamer,
    SimulatedSource,
    StreamFaults,
    inject_faults,
)
from deeperradar.hwconfig.errors import ConfigError, FrameError
from deeperradar.hwconfig.udp_packets import (
    FRAME_HEADER_NBYTES,
    FrameHeader,
    parse_frame_header,
    parse_packet,
)

MINI = load_profile("mini")


def _collect(sock: socket.socket, seconds: float) -> list[tuple[FrameHeader, bytes]]:
    """Rebuild frame records from in-order loopback datagrams (no faults injected)."""
    frames: list[tuple[FrameHeader, bytes]] = []
    cur: bytearray | None = None
    header: FrameHeader | None = None
    end = time.monotonic() + seconds
    sock.settimeout(0.05)
    while time.monotonic() < end:
        try:
            dgram = sock.recv(2048)
        except TimeoutError:
            continue
        _, _, payload = parse_packet(dgram)
        h = parse_frame_header(payload)
        if h is not None:
            header, cur = h, bytearray()
        if cur is not None and header is not None:
            cur += payload
            if len(cur) == header.record_nbytes:
                frames.append((header, bytes(cur[FRAME_HEADER_NBYTES:])))
                cur = None
    return frames


@pytest.fixture
def rx_sock() -> Iterator[socket.socket]:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4 << 20)
    s.bind(("127.0.0.1", 0))
    yield s
    s.close()


def test_streams_only_enabled_rx_at_frame_rate(rx_sock: socket.socket) -> None:
    src = SimulatedSource(MINI, seed=1)
    with AdcStreamer(MINI, src, rx_sock.getsockname(), rx=[0, 2, 5]) as st:
        st.start()
        frames = _collect(rx_sock, 0.55)
        st.set_channels([1, 3, 4, 9], None)
        frames += _collect(rx_sock, 0.45)
        st.stop()
        sent = st.frame_counter
    # 10 Hz for ~1 s: frames start on absolute deadlines.
    assert 9 <= sent <= 12
    assert [h.frame_counter for h, _ in frames] == list(range(len(frames)))
    assert len(frames) >= sent - 1
    first, last = frames[0], frames[-1]
    assert first[0].rx == (0, 2, 5) and last[0].rx == (1, 3, 4, 9)
    assert first[0].profile_id == MINI.profile_id and first[0].tx_mask == 0xFFF
    assert len(first[1]) == frame_nbytes(MINI, 3)
    assert first[1] == src.frame(0, (0, 2, 5), tuple(range(12)))
    iq = unpack_frame(last[1], MINI, 4)
    assert iq.shape == (MINI.n_chirp, MINI.n_sample, 4, 2) and np.abs(iq).max() > 100


def test_wrong_rx_fault_frame_has_honest_header(rx_sock: socket.socket) -> None:
    faults = StreamFaults(wrong_rx_frames=frozenset({1}))
    with AdcStreamer(MINI, SimulatedSource(MINI), rx_sock.getsockname(), faults=faults) as st:
        st.set_channels([0, 1, 2], None)
        st.start()
        frames = _collect(rx_sock, 0.35)
    rxs = {h.frame_counter: h.rx for h, _ in frames}
    assert rxs[0] == (0, 1, 2) and rxs[1] == (0, 1) and rxs[2] == (0, 1, 2)


def test_simulated_source_deterministic_and_ring_bounded() -> None:
    a = SimulatedSource(MINI, seed=3).frame(5, (0, 4), tuple(range(12)))
    b = SimulatedSource(MINI, seed=3).frame(5, (0, 4), tuple(range(12)))
    assert a == b and len(a) == frame_nbytes(MINI, 2)
    radial = SimulatedSource(load_profile("radial"), ring_budget_bytes=16 << 20)
    assert radial.ring_size(16) == 2  # 8 MiB frames under a 16 MiB budget
    assert SimulatedSource(MINI).ring_size(16) == 4


def test_inject_faults_is_seeded_and_bounded() -> None:
    items = list(range(1000))
    f = StreamFaults(drop=0.1, duplicate=0.05, reorder=0.1, reorder_depth=4, seed=1)
    out1 = inject_faults(items, f, np.random.default_rng(1))
    out2 = inject_faults(items, f, np.random.default_rng(1))
    assert out1 == out2
    assert 800 < len(set(out1)) < 960 and len(out1) > len(set(out1))
    assert out1 != sorted(out1)
    for pos, item in enumerate(out1):
        assert item - pos <= 4 + 120  # never earlier than its slot minus the drops so far
    assert inject_faults(items, StreamFaults(), np.random.default_rng(0)) == items


def test_replay_round_trip_and_subset(tmp_path: Path) -> None:
    src = SimulatedSource(MINI, seed=2)
    rx = (1, 2, 6, 7)
    frames = [src.frame(i, rx, tuple(range(12))) for i in range(3)]
    write_replay(tmp_path / "rec", MINI, frames, rx=rx)
    rep = ReplaySource(tmp_path / "rec")
    assert len(rep) == 3 and rep.rx == rx
    assert rep.frame(4, rx, ()) == frames[1]
    sub = rep.frame(0, (2, 7), ())
    full = unpack_frame(frames[0], MINI, 4)
    assert sub == pack_frame(np.ascontiguousarray(full[:, :, [1, 3], :]))
    with pytest.raises(FrameError):
        rep.frame(0, (0, 1), ())
    (tmp_path / "rec" / "frame_000001.bin").write_bytes(b"short")
    with pytest.raises(FrameError):
        rep.frame(1, rx, ())
    with pytest.raises(FrameError):
        ReplaySource(tmp_path)  # no index


def test_replay_writer_never_overwrites_a_recording(tmp_path: Path) -> None:
    src = SimulatedSource(MINI, seed=0)
    frame = src.frame(0, (0, 1), tuple(range(12)))
    write_replay(tmp_path / "rec", MINI, [frame], rx=(0, 1))
    before = {p.name: p.read_bytes() for p in (tmp_path / "rec").iterdir()}
    with pytest.raises(ConfigError, match="already holds a replay"):
        ReplayWriter(tmp_path / "rec", MINI, rx=(0, 1))
    assert {p.name: p.read_bytes() for p in (tmp_path / "rec").iterdir()} == before
    writer = ReplayWriter(tmp_path / "new", MINI, rx=(0, 1))
    with pytest.raises(FrameError, match="must be"):
        writer.append(frame[:-2])  # a frame of the wrong size is refused, nothing written
    assert not list((tmp_path / "new").glob("frame_*.bin"))


def test_streamer_refuses_non_loopback_and_bad_config() -> None:
    src = SimulatedSource(MINI)
    with pytest.raises(ConfigError):
        AdcStreamer(MINI, src, ("192.0.2.1", 4098))
    with pytest.raises(ConfigError):
        AdcStreamer(load_profile("radial"), src, ("127.0.0.1", 4098))
    with AdcStreamer(MINI, src, ("127.0.0.1", 4098)) as st, pytest.raises(ConfigError):
        st.set_channels([3, 1], None)
