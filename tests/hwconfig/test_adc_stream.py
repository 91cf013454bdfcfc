"""The ADC streamer and its sources: frames of the enabled Rx only, paced, faults seeded."""

from __future__ import annotations

import json
import socket
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np
import pytest

from deeperradar.hwconfig import load_profile
from deeperradar.hwconfig.adc import frame_nbytes, pack_frame, unpack_frame
from deeperradar.hwconfig.emu.adc_sources import ReplaySource, ReplayWriter, write_replay
from deeperradar.hwconfig.emu.adc_stream import (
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


def _collect(
    sock: socket.socket, until: Callable[[list[tuple[FrameHeader, bytes]]], bool], limit_s: float
) -> list[tuple[FrameHeader, bytes]]:
    """Rebuild frame records from in-order loopback datagrams (no faults injected) until
    ``until(frames)`` holds, or the socket has been quiet for 0.3 s after ``limit_s``."""
    frames: list[tuple[FrameHeader, bytes]] = []
    cur: bytearray | None = None
    header: FrameHeader | None = None
    end = time.monotonic() + limit_s
    sock.settimeout(0.3)
    while not until(frames):
        try:
            dgram = sock.recv(2048)
        except TimeoutError:
            if time.monotonic() > end:
                break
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


def _drain(sock: socket.socket) -> list[tuple[FrameHeader, bytes]]:
    """Every whole frame still in the socket (the streamer has stopped)."""
    return _collect(sock, lambda _f: False, 0.0)


def _count(n: int) -> Callable[[list[tuple[FrameHeader, bytes]]], bool]:
    return lambda frames: len(frames) >= n


@pytest.fixture
def rx_sock() -> Iterator[socket.socket]:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4 << 20)
    s.bind(("127.0.0.1", 0))
    yield s
    s.close()


def test_streams_only_enabled_rx_at_frame_rate(rx_sock: socket.socket) -> None:
    src = SimulatedSource(MINI, seed=1)
    period_ns = round(1e9 / MINI.frame_rate_hz)
    with AdcStreamer(MINI, src, rx_sock.getsockname(), rx=[0, 2, 5]) as st:
        t_before_start = time.monotonic_ns()
        st.start()
        t_after_start = time.monotonic_ns()
        frames = _collect(rx_sock, _count(4), 30.0)
        st.set_channels([1, 3, 4, 9], None)
        frames += _collect(rx_sock, lambda f: len(f) >= 3 and f[-1][0].rx == (1, 3, 4, 9), 30.0)
        t_before_stop = time.monotonic_ns()
        st.stop()
        t_after_stop = time.monotonic_ns()
        frames += _drain(rx_sock)
        sent, overruns, skipped = st.frame_counter, st.overruns, st.source_errors
    # Frames start on absolute deadlines t0 + k * period, and a period without a frame is an
    # overrun: so whatever the scheduler did, frames + overruns is the number of deadlines
    # between start() and stop() (+-1 for the frame in flight), which the clocks bound.
    periods = sent + overruns + skipped
    assert (t_before_stop - t_after_start) // period_ns <= periods
    assert periods <= (t_after_stop - t_before_start) // period_ns + 2
    assert skipped == 0 and sent >= 7
    assert [h.frame_counter for h, _ in frames] == list(range(sent))  # every frame, in order
    first, last = frames[0], frames[-1]
    assert first[0].rx == (0, 2, 5) and last[0].rx == (1, 3, 4, 9)
    assert first[0].profile_id == MINI.profile_id and first[0].tx_mask == 0xFFF
    assert len(first[1]) == frame_nbytes(MINI, 3)
    assert first[1] == src.frame(0, (0, 2, 5), tuple(range(12)))
    iq = unpack_frame(last[1], MINI, 4)
    assert iq.shape == (MINI.n_chirp, MINI.n_sample, 4, 2) and np.abs(iq).max() > 100


