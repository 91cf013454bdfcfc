"""RadarLink against the emulated radar over python-can's virtual bus: push, verify, faults."""

from __future__ import annotations

import math
import threading
import time
import uuid
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import can
import pytest

from deeperradar.hwconfig import can_codec as cc
from deeperradar.hwconfig import load_profile, secoc
from deeperradar.hwconfig.channels import ChannelConfig, mask_of
from deeperradar.hwconfig.emu.emulator import NullStreamer, RadarEmulator
from deeperradar.hwconfig.errors import (
    CanError,
    CanTimeoutError,
    RadarOutageError,
    RadarRejectedError,
)
from deeperradar.runtime.can_bus import TrafficLog, open_bus, read_log
from deeperradar.runtime.radar_link import LinkEventKind, RadarLink, RadarMismatchError

MINI = load_profile("mini")
RX = [0, 3, 6, 9, 12]


@dataclass
class Rig:
    emu: RadarEmulator
    rec: NullStreamer
    host_bus: can.BusABC
    channel: str

    def link(
        self,
        ack_timeout_s: float = 0.05,
        retries: int = 2,
        traffic_log: TrafficLog | None = None,
        outage_budget_s: float = 5.0,
    ) -> RadarLink:
        config = ChannelConfig.for_profile(MINI, RX)
        return RadarLink(
            self.host_bus,
            MINI,
            config,
            ack_timeout_s,
            retries,
            heartbeat_timeout_s=0.15,
            traffic_log=traffic_log,
            outage_budget_s=outage_budget_s,
            stall_timeout_s=math.inf,  # NullStreamer streams nothing: no frame counter to watch
        )


@pytest.fixture
def rig() -> Iterator[Rig]:
    channel = f"link-{uuid.uuid4().hex}"
    radar_bus = open_bus("virtual", channel)
    host_bus = open_bus("virtual", channel)
    rec = NullStreamer()
    emu = RadarEmulator(radar_bus, MINI, rec, heartbeat_s=0.02)
    emu.start()
    yield Rig(emu, rec, host_bus, channel)
    emu.stop()
    radar_bus.shutdown()
    host_bus.shutdown()


def wait_until(pred: Callable[[], bool], timeout: float = 1.0) -> None:
    deadline = time.monotonic() + timeout
    while not pred():
        if time.monotonic() > deadline:
            raise AssertionError("condition not reached")
        time.sleep(0.005)


def test_push_ack_verify_start(rig: Rig) -> None:
    link = rig.link()
    seconds = link.configure()
    assert seconds > 0
    assert rig.rec.rx == tuple(RX) and rig.emu.state == cc.RadarState.CONFIGURED
    assert link.status is not None and link.status.rx_mask == link.config.rx_mask
    link.start()
    assert rig.rec.running and link.status.state == cc.RadarState.RUNNING
    assert link.check() is None  # healthy: nothing to do
    link.stop()
    assert not rig.rec.running and rig.emu.state == cc.RadarState.CONFIGURED
    assert link.check() is None


def test_start_before_configure_is_an_error(rig: Rig) -> None:
    with pytest.raises(CanError, match="before configure"):
        rig.link().start()


def test_traffic_log_reads_back_with_logreader(rig: Rig, tmp_path: Path) -> None:
    path = tmp_path / "radar.asc"
    with TrafficLog(path) as traffic:
        link = rig.link(traffic_log=traffic)
        link.configure()
        link.start()
    frames = [(m.arbitration_id, bytes(m.data), m.is_rx) for m in can.LogReader(str(path))]
    assert read_log(path) and len(frames) == traffic.frames
    channels = [cc.decode(arb, data) for arb, data, is_rx in frames if arb == 0x101 and not is_rx]
    assert len(channels) == 1
    assert channels[0].int("RX_EN_MASK") == sum(1 << r for r in RX)
    assert any(arb == cc.frame_id("RADAR_STATUS") and is_rx for arb, _, is_rx in frames)


def test_radar_refuses(rig: Rig) -> None:
    rig.emu.faults.refuse_all = True
    with pytest.raises(RadarRejectedError, match="REFUSED") as err:
        rig.link().configure()
    assert err.value.reason == cc.AckReason.REFUSED


def test_radar_of_another_profile_rejects(rig: Rig) -> None:
    radial = load_profile("radial")
    link = RadarLink(
        rig.host_bus, radial, ChannelConfig.for_profile(radial, RX), ack_timeout_s=0.05
    )
    with pytest.raises(RadarRejectedError) as err:
        link.configure()
    assert err.value.reason == cc.AckReason.PROFILE_ID_MISMATCH


