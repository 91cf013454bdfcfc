"""Authenticated configuration end to end: RadarLink with a key against the emulated radar.

The must-show of issue 9: with the wrong key, a replayed configuration, or a forged APPLY the
radar stays on its previous configuration, and the host says why.
"""

from __future__ import annotations

import logging
import time
import uuid
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import can
import pytest

from deeperradar.hwconfig import can_codec as cc
from deeperradar.hwconfig import load_profile, secoc
from deeperradar.hwconfig.channels import ChannelConfig, mask_of
from deeperradar.hwconfig.emu.emulator import NullStreamer, RadarEmulator
from deeperradar.hwconfig.errors import RadarRejectedError
from deeperradar.runtime.can_bus import open_bus
from deeperradar.runtime.radar_link import LinkEventKind, RadarLink

MINI = load_profile("mini")
KEY = secoc.SecOcKey(bytes.fromhex("000102030405060708090a0b0c0d0e0f"))
RX_A = [0, 3, 6, 9, 12]
RX_B = [1, 2, 13, 14]


@dataclass
class Bench:
    emu: RadarEmulator
    streamer: NullStreamer
    channel: str
    buses: list[can.BusABC]

    def bus(self) -> can.BusABC:
        bus = open_bus("virtual", self.channel)
        self.buses.append(bus)
        return bus

    def link(
        self, rx: list[int], key: secoc.SecOcKey | None = KEY, bus: can.BusABC | None = None
    ) -> RadarLink:
        return RadarLink(
            bus if bus is not None else self.bus(),
            MINI,
            ChannelConfig.for_profile(MINI, rx),
            ack_timeout_s=0.1,
            retries=1,
            key=key,
            stall_timeout_s=float("inf"),
        )


@pytest.fixture
def bench() -> Iterator[Bench]:
    channel = f"secoc-{uuid.uuid4().hex}"
    radar_bus = open_bus("virtual", channel)
    streamer = NullStreamer()
    emu = RadarEmulator(radar_bus, MINI, streamer, heartbeat_s=0.02, key=KEY)
    emu.start()
    b = Bench(emu, streamer, channel, [radar_bus])
    yield b
    emu.stop()
    for bus in b.buses:
        bus.shutdown()


class Sniffer:
    """Another node on the bus that records every frame (an attacker's logger)."""

    def __init__(self, bus: can.BusABC) -> None:
        self.bus = bus

    def host_frames(self) -> list[tuple[int, bytes]]:
        host_ids = {cc.frame_id(n) for n in ("RADAR_CMD", "RADAR_CFG_CHANNELS")}
        host_ids |= {cc.frame_id("RADAR_CFG_PROFILE"), cc.frame_id("RADAR_AUTH")}
        out = []
        while (msg := self.bus.recv(0.0)) is not None:  # what is queued (sent before now)
            if msg.arbitration_id in host_ids:
                out.append((msg.arbitration_id, bytes(msg.data)))
        return out


def acks_on(bus: can.BusABC, wait: float = 0.3) -> list[cc.Decoded]:
    out, deadline = [], time.monotonic() + wait
    while (msg := bus.recv(max(0.0, deadline - time.monotonic()))) is not None:
        if msg.arbitration_id == cc.frame_id("RADAR_CFG_ACK"):
            out.append(cc.decode(msg.arbitration_id, bytes(msg.data)))
    return out


def send(bus: can.BusABC, frames: list[tuple[int, bytes]]) -> None:
    for arb, data in frames:
        bus.send(can.Message(arbitration_id=arb, data=data, is_extended_id=False))


def test_authenticated_configuration_runs(bench: Bench, caplog: pytest.LogCaptureFixture) -> None:
    caplog.set_level(logging.DEBUG)
    link = bench.link(RX_A)
    took = link.configure()
    link.start()
    assert bench.streamer.rx == tuple(RX_A) and bench.emu.state == cc.RadarState.RUNNING
    assert took < 0.1
    assert bench.emu.rejected == {}
    key_hex = "000102030405060708090a0b0c0d0e0f"
    assert all(key_hex not in r.getMessage() for r in caplog.records)  # never in a log


def test_wrong_key_is_refused_and_the_radar_keeps_its_configuration(bench: Bench) -> None:
    bench.link(RX_A).configure()
    intruder = bench.link(RX_B, key=secoc.SecOcKey(bytes(16)))
    with pytest.raises(RadarRejectedError, match="BAD_MAC .the radar's SecOC key differs") as err:
        intruder.configure()
    assert err.value.reason == cc.AckReason.BAD_MAC
    assert bench.emu.rx_mask == mask_of(RX_A) and bench.streamer.rx == tuple(RX_A)
    assert bench.emu.state == cc.RadarState.CONFIGURED


def test_host_without_key_is_told_to_provide_one(bench: Bench) -> None:
    with pytest.raises(RadarRejectedError, match="AUTH_MISSING .the radar requires authenticated"):
        bench.link(RX_A, key=None).configure()
    assert bench.emu.state == cc.RadarState.IDLE and bench.emu.rx_mask == 0xFFFF


