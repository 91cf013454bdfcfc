"""Issue 24.4: spoofed ADC frames are never delivered (source address, per-frame MAC).

A well-formed frame (valid header and payload CRCs) from another socket, or from the radar's
own socket without a MAC or with a MAC under another key, must not come out of the
receiver; the radar's own sealed frames must.
"""

from __future__ import annotations

import dataclasses
import socket
import time
import zlib
from pathlib import Path

import numpy as np
import pytest

from deeperradar.hwconfig import load_profile
from deeperradar.hwconfig.adc import frame_nbytes
from deeperradar.hwconfig.adc_auth import AdcMacKey, SessionMac
from deeperradar.hwconfig.emu.adc_stream import AdcStreamer, SimulatedSource
from deeperradar.hwconfig.secoc import SecOcKey
from deeperradar.hwconfig.udp_packets import (
    FRAME_HEADER_NBYTES,
    MAC_NBYTES,
    FrameHeader,
    frame_record,
    indices_to_mask,
    pack_frame_header,
    packetize,
    parse_frame_header,
    record_mac_ok,
)
from deeperradar.runtime import udp_receiver
from deeperradar.runtime.config import EmulateConfig, RuntimeConfig
from deeperradar.runtime.frame_queue import FrameQueue
from deeperradar.runtime.reassembly import AssembledFrame, FrameDrop, Reassembler
from deeperradar.runtime.session import run
from deeperradar.runtime.stats import DropReason, LinkStats
from deeperradar.runtime.udp_receiver import RateLimit, UdpReceiver

MINI = load_profile("mini")
RX = (0, 3, 9)
ALL_TX = tuple(range(MINI.n_tx))
KEY = SecOcKey(bytes.fromhex("00112233445566778899aabbccddeeff"))
SESSION = bytes.fromhex("0102030405a1a2a3a4a5")
GOOD = AdcMacKey.derive(KEY, SESSION)


def _records(n: int, key: AdcMacKey | None, first: int = 0) -> list[bytes]:
    rng = np.random.default_rng(first)
    out = []
    for c in range(first, first + n):
        adc = rng.integers(0, 256, frame_nbytes(MINI, len(RX)), dtype=np.uint8).tobytes()
        h = FrameHeader(c, indices_to_mask(RX), indices_to_mask(ALL_TX), len(adc), MINI.profile_id,
                        10**9 + c)  # fmt: skip
        out.append(frame_record(h, adc, key))
    return out


def _wire(records: list[bytes]) -> list[bytes]:
    seq = byte = 0
    out: list[bytes] = []
    for rec in records:
        pk = packetize(rec, seq, byte)
        seq, byte = seq + len(pk), byte + len(rec)
        out += pk
    return out


def _run(r: Reassembler, records: list[bytes]) -> list[AssembledFrame | FrameDrop]:
    out: list[AssembledFrame | FrameDrop] = []
    for i, d in enumerate(_wire(records)):
        out += r.push(d, 1_000 + i)
    return out + r.flush()


def test_a_sealed_record_verifies_and_any_change_breaks_it() -> None:
    rec = _records(1, GOOD)[0]
    h = parse_frame_header(rec)
    assert h is not None and h.authenticated and len(rec) == h.record_nbytes
    assert record_mac_ok(rec, GOOD)
    assert not record_mac_ok(rec, AdcMacKey.derive(KEY, bytes(10)))  # another session
    for pos in (8, FRAME_HEADER_NBYTES + 5, len(rec) - 1):  # counter, ADC, tag
        bad = bytearray(rec)
        bad[pos] ^= 1
        assert not record_mac_ok(bad, GOOD), pos
    assert not record_mac_ok(_records(1, None)[0], GOOD)