def test_never_acks_times_out_after_retries(rig: Rig, tmp_path: Path) -> None:
    rig.emu.faults.never_ack = True
    with TrafficLog(tmp_path / "t.log") as traffic:
        link = rig.link(ack_timeout_s=0.02, retries=2, traffic_log=traffic)
        t0 = time.monotonic()
        with pytest.raises(
            CanTimeoutError, match="no RADAR_CFG_ACK for RADAR_CMD .SYNC. after 3 tries"
        ):
            link.configure()
    assert time.monotonic() - t0 < 2.0
    sent = [m for m in read_log(tmp_path / "t.log") if not m.is_rx]
    assert [m.arbitration_id for m in sent] == [0x100] * 3
    assert [cc.decode(m.arbitration_id, bytes(m.data)).counter for m in sent] == [0, 1, 2]


def test_ack_but_other_mask_is_a_mismatch(rig: Rig) -> None:
    rig.emu.faults.apply_rx_mask = 0xFFFF
    with pytest.raises(RadarMismatchError, match="rx=0xFFFF"):
        rig.link().configure()


class HeartbeatBeforeApply(RadarEmulator):
    """A radar whose heartbeat falls due between an APPLY arriving and running (on a loaded
    host, or any real radar now and then): it reports the configuration in force first."""

    def _execute(self, name: str, frame: cc.Decoded) -> None:
        if name == "RADAR_CMD" and frame.int("CMD") == cc.Command.APPLY:
            self._send_status()
        super()._execute(name, frame)


@pytest.mark.parametrize("key", [None, secoc.SecOcKey(bytes(range(16)))], ids=["plain", "secoc"])
def test_status_sent_before_the_apply_ack_is_not_the_readback(key: secoc.SecOcKey | None) -> None:
    """A new host session's CHANNELS frame has counter 2 again (SYNC 0, STOP 1), so the status
    of the previous host's configuration carries this one's echo; sent before the APPLY ack,
    it describes the radar before APPLY and must not read as "acked but other channels"."""
    channel = f"link-stale-{uuid.uuid4().hex}"
    radar_bus, host_bus = open_bus("virtual", channel), open_bus("virtual", channel)
    emu = HeartbeatBeforeApply(radar_bus, MINI, NullStreamer(), heartbeat_s=60.0, key=key)
    emu.start()
    try:
        links = [
            RadarLink(host_bus, MINI, ChannelConfig.for_profile(MINI, rx), key=key)
            for rx in (RX, [1, 2, 13, 14])
        ]
        links[0].configure()  # the previous host (or this one before a restart)
        assert emu.cfg_counter_echo == 2
        links[1].configure()
        assert emu.cfg_counter_echo == 2 and emu.rx_mask == mask_of([1, 2, 13, 14])
        assert links[1].status is not None and links[1].status.rx_mask == emu.rx_mask
    finally:
        emu.stop()
        radar_bus.shutdown()
        host_bus.shutdown()


def test_reboot_mid_run_repushes(rig: Rig) -> None:
    link = rig.link()
    link.configure()
    link.start()
    rig.emu.reboot()
    assert rig.rec.rx == tuple(range(16)) and not rig.rec.running
    wait_until(lambda: link.check() is not None or bool(link.events))
    event = link.events[-1]
    assert event.kind in (LinkEventKind.CONFIG_LOST, LinkEventKind.HEARTBEAT_LOST)
    assert event.repush_s > 0
    assert rig.rec.rx == tuple(RX) and rig.rec.running
    assert rig.emu.state == cc.RadarState.RUNNING
    assert link.status is not None and link.status.rx_mask == link.config.rx_mask
    assert link.check() is None


def test_reboot_with_autostart_is_noticed(rig: Rig) -> None:
    # The nastiest case: the radar comes back streaming all 16 Rx on its own.
    link = rig.link()
    link.configure()
    link.start()
    rig.emu.autostart_after_reboot = True
    rig.emu.reboot()
    wait_until(lambda: link.check() is not None)
    assert link.events[-1].kind == LinkEventKind.CONFIG_LOST
    assert "rx=0xFFFF" in link.events[-1].detail
    assert rig.rec.rx == tuple(RX) and rig.emu.rx_mask == link.config.rx_mask