def test_host_with_key_refuses_a_radar_without_authentication() -> None:
    channel = f"noauth-{uuid.uuid4().hex}"
    radar_bus, host_bus = open_bus("virtual", channel), open_bus("virtual", channel)
    emu = RadarEmulator(radar_bus, MINI, NullStreamer(), heartbeat_s=0.02)
    emu.start()
    try:
        link = RadarLink(host_bus, MINI, ChannelConfig.for_profile(MINI, RX_A), key=KEY)
        with pytest.raises(RadarRejectedError, match="sent no RADAR_FRESHNESS.*--no-auth"):
            link.configure()
        assert emu.rx_mask == 0xFFFF  # nothing went out beyond SYNC
    finally:
        emu.stop()
        radar_bus.shutdown()
        host_bus.shutdown()


def test_replayed_configuration_is_refused(bench: Bench) -> None:
    spy = Sniffer(bench.bus())
    bench.link(RX_A).configure()  # session 1, recorded by the spy
    recorded = spy.host_frames()
    assert len(recorded) == 1 + 2 * 6  # SYNC, then 6 frames each with its RADAR_AUTH
    live = bench.link(RX_B)  # session 2: the configuration in force
    live.configure()
    live.start()
    attacker = bench.bus()
    send(attacker, recorded)  # replays session 1 whole, SYNC included
    acks = acks_on(attacker)
    reasons = [cc.AckReason(a.int("REASON")) for a in acks]
    assert reasons.count(cc.AckReason.STALE_FRESHNESS) == 6, reasons
    assert bench.emu.rx_mask == mask_of(RX_B) and bench.streamer.rx == tuple(RX_B)
    assert bench.emu.state == cc.RadarState.RUNNING and bench.streamer.running
    event = live.check()  # the host reports what it saw the radar refuse
    assert event is not None and event.kind == LinkEventKind.FOREIGN_FRAME
    assert "this host did not send: REJECTED STALE_FRESHNESS" in event.detail


def test_forged_apply_is_refused(bench: Bench) -> None:
    live = bench.link(RX_A)
    live.configure()
    live.start()
    attacker = bench.bus()
    counter = cc.RollingCounter()
    sync = cc.encode("RADAR_CMD", {"CMD": cc.Command.SYNC}, counter.next())
    stop = cc.encode("RADAR_CMD", {"CMD": cc.Command.STOP}, counter.next())
    chan = cc.encode(
        "RADAR_CFG_CHANNELS",
        {"PROFILE_ID": MINI.profile_id, "RX_EN_MASK": mask_of(RX_B), "TX_EN_MASK": 0xFFF},
        counter.next(),
    )
    apply = cc.encode("RADAR_CMD", {"CMD": cc.Command.APPLY}, counter.next())
    # A guessed MAC after STOP, none after the channels, one made with another key after APPLY.
    forged_auth = cc.encode("RADAR_AUTH", {"FV_LSB": 100, "MAC": 0x1234567890}, 1)
    other = secoc.authenticator(secoc.SecOcKey(bytes(16)), *apply, 3, 200)
    send(attacker, [sync, stop, forged_auth, chan])
    time.sleep(0.1)  # the channels' authenticator never comes
    send(attacker, [apply, other])
    reasons = {
        (cc.AckedMsg(a.int("ACKED_MSG")).name, cc.AckReason(a.int("REASON")).name)
        for a in acks_on(attacker)
    }
    assert ("RADAR_CMD", "BAD_MAC") in reasons  # the STOP and the APPLY
    assert ("RADAR_CFG_CHANNELS", "AUTH_MISSING") in reasons
    assert bench.emu.rx_mask == mask_of(RX_A) and bench.streamer.running
    assert bench.emu.state == cc.RadarState.RUNNING
    event = live.check()
    assert event is not None and event.kind == LinkEventKind.FOREIGN_FRAME
    assert "BAD_MAC" in event.detail and "AUTH_MISSING" in event.detail
    # The rightful host, resynchronised by the attacker's SYNC, still configures the radar.
    live.stop()
    relink = bench.link(RX_B, bus=live.bus)
    relink.configure()
    assert bench.emu.rx_mask == mask_of(RX_B)


def test_radar_restarted_with_its_freshness_file_still_refuses_a_replay(tmp_path: Path) -> None:
    channel = f"secoc-nv-{uuid.uuid4().hex}"
    fv_file = tmp_path / "radar.fv"
    recorded: list[tuple[int, bytes]] = []
    for boot in range(2):  # two runs of the radar process, one freshness file
        radar_bus, host_bus = open_bus("virtual", channel), open_bus("virtual", channel)
        spy = Sniffer(open_bus("virtual", channel))
        emu = RadarEmulator(radar_bus, MINI, NullStreamer(), key=KEY, freshness_file=fv_file)
        emu.start()
        try:
            if boot == 0:
                link = RadarLink(host_bus, MINI, ChannelConfig.for_profile(MINI, RX_A), key=KEY)
                link.configure()
                recorded = spy.host_frames()
                assert int(fv_file.read_text()) == 6
            else:
                send(spy.bus, recorded)
                reasons = [cc.AckReason(a.int("REASON")) for a in acks_on(host_bus)]
                assert reasons.count(cc.AckReason.STALE_FRESHNESS) == 6, reasons
                assert emu.rx_mask == 0xFFFF  # still its boot default
        finally:
            emu.stop()
            for bus in (radar_bus, host_bus, spy.bus):
                bus.shutdown()
