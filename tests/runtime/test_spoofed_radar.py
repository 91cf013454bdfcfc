"""Issue 15.3: frames that claim to come from the radar change nothing the host does.

An attacker on the bus sends radar frames with valid CRCs and plausible counters: a
RADAR_FRESHNESS that would make the host stop with a wrong diagnosis, RADAR_STATUS frames
that show the radar lost its configuration, acks, and a SYNC of its own. With a key the host
acts only on radar frames whose RADAR_RAUTH verifies under its session.
"""

from __future__ import annotations

import time
import uuid
from collections.abc import Iterator

import can
import pytest

from deeperradar.hwconfig import can_codec as cc
from deeperradar.hwconfig import load_profile, secoc
from deeperradar.hwconfig.channels import ChannelConfig, mask_of
from deeperradar.hwconfig.emu.emulator import NullStreamer, RadarEmulator
from deeperradar.runtime.can_bus import open_bus
from deeperradar.runtime.radar_link import LinkEventKind, RadarLink

MINI = load_profile("mini")
KEY = secoc.SecOcKey(bytes.fromhex("00112233445566778899aabbccddeeff"))
RX = [0, 3, 6, 9]


class Rig:
    def __init__(self) -> None:
        self.channel = f"spoof-{uuid.uuid4().hex}"
        self.radar_bus = open_bus("virtual", self.channel)
        self.host_bus = open_bus("virtual", self.channel)
        self.attacker = open_bus("virtual", self.channel)
        self.streamer = NullStreamer()
        self.emu = RadarEmulator(self.radar_bus, MINI, self.streamer, heartbeat_s=0.02, key=KEY)
        self.link = RadarLink(
            self.host_bus,
            MINI,
            ChannelConfig.for_profile(MINI, RX),
            ack_timeout_s=0.1,
            retries=1,
            key=KEY,
            stall_timeout_s=float("inf"),
        )
        self.counters = {name: cc.RollingCounter() for name in ("status", "fresh", "ack")}

    def spoof(self, name: str, values: dict[str, int], counter: str) -> None:
        arb, data = cc.encode(name, values, self.counters[counter].next())
        self.attacker.send(can.Message(arbitration_id=arb, data=data, is_extended_id=False))

    def spoof_status(self) -> None:
        """A status that says the radar rebooted to its defaults (what makes a host re-push)."""
        values = {
            "STATE": cc.RadarState.IDLE,
            "RX_ACTIVE_MASK": 0xFFFF,
            "TX_ACTIVE_MASK": 0xFFF,
            "CFG_COUNTER_ECHO": 0,
            "FRAME_COUNTER": 0,
            "ERROR_CODE": cc.ErrorCode.REBOOTED,
        }
        self.spoof("RADAR_STATUS", values, "status")

    def close(self) -> None:
        self.link.close()
        self.emu.stop()
        for bus in (self.radar_bus, self.host_bus, self.attacker):
            bus.shutdown()


@pytest.fixture
def rig() -> Iterator[Rig]:
    r = Rig()
    r.emu.start()
    yield r
    r.close()


@pytest.mark.parametrize("value", [secoc.FRESHNESS_MAX, 0])
def test_spoofed_freshness_neither_stops_the_host_nor_puts_a_frame_unauthenticated(
    rig: Rig, value: int
) -> None:
    # Queued at the host before its SYNC: the first RADAR_FRESHNESS it reads after sending it.
    for _ in range(3):
        rig.spoof("RADAR_FRESHNESS", {"FRESHNESS": value}, "fresh")
    rig.link.configure()
    rig.link.start()
    assert rig.emu.state == cc.RadarState.RUNNING and rig.streamer.rx == tuple(RX)
    # No host frame reached the radar without its authenticator (an unauthenticated STOP).
    assert rig.emu.rejected == {}, rig.emu.rejected
    assert rig.link.rejected_frames.get("UNAUTHENTICATED", 0) >= 1


def test_spoofed_status_frames_cause_no_repush(rig: Rig) -> None:
    rig.link.configure()
    rig.link.start()
    applied = rig.emu.cfg_counter_echo
    deadline = time.monotonic() + 1.0
    events = []
    while time.monotonic() < deadline:
        for _ in range(4):  # faster than the radar's own heartbeat
            rig.spoof_status()
        event = rig.link.check()
        if event is not None:
            events.append(event)
        time.sleep(0.02)
    assert events == [], [str(e) for e in events]
    assert rig.emu.cfg_counter_echo == applied  # never re-configured
    assert rig.emu.state == cc.RadarState.RUNNING and rig.emu.rx_mask == mask_of(RX)
    assert rig.link.rejected_frames.get("UNAUTHENTICATED", 0) > 10


def test_spoofed_ack_does_not_confirm_a_frame(rig: Rig) -> None:
    """An ack for the host's next frames, queued before it sends them, is not taken."""
    for echo in range(16):
        values = {"CFG_COUNTER_ECHO": echo, "ACKED_MSG": 1, "RESULT": 0, "REASON": 0}
        rig.spoof("RADAR_CFG_ACK", values, "ack")
    rig.link.configure()
    rig.link.start()
    assert rig.emu.state == cc.RadarState.RUNNING and rig.emu.rejected == {}
    assert rig.link.rejected_frames.get("UNAUTHENTICATED", 0) >= 15


def test_a_foreign_sync_does_not_end_the_hosts_session(rig: Rig) -> None:
    rig.link.configure()
    rig.link.start()
    arb, data = cc.encode("RADAR_CMD", {"CMD": cc.Command.SYNC, "HOST_NONCE": 7}, 0)
    rig.attacker.send(can.Message(arbitration_id=arb, data=data, is_extended_id=False))
    deadline = time.monotonic() + 0.6  # twice the heartbeat timeout
    events = []
    while time.monotonic() < deadline:
        event = rig.link.check()
        if event is not None:
            events.append(event.kind)
        time.sleep(0.02)
    assert LinkEventKind.HEARTBEAT_LOST not in events and LinkEventKind.CONFIG_LOST not in events
    rig.link.stop()  # the host's session still authenticates its frames
    assert rig.emu.state == cc.RadarState.CONFIGURED and "BAD_MAC" not in rig.emu.rejected