@pytest.mark.parametrize("spoof", ["no_mac", "wrong_key", "forged_payload"])
def test_30_spoofed_frames_from_the_radars_address_are_all_refused(spoof: str) -> None:
    if spoof == "no_mac":
        records = _records(30, None)
    elif spoof == "wrong_key":
        records = _records(30, AdcMacKey.derive(SecOcKey(bytes(16)), SESSION))
    else:  # a real sealed frame, payload changed and both CRCs recomputed to match
        records = []
        for rec in _records(30, GOOD):
            h = parse_frame_header(rec)
            assert h is not None
            adc = bytearray(rec[FRAME_HEADER_NBYTES:-MAC_NBYTES])
            adc[100] ^= 0xFF
            head = pack_frame_header(dataclasses.replace(h, adc_crc32=zlib.crc32(adc)))
            records.append(head + bytes(adc) + rec[-MAC_NBYTES:])
    r = Reassembler(MINI, RX, tx=ALL_TX)
    r.set_mac_key(GOOD)
    out = _run(r, records)
    assert not [o for o in out if isinstance(o, AssembledFrame)]
    assert [o.reason for o in out] == [DropReason.UNAUTHENTICATED] * 30


def test_sealed_frames_are_delivered_byte_exact_and_the_key_follows_the_session() -> None:
    session: list[bytes | None] = [None]
    r = Reassembler(MINI, RX, tx=ALL_TX)
    r.set_mac_key(SessionMac(KEY, lambda: session[0]))
    records = _records(4, GOOD)
    out = _run(r, records[:2])  # no session yet: nothing verifies
    assert [o.reason for o in out if isinstance(o, FrameDrop)] == [DropReason.UNAUTHENTICATED] * 2
    session[0] = SESSION
    r = Reassembler(MINI, RX, tx=ALL_TX)
    r.set_mac_key(SessionMac(KEY, lambda: session[0]))
    out = _run(r, records)
    assert all(isinstance(o, AssembledFrame) for o in out) and len(out) == 4
    for o, rec in zip(out, records, strict=True):
        assert isinstance(o, AssembledFrame)
        assert bytes(o.adc_bytes) == rec[FRAME_HEADER_NBYTES:-MAC_NBYTES]


def test_without_a_key_configured_sealed_frames_still_come_through() -> None:
    out = _run(Reassembler(MINI, RX, tx=ALL_TX), _records(2, GOOD))
    assert [type(o) for o in out] == [AssembledFrame, AssembledFrame]


def _collect(queue: FrameQueue[AssembledFrame], want: int, timeout_s: float = 5.0) -> None:
    t_end = time.monotonic() + timeout_s
    while len(queue) < want and time.monotonic() < t_end:
        time.sleep(0.02)


@pytest.mark.parametrize("recvmmsg", [True, False], ids=["recvmmsg", "recv_into"])
def test_over_udp_only_the_radars_sealed_frames_are_delivered(
    recvmmsg: bool, monkeypatch: pytest.MonkeyPatch
) -> None:
    if recvmmsg and not udp_receiver.HAVE_RECVMMSG:
        pytest.skip("no recvmmsg in this C library")
    monkeypatch.setattr(udp_receiver, "HAVE_RECVMMSG", recvmmsg)
    stats = LinkStats()
    queue: FrameQueue[AssembledFrame] = FrameQueue(256)
    src = SimulatedSource(MINI, seed=0)
    with (
        UdpReceiver(Reassembler(MINI, RX, tx=ALL_TX, stats=stats), queue, stats) as rx,
        AdcStreamer(MINI, src, rx.address, rx=RX) as radar,
        socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as stranger,
    ):
        rx.radar = radar.source_address
        rx.set_mac_key(GOOD)
        radar.set_mac(GOOD)
        rx.start()
        # 30 well-formed frames sealed with the right key (the worst case: a stolen frame
        # key), from another socket: dropped by source
        for d in _wire(_records(30, GOOD, first=100)):
            stranger.sendto(d, rx.address)
        # 30 well-formed frames without MAC, then 30 under another key, from the radar's own
        # socket (an attacker that forges the radar's address)
        wrong = AdcMacKey.derive(KEY, bytes(10))
        spoof = _records(30, None, first=200) + _records(30, wrong, first=300)
        for i, d in enumerate(_wire(spoof)):
            radar._sock.sendto(d, rx.address)
            if i % 64 == 63:
                time.sleep(0.002)  # within the receive buffer
        _collect(queue, 1, 1.0)
        assert len(queue) == 0
        assert rx.foreign == len(_wire(_records(30, GOOD, first=100)))
        radar.start()  # the radar's own frames, sealed: a new byte count 0 (a restart)
        _collect(queue, 3)
        radar.stop()
        time.sleep(0.2)
    frames = queue.drain()
    assert len(frames) >= 3
    for f in frames:
        assert f.header.authenticated and f.frame_counter < 100
        assert bytes(f.adc_bytes) == src.frame(f.frame_counter, RX, ALL_TX)
    assert stats.drops[DropReason.UNAUTHENTICATED] == 60
    assert stats.packets["foreign_source"] == rx.foreign


