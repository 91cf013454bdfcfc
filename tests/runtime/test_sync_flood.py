"""Issue 24.5: a stranger on the bus can neither lock the host out nor flood the logs.

SYNC is the one host frame that carries no authenticator. Before issue 24, a node that
answered each host SYNC with four SYNCs of its own pushed the host's proposal out of the
radar's four slots: configure failed 0/5 with ``--retries 0``. And every bad-MAC frame was
one WARNING line: 10,000 of them made 3,904 lines at the host.
"""

from __future__ import annotations

import json
import logging
import secrets
import threading
import uuid
from pathlib import Path

import can
import pytest

from deeperradar.hwconfig import can_codec as cc
from deeperradar.hwconfig import load_profile, secoc
from deeperradar.hwconfig import secoc_session as ss
from deeperradar.hwconfig.emu.emulator import NullStreamer, RadarEmulator
from deeperradar.runtime.can_bus import open_bus
from deeperradar.runtime.can_host import HostEndpoint
from deeperradar.runtime.cli import main as run_main

MINI = load_profile("mini")
KEY = secoc.SecOcKey(bytes.fromhex("00112233445566778899aabbccddeeff"))
SYNC_ID = cc.frame_id("RADAR_CMD")


class ReactiveAttacker:
    """Answers each SYNC it hears with ``burst`` SYNCs of its own (random nonces)."""

    def __init__(self, channel: str, burst: int = 4) -> None:
        self.bus = open_bus("virtual", channel)
        self.burst = burst
        self.heard = 0
        self.sent = 0
        self._stop = threading.Event()
        self._counter = cc.RollingCounter()
        self._thread = threading.Thread(target=self._loop, daemon=True)

    def __enter__(self) -> ReactiveAttacker:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join(5)
        self.bus.shutdown()

    def _loop(self) -> None:
        while not self._stop.is_set():
            msg = self.bus.recv(0.05)
            if msg is None or msg.arbitration_id != SYNC_ID:
                continue
            try:
                frame = cc.decode(msg.arbitration_id, bytes(msg.data))
            except cc.CanFrameError:
                continue
            if frame.int("CMD") != cc.Command.SYNC:
                continue
            self.heard += 1
            for _ in range(self.burst):
                values = {"CMD": cc.Command.SYNC, "HOST_NONCE": ss.new_nonce()}
                arb, data = cc.encode("RADAR_CMD", values, self._counter.next())
                self.bus.send(can.Message(arbitration_id=arb, data=data, is_extended_id=False))
                self.sent += 1


@pytest.mark.parametrize("retries", ["0", "3"])
def test_a_reactive_four_sync_attacker_cannot_lock_the_host_out(
    tmp_path: Path, retries: str, capsys: pytest.CaptureFixture[str]
) -> None:
    """``deeperradar-run --emulate`` five times while the attacker answers every SYNC with
    four: each run configures the radar and streams (5/5)."""
    results = []
    for i in range(5):
        channel = f"flood-{uuid.uuid4().hex}"
        stats = tmp_path / f"stats-{retries}-{i}.json"
        with ReactiveAttacker(channel) as attacker:
            rc = run_main(
                ["--emulate", "--profile", "mini", "--rx", "0,3,6,9", "--can-channel", channel,
                 "--udp-port", "0", "--frames", "1", "--retries", retries,
                 "--stats-json", str(stats)]
            )  # fmt: skip
        assert attacker.heard >= 1 and attacker.sent >= 4  # it did attack
        results.append((rc, json.loads(stats.read_text())["frames_delivered"]))
    err = capsys.readouterr().err
    assert results == [(0, 1)] * 5, (results, err[-2000:])


def test_radar_sessions_keep_a_young_proposal_and_refuse_extra_syncs() -> None:
    now = [100.0]
    sessions = ss.RadarSessions(secoc.FreshnessVerifier(KEY), clock=lambda: now[0])
    mine = sessions.propose(0x1234)
    assert mine is not None
    strangers = [sessions.propose(secrets.randbits(40) or 1) for _ in range(8)]
    assert sum(p is not None for p in strangers) == ss.RadarSessions.MAX_PROPOSALS - 1
    assert sessions.refused == 8 - (ss.RadarSessions.MAX_PROPOSALS - 1)
    arb, payload = cc.encode("RADAR_CMD", {"CMD": cc.Command.STOP}, 1)
    auth = cc.decode(*secoc.authenticator(KEY, arb, payload, 1, 1, mine[1].session))
    assert sessions.verify(arb, payload, auth.int("FV_LSB"), auth.int("MAC")) is secoc.AuthResult.OK
    assert sessions.current is mine[1]
    # once a proposal is older than HOLD_S it may be replaced: a lost host does not wedge it
    for _ in range(ss.RadarSessions.MAX_PROPOSALS):
        assert sessions.propose(0x99) is not None
    assert sessions.propose(0x99) is None
    now[0] += ss.RadarSessions.HOLD_S
    assert sessions.propose(0x99) is not None