def test_heartbeat_lost_repushes(rig: Rig) -> None:
    link = rig.link()
    link.configure()
    link.start()
    rig.emu.faults.drop_heartbeats = True
    time.sleep(0.2)
    # The host dates a status when it reads it: heartbeats that queued up before the drop
    # while this thread waited for a core read as fresh, so the loss may show a check later.
    seen = []

    def noticed() -> bool:
        event = link.check()
        if event is not None:
            seen.append(event)
        return bool(seen)

    wait_until(noticed, timeout=5.0)
    assert seen[0].kind == LinkEventKind.HEARTBEAT_LOST
    assert rig.rec.running and rig.rec.rx == tuple(RX)


def test_radar_outage_within_budget_is_repaired(rig: Rig) -> None:
    # Issue 9 item 4: an outage longer than the ~0.7 s of acks and retries used to end the
    # run (the re-push error escaped check()). Within the budget it is an event, then repaired.
    # Acks get 100 ms (not 20): on a loaded host a healthy radar's answer can take longer
    # than 20 ms, which would read as an outage before or after the real one.
    link = rig.link(ack_timeout_s=0.1, retries=1, outage_budget_s=5.0)
    link.configure()
    link.start()
    rig.emu.faults.drop_all_status = True
    rig.emu.faults.never_ack = True
    time.sleep(0.2)
    outages = []
    t_end = time.monotonic() + 1.0  # well past the old ~0.7 s
    while time.monotonic() < t_end:
        event = link.check()
        if event is not None:
            outages.append(event)
    assert outages and all(e.kind == LinkEventKind.OUTAGE for e in outages)
    assert "outage budget" in outages[-1].detail
    rig.emu.faults.drop_all_status = rig.emu.faults.never_ack = False
    seen = len(link.events)

    def recovered() -> bool:
        event = link.check()
        return event is not None and event.kind == LinkEventKind.RECOVERED

    # Under load a first try may still miss its ack: OUTAGE events until it gets through.
    wait_until(recovered, timeout=5.0)
    kinds = [e.kind for e in link.events[seen:]]
    assert set(kinds[:-1]) <= {LinkEventKind.OUTAGE} and kinds[-1] == LinkEventKind.RECOVERED
    assert rig.rec.rx == tuple(RX) and rig.rec.running
    assert link.check() is None


def test_radar_outage_past_budget_is_a_clear_error(rig: Rig) -> None:
    # Three tries of 50 ms per frame get a healthy radar configured on a loaded host; the
    # first failed re-push (heartbeat lost ~0.2 s ago, plus 0.15 s of tries) stays well
    # within the 1 s budget, so it is an OUTAGE before the budget runs out.
    link = rig.link(ack_timeout_s=0.05, retries=2, outage_budget_s=1.0)
    link.configure()
    rig.emu.faults.drop_all_status = True
    rig.emu.faults.never_ack = True
    time.sleep(0.2)
    t0 = time.monotonic()
    with pytest.raises(RadarOutageError, match=r"unreachable for .* past the outage budget of 1 s"):
        while time.monotonic() - t0 < 3.0:
            link.check()
    assert time.monotonic() - t0 < 2.0  # soon after the budget (1 s), not the loop's bound
    assert any(e.kind == LinkEventKind.OUTAGE for e in link.events)


def test_second_session_without_retries(rig: Rig) -> None:
    # Issue 9 item 8: the radar keeps one counter stream for all host frames; a new session
    # restarted its counter at 0 and was refused (BAD_COUNTER) until it retried.
    # No retries (a refused frame would fail the push), but time for a loaded host's acks.
    first = rig.link(ack_timeout_s=0.5, retries=0)
    first.configure()
    first.start()
    first.stop()
    # The defect, shown without SYNC: a fresh counter stream that starts at 0 is stale.
    host = cc.RollingCounter()
    rig.host_bus.send(_msg(*cc.encode("RADAR_CMD", {"CMD": cc.Command.STOP}, host.next())))
    ack = _ack_for(rig.host_bus, cc.AckedMsg.RADAR_CMD, 0)
    assert cc.AckReason(ack.int("REASON")) == cc.AckReason.BAD_COUNTER
    # With SYNC opening every push, a second session needs no retry.
    for _ in range(3):
        second = rig.link(ack_timeout_s=0.5, retries=0)
        second.configure()
        second.start()
        assert rig.emu.state == cc.RadarState.RUNNING and rig.rec.rx == tuple(RX)
        second.stop()


def _msg(arbitration_id: int, data: bytes) -> can.Message:
    return can.Message(arbitration_id=arbitration_id, data=data, is_extended_id=False)