def test_streamer_skips_an_unreadable_replay_frame(rx_sock: socket.socket, tmp_path: Path) -> None:
    """A damaged replay file is skipped (one silent period), never retried forever."""
    rx = (0, 1)
    sim = SimulatedSource(MINI, seed=4)
    recorded = [sim.frame(i, rx, tuple(range(12))) for i in range(3)]
    write_replay(tmp_path / "rec", MINI, recorded, rx=rx)
    (tmp_path / "rec" / "frame_000001.bin").write_bytes(b"damaged")
    with AdcStreamer(MINI, ReplaySource(tmp_path / "rec"), rx_sock.getsockname(), rx=rx) as st:
        st.start()
        frames = _collect(rx_sock, _count(4), 30.0)
        st.stop()
        frames += _drain(rx_sock)
        assert st.source_errors >= 1 and st.failure is None
    # replay order 0, (1 skipped), 2, 0, (1), 2, ...; the counter counts frames sent
    assert [adc for _, adc in frames[:4]] == [recorded[0], recorded[2]] * 2
    assert [h.frame_counter for h, _ in frames] == list(range(len(frames)))


def test_streamer_gives_up_on_a_dead_source(rx_sock: socket.socket, tmp_path: Path) -> None:
    rx = (0, 1)
    frames = [SimulatedSource(MINI).frame(i, rx, tuple(range(12))) for i in range(2)]
    write_replay(tmp_path / "rec", MINI, frames, rx=rx)
    for f in (tmp_path / "rec").glob("frame_*.bin"):
        f.write_bytes(b"")
    src = ReplaySource(tmp_path / "rec")
    with AdcStreamer(MINI, src, rx_sock.getsockname(), rx=rx, max_source_errors=3) as st:
        st.start()
        deadline = time.monotonic() + 30.0
        while st.running and time.monotonic() < deadline:
            time.sleep(0.02)
        assert not st.running and st.source_errors == 3 and st.frame_counter == 0
        assert st.failure is not None and "3 source frames in a row" in st.failure
        with pytest.raises(FrameError, match="ADC streamer failed"):
            st.start()


def test_wrong_rx_fault_frame_has_honest_header(rx_sock: socket.socket) -> None:
    faults = StreamFaults(wrong_rx_frames=frozenset({1}))
    with AdcStreamer(MINI, SimulatedSource(MINI), rx_sock.getsockname(), faults=faults) as st:
        st.set_channels([0, 1, 2], None)
        st.start()
        frames = _collect(rx_sock, _count(3), 30.0)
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


@pytest.mark.parametrize(
    "name", ["../outside.bin", "/etc/passwd", "sub/frame.bin", "..", "", 7, "a\\b.bin"]
)
def test_replay_index_may_not_name_files_elsewhere(tmp_path: Path, name: object) -> None:
    frame = SimulatedSource(MINI).frame(0, (0, 1), tuple(range(12)))
    write_replay(tmp_path / "rec", MINI, [frame], rx=(0, 1))
    (tmp_path / "outside.bin").write_bytes(frame)  # a valid frame, but not the replay's
    index_path = tmp_path / "rec" / "index.json"
    index = json.loads(index_path.read_text())
    index["frames"] = ["frame_000000.bin", name]
    index_path.write_text(json.dumps(index))
    with pytest.raises(FrameError, match="file names inside the replay directory"):
        ReplaySource(tmp_path / "rec")


def test_replay_index_not_utf8_is_a_clear_error(tmp_path: Path) -> None:
    frame = SimulatedSource(MINI).frame(0, (0, 1), tuple(range(12)))
    write_replay(tmp_path / "rec", MINI, [frame], rx=(0, 1))
    (tmp_path / "rec" / "index.json").write_bytes(b'{"format": "\xff\xfe"}')
    with pytest.raises(FrameError, match="cannot read replay index"):
        ReplaySource(tmp_path / "rec")


def test_replay_writer_leaves_no_partial_file_under_a_real_name(tmp_path: Path) -> None:
    """A failing write (here: the temporary name is taken by a directory) names nothing."""
    frame = SimulatedSource(MINI).frame(0, (0, 1), tuple(range(12)))
    writer = ReplayWriter(tmp_path / "rec", MINI, rx=(0, 1))
    writer.append(frame)
    (tmp_path / "rec" / ".frame_000001.bin.part").mkdir()
    with pytest.raises(FrameError, match="cannot write replay frame"):
        writer.append(frame)
    (tmp_path / "rec" / ".index.json.part").mkdir()
    with pytest.raises(FrameError, match="cannot write replay index"):
        writer.close()
    assert sorted(p.name for p in (tmp_path / "rec").glob("[!.]*")) == ["frame_000000.bin"]