def _bad_rauth(counter: cc.RollingCounter) -> can.Message:
    values = {"SEQ_LSB": secrets.randbelow(4096), "MAC": secrets.randbits(40)}
    arb, data = cc.encode("RADAR_RAUTH", values, counter.next())
    return can.Message(arbitration_id=arb, data=data, is_extended_id=False)


def test_ten_thousand_bad_mac_frames_make_at_most_twenty_log_lines(
    caplog: pytest.LogCaptureFixture,
) -> None:
    """At the host, in a session: 10,000 statuses with forged RADAR_RAUTH MACs, each dropped
    and counted, a handful of lines logged."""
    channel = f"badmac-{uuid.uuid4().hex}"
    host_bus, attacker = open_bus("virtual", channel), open_bus("virtual", channel)
    radar_bus = open_bus("virtual", channel)
    emu = RadarEmulator(radar_bus, MINI, NullStreamer(), key=KEY)
    emu.start()
    host = HostEndpoint(host_bus, 0.2, 2, key=KEY)
    host.sync()  # a real session with the radar: the forged MACs are checked under it
    emu.stop()
    radar_bus.shutdown()
    while host.pump(0.05):
        pass  # the radar's last heartbeats
    status = {
        "STATE": cc.RadarState.IDLE, "RX_ACTIVE_MASK": 0xFFFF, "TX_ACTIVE_MASK": 0xFFF,
        "CFG_COUNTER_ECHO": 0, "FRAME_COUNTER": 0, "ERROR_CODE": 0,
    }  # fmt: skip
    counter = cc.RollingCounter()
    n = 10_000
    try:
        with caplog.at_level(logging.WARNING, logger="deeperradar"):
            for _ in range(n):
                arb, data = cc.encode("RADAR_STATUS", status, counter.next())
                attacker.send(can.Message(arbitration_id=arb, data=data, is_extended_id=False))
                attacker.send(_bad_rauth(counter))
                assert host.pump(1.0) and host.pump(1.0)
            host.flush_drops()
    finally:
        host_bus.shutdown()
        attacker.shutdown()
    assert host.rejected_frames.get("BAD_RADAR_MAC", 0) == n  # every forged one counted
    lines = [r for r in caplog.records if r.name.startswith("deeperradar")]
    assert 1 <= len(lines) <= 20, len(lines)
    assert f"{n - 1} more" in lines[-1].getMessage()  # the summary carries the count


def test_ten_thousand_bad_mac_frames_at_the_radar_make_at_most_twenty_log_lines(
    caplog: pytest.LogCaptureFixture,
) -> None:
    """At the radar: 10,000 configuration frames with forged authenticators, refused and
    counted, the heartbeat still going, a handful of lines logged."""
    channel = f"badmac-radar-{uuid.uuid4().hex}"
    radar_bus, attacker = open_bus("virtual", channel), open_bus("virtual", channel)
    emu = RadarEmulator(radar_bus, MINI, NullStreamer(), key=KEY)
    counter = cc.RollingCounter()
    n = 10_000
    with caplog.at_level(logging.WARNING, logger="deeperradar"):
        for _ in range(n):
            c = counter.next()
            arb, data = cc.encode("RADAR_CMD", {"CMD": cc.Command.STOP}, c)
            emu.handle(arb, data)
            auth = cc.encode("RADAR_AUTH", {"FV_LSB": 1, "MAC": secrets.randbits(40)}, c)
            emu.handle(*auth)
    radar_bus.shutdown()
    attacker.shutdown()
    assert sum(emu.rejected.values()) >= n
    lines = [r for r in caplog.records if r.name.startswith("deeperradar")]
    assert 1 <= len(lines) <= 20, len(lines)