def _ack_for(bus: can.BusABC, acked: cc.AckedMsg, counter: int) -> cc.Decoded:
    deadline = time.monotonic() + 1.0
    while (msg := bus.recv(max(0.0, deadline - time.monotonic()))) is not None:
        frame = cc.decode(msg.arbitration_id, bytes(msg.data))
        if (
            frame.name == "RADAR_CFG_ACK"
            and frame.int("ACKED_MSG") == acked
            and frame.int("CFG_COUNTER_ECHO") == counter
        ):
            return frame
    raise AssertionError("no ack")


def co_header_frame() -> tuple[int, bytes]:
    values = {"N_OBJECTS": 0, "FRAME_ID": 7, "LATENCY": 3}
    return cc.encode("RADAR_OBJECT_HEADER", values, 0)


class CountingStreamer(NullStreamer):
    """A streamer whose frame counter the test moves (or not)."""

    def __init__(self) -> None:
        super().__init__()
        self.frames = 0

    @property
    def frame_counter(self) -> int:
        return self.frames


def test_frame_counter_that_stands_still_is_a_stall() -> None:
    # Issue 9 item 5: a RUNNING radar whose FRAME_COUNTER does not advance was never noticed.
    channel = f"stall-{uuid.uuid4().hex}"
    radar_bus, host_bus = open_bus("virtual", channel), open_bus("virtual", channel)
    streamer = CountingStreamer()
    emu = RadarEmulator(radar_bus, MINI, streamer, heartbeat_s=0.02)
    emu.start()
    try:
        link = RadarLink(
            host_bus,
            MINI,
            ChannelConfig.for_profile(MINI, RX),
            0.05,
            heartbeat_timeout_s=0.15,
            stall_timeout_s=0.3,
            outage_budget_s=0.8,
        )
        link.configure()
        link.start()
        t_end = time.monotonic() + 0.6
        while time.monotonic() < t_end:  # advancing: healthy
            streamer.frames += 1
            assert link.check() is None
            time.sleep(0.02)
        wait_until(lambda: link.check() is not None, timeout=1.0)  # now it stands still
        event = link.events[-1]
        assert event.kind == LinkEventKind.STREAM_STALLED
        assert f"FRAME_COUNTER has stayed at {streamer.frames % 256}" in event.detail
        assert event.repush_s > 0 and streamer.running  # restarted
        with pytest.raises(RadarOutageError, match="stream stalled for"):
            t_end = time.monotonic() + 3.0
            while time.monotonic() < t_end:
                link.check()
                time.sleep(0.01)
    finally:
        emu.stop()
        radar_bus.shutdown()
        host_bus.shutdown()


def test_rejected_frames_are_reported(rig: Rig) -> None:
    seen: list[str] = []
    link = RadarLink(
        rig.host_bus, MINI, ChannelConfig.for_profile(MINI, RX), 0.05, on_rejected=seen.append
    )
    link.configure()
    arb, data = cc.encode(
        "RADAR_CFG_ACK", {"CFG_COUNTER_ECHO": 0, "ACKED_MSG": 1, "RESULT": 0, "REASON": 0}, 0
    )
    spoof = open_bus("virtual", rig.channel)
    spoof.send(_msg(arb, bytes([data[0] ^ 0x40]) + data[1:]))  # bad CRC
    spoof.send(_msg(arb, data[:3]))  # wrong DLC
    spoof.shutdown()
    time.sleep(0.05)
    link.check()
    assert sorted(seen) == ["BAD_CRC", "BAD_DLC"]
    assert link.rejected_frames == {"BAD_CRC": 1, "BAD_DLC": 1}


def test_own_frames_handed_back_are_logged_once(tmp_path: Path) -> None:
    # Issue 9 item 9: on udp_multicast the bus hands the host its own frames back, and the
    # CAN log held each host frame twice. A virtual bus with receive_own_messages does the same.
    channel = f"echo-{uuid.uuid4().hex}"
    radar_bus = open_bus("virtual", channel)
    host_bus = open_bus("virtual", channel, receive_own_messages=True)
    emu = RadarEmulator(radar_bus, MINI, NullStreamer(), heartbeat_s=0.02)
    emu.start()
    try:
        obj_id, obj = co_header_frame()
        for own_echo, name in [(False, "twice.asc"), (True, "once.asc")]:
            with TrafficLog(tmp_path / name, own_echo=own_echo) as traffic:
                link = RadarLink(
                    host_bus, MINI, ChannelConfig.for_profile(MINI, RX), 0.05, traffic_log=traffic
                )
                link.configure()
                # Another sender on the same bus and log (the object output) is covered too.
                msg = _msg(obj_id, obj)
                host_bus.send(msg)
                traffic.sent(msg)
                time.sleep(0.05)
                link.check()
        for name, copies in [("twice.asc", 2), ("once.asc", 1)]:
            host_ids = {cc.frame_id("RADAR_CMD"), cc.frame_id("RADAR_CFG_CHANNELS"), obj_id}
            frames = [m for m in read_log(tmp_path / name) if m.arbitration_id in host_ids]
            sent = [m for m in frames if not m.is_rx]
            assert sent and len(frames) == copies * len(sent), name
            assert any(m.arbitration_id == obj_id for m in sent)
    finally:
        emu.stop()
        radar_bus.shutdown()
        host_bus.shutdown()


