"""The emulated radar with a Tx subset: only the enabled Tx transmit, headers say which did."""

from __future__ import annotations

import json
import logging
import socket
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from deeperradar.hwconfig import load_profile
from deeperradar.hwconfig.adc import to_complex, unpack_frame
from deeperradar.hwconfig.emu.adc_sources import ReplaySource, ReplayWriter, write_replay
from deeperradar.hwconfig.emu.adc_stream import AdcStreamer, SimulatedSource, StreamFaults
from deeperradar.hwconfig.errors import ConfigError, FrameError
from deeperradar.hwconfig.udp_packets import (
    FRAME_HEADER_NBYTES,
    FrameHeader,
    parse_frame_header,
    parse_packet,
)
from deeperradar.runtime.dsp import doppler_power, range_doppler

MINI = load_profile("mini")
RX = (0, 3, 7)
TX = (2, 6, 9)  # Tx0 off


@pytest.fixture
def rx_sock() -> Iterator[socket.socket]:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4 << 20)
    s.bind(("127.0.0.1", 0))
    yield s
    s.close()


def collect(sock: socket.socket, n: int, limit_s: float = 30.0) -> list[tuple[FrameHeader, bytes]]:
    """The first ``n`` complete frame records (in-order loopback, no faults)."""
    frames: list[tuple[FrameHeader, bytes]] = []
    cur, header = bytearray(), None
    end = time.monotonic() + limit_s
    sock.settimeout(0.3)
    while len(frames) < n and time.monotonic() < end:
        try:
            _, _, payload = parse_packet(sock.recv(2048))
        except TimeoutError:
            continue
        h = parse_frame_header(payload)
        if h is not None:
            header, cur = h, bytearray()
        if header is not None:
            cur += payload
            if len(cur) == header.record_nbytes:
                frames.append((header, bytes(cur[FRAME_HEADER_NBYTES:])))
                header = None
    return frames


def power_near_offsets(adc: bytes, n_r: int) -> np.ndarray:
    """Rx-summed RD power within +-1 Doppler bin of each Tx's offset o_t, per Tx (12,).

    The default scene's targets move by under a slot's tenth, so a transmitting Tx puts its
    copies there and a silent one leaves noise and the window's leakage from its neighbours
    (slots W = 4 bins apart on mini)."""
    iq = unpack_frame(adc, MINI, n_r)  # (C, N, R, 2)
    power = doppler_power(range_doppler(to_complex(iq), MINI, rx=list(RX)))  # (C, n_range)
    c = MINI.n_chirp
    return np.array([sum(power[(o + k) % c].sum() for k in range(-1, 2)) for o in MINI.tx_offsets])


def test_only_the_enabled_tx_transmit_and_the_header_says_so(rx_sock: socket.socket) -> None:
    with AdcStreamer(MINI, SimulatedSource(MINI, seed=2), rx_sock.getsockname()) as st:
        st.set_channels(RX, TX)
        st.start()
        frames = collect(rx_sock, 2)
    assert len(frames) == 2
    for h, adc in frames:
        assert h.tx == TX and h.tx_mask == (1 << 2) | (1 << 6) | (1 << 9) and h.rx == RX
        p = power_near_offsets(adc, len(RX))
        on, off = p[list(TX)], np.delete(p, list(TX))
        assert off.max() < 1e-2 * on.min()  # the silent Tx add nothing (20 dB below)


def test_wrong_tx_fault_frame_is_transmitted_by_another_set(rx_sock: socket.socket) -> None:
    faults = StreamFaults(wrong_tx_frames=frozenset({1}))
    src = SimulatedSource(MINI, seed=2)
    with AdcStreamer(MINI, src, rx_sock.getsockname(), faults=faults) as st:
        st.set_channels(RX, TX)
        st.start()
        frames = collect(rx_sock, 3)
    txs = {h.frame_counter: h.tx for h, _ in frames}
    assert txs == {0: TX, 1: TX[:-1], 2: TX}
    p = power_near_offsets(frames[1][1], len(RX))
    assert p[9] < 1e-2 * p[[2, 6]].min()  # the header tells the truth: Tx9 was silent


def test_a_replay_cannot_switch_transmitters_and_says_so(
    tmp_path: Path, rx_sock: socket.socket, caplog: pytest.LogCaptureFixture
) -> None:
    """Recorded with all Tx, asked for a subset: frames go out marked with all Tx."""
    sim = SimulatedSource(MINI, seed=1)
    all_tx = tuple(range(MINI.n_tx))
    write_replay(tmp_path / "rec", MINI, [sim.frame(i, RX, all_tx) for i in range(2)], rx=RX)
    source = ReplaySource(tmp_path / "rec")
    assert source.tx == all_tx
    with caplog.at_level(logging.WARNING), AdcStreamer(MINI, source, rx_sock.getsockname()) as st:
        st.set_channels(RX, TX)
        st.start()
        frames = collect(rx_sock, 3)
    assert [h.tx for h, _ in frames] == [all_tx] * 3
    warned = [r.getMessage() for r in caplog.records if "cannot switch transmitters" in r.message]
    assert len(warned) == 1 and "recorded with Tx [0, 1" in warned[0]


def test_a_replay_records_and_replays_its_tx_set(tmp_path: Path) -> None:
    sim = SimulatedSource(MINI, seed=1)
    write_replay(tmp_path / "rec", MINI, [sim.frame(0, RX, TX)], rx=RX, tx=TX)
    index = json.loads((tmp_path / "rec" / "index.json").read_text())
    assert index["tx"] == list(TX)
    source = ReplaySource(tmp_path / "rec")
    assert source.transmitters(TX) == TX and source.frame(0, RX, TX) == sim.frame(0, RX, TX)


def test_bad_tx_in_a_replay_is_refused(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="distinct and ascending"):
        ReplayWriter(tmp_path / "w", MINI, RX, tx=[6, 2])
    sim = SimulatedSource(MINI, seed=1)
    write_replay(tmp_path / "rec", MINI, [sim.frame(0, RX, TX)], rx=RX, tx=TX)
    path = tmp_path / "rec" / "index.json"
    index = json.loads(path.read_text())
    index["tx"] = [2, 12]
    path.write_text(json.dumps(index))
    with pytest.raises(FrameError, match="Tx indices must lie in 0..11"):
        ReplaySource(tmp_path / "rec")