def test_rate_limit_says_the_first_then_one_line_per_period() -> None:
    lim = RateLimit(every_s=10.0)
    lines = [lim.due(1, now=t * 0.001) for t in range(10_000)]  # 10,000 in 10 s
    said = [x for x in lines if x is not None]
    assert said[0] == (1, 1) and len(said) <= 2
    assert lim.due(1, now=25.0) == (10_001, 10_001 - said[-1][0])


def test_a_secoc_run_against_the_emulated_radar_delivers_only_sealed_frames(tmp_path: Path) -> None:
    config = RuntimeConfig(
        rx=RX,
        udp_port=0,
        can_channel=f"adc-auth-{tmp_path.name}",
        emulate=EmulateConfig(),
        can_key=SecOcKey.generate(),
        frames=3,
    )
    report = run(config)
    assert report.error is None and report.stats.delivered == 3
    assert report.stats.drops[DropReason.UNAUTHENTICATED] == 0
    assert report.stats.packets["foreign_source"] == 0


def test_a_genuine_frame_replayed_after_a_newer_one_is_refused() -> None:
    records = _records(6, GOOD)
    r = Reassembler(MINI, RX, tx=ALL_TX)
    r.set_mac_key(GOOD)
    out = _run(r, [records[5], records[2]])  # frame 2 recorded earlier, sent again after 5
    assert isinstance(out[0], AssembledFrame) and out[0].frame_counter == 5
    assert [(o.reason, o.frame_counter) for o in out[1:] if isinstance(o, FrameDrop)][-1] == (
        DropReason.UNAUTHENTICATED,
        2,
    )
    assert not [o for o in out[1:] if isinstance(o, AssembledFrame)]


class _CachedSource:
    """Two fixed frames with a cache key: the streamer seals each once and re-packs it."""

    profile = MINI

    def frame(self, index: int, rx: tuple[int, ...], tx: tuple[int, ...]) -> bytes:
        return bytes([index % 2 + 1]) * frame_nbytes(MINI, len(rx))

    def transmitters(self, tx: tuple[int, ...]) -> tuple[int, ...]:
        return tx

    def cache_key(self, index: int, rx: tuple[int, ...]) -> tuple[int, tuple[int, ...]]:
        return index % 2, rx


def test_cached_records_get_a_fresh_mac_on_every_send() -> None:
    stats = LinkStats()
    queue: FrameQueue[AssembledFrame] = FrameQueue(64)
    with (
        UdpReceiver(Reassembler(MINI, RX, tx=ALL_TX, stats=stats), queue, stats) as rx,
        AdcStreamer(MINI, _CachedSource(), rx.address, rx=RX) as radar,  # type: ignore[arg-type]
    ):
        rx.radar = radar.source_address
        rx.set_mac_key(GOOD)
        radar.set_mac(GOOD)
        rx.start()
        radar.start()
        _collect(queue, 5)
        radar.stop()
    frames = queue.drain()
    assert len(frames) >= 5 and radar.cached_records[0] == 2
    for f in frames:
        assert record_mac_ok(f.record, GOOD)
        assert bytes(f.adc_bytes) == bytes([f.frame_counter % 2 + 1]) * frame_nbytes(MINI, 3)
    assert stats.drops[DropReason.UNAUTHENTICATED] == 0