def test_watch_thread_repairs_a_reboot(rig: Rig) -> None:
    seen = threading.Event()
    with rig.link() as link:
        link.configure()
        link.start()
        link.watch(interval_s=0.01, on_event=lambda e: seen.set())
        rig.emu.reboot()
        assert seen.wait(2.0)
        assert rig.rec.rx == tuple(RX) and rig.rec.running


def test_corrupt_frames_are_counted_not_used(rig: Rig) -> None:
    link = rig.link()
    link.configure()
    arb, data = cc.encode(
        "RADAR_STATUS",
        {
            "STATE": 0,
            "RX_ACTIVE_MASK": 0xFFFF,
            "TX_ACTIVE_MASK": 0xFFF,
            "CFG_COUNTER_ECHO": 0,
            "FRAME_COUNTER": 0,
            "ERROR_CODE": 0,
        },
        0,
    )
    spoof = open_bus("virtual", rig.channel)
    bad = bytes([data[0] ^ 1]) + data[1:]
    spoof.send(can.Message(arbitration_id=arb, data=bad, is_extended_id=False))
    spoof.shutdown()
    time.sleep(0.05)
    assert link.check() is None
    assert link.rejected_frames.get("BAD_CRC") == 1


def test_open_bus_errors() -> None:
    with pytest.raises(CanError, match="unknown CAN interface"):
        open_bus("no-such-interface", "x")
    with pytest.raises(CanError, match="bit rate"):
        open_bus("virtual", "x", bitrate=0)
    with pytest.raises(CanError, match="cannot open CAN bus") as err:
        open_bus("socketcan", "drtest-does-not-exist0")
    assert err.value.__cause__ is not None


def test_late_ack_of_own_try_is_not_a_foreign_frame(rig: Rig) -> None:
    # No retries, so the counters are known; 200 ms for a healthy radar's ack under load.
    link = rig.link(ack_timeout_s=0.2, retries=0)
    link.configure()  # host counters 0..6, radar ack counters 0..6
    rig.emu.faults.never_ack = True
    with pytest.raises(CanTimeoutError):
        link.stop()  # counter 7, unanswered
    spoof = open_bus("virtual", rig.channel)
    for counter, (acked, echo) in enumerate([(1, 7), (2, 9)], start=7):
        values = {"CFG_COUNTER_ECHO": echo, "ACKED_MSG": acked, "RESULT": 0, "REASON": 0}
        spoof.send(_msg(*cc.encode("RADAR_CFG_ACK", values, counter)))
    spoof.shutdown()
    time.sleep(0.05)
    link.check()  # also re-pushes (the STOP failed); the foreign ack is among the events
    foreign = [e.detail for e in link.events if e.kind == LinkEventKind.FOREIGN_FRAME]
    assert foreign == [
        "radar answered RADAR_CFG_CHANNELS counter 9 that this host did not send: OK NONE"
    ]


def test_a_late_ok_to_an_earlier_try_is_the_command_applied(rig: Rig) -> None:
    """Under load a radar's ack can come after the host has resent: START applied by the first
    try, the retry refused as WRONG_STATE (already RUNNING). The late OK of the first try is
    the answer; the refusal of the retry is not a failure."""
    link = rig.link(ack_timeout_s=0.2, retries=1)
    link.configure()
    rig.emu.faults.ack_delay_s = 0.3  # every ack after its try's timeout, before the retry's
    link.start()
    assert rig.rec.running
    assert rig.emu.rejected.get("WRONG_STATE") == 1  # the retry was refused, and that is fine
    rig.emu.faults.ack_delay_s = 0.0
    link.stop()  # the link goes on: no stale ack is taken for a later command
    assert not rig.rec.running
