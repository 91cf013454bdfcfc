"""Property tests: arbitrary CAN frames interleaved with good ones (issue 9 item 11).

Nothing but `CanFrameError` ever leaves the codec or the validator, nothing at all leaves the
emulated radar's frame handler, every frame is accounted for, and every good frame is
handled: accepted by the validator, or answered OK by the radar (after the bounded resends
a host makes when a junk frame took its counter slot). Junk never changes the radar's
configuration when it authenticates.
"""

from __future__ import annotations

import uuid

import can
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from deeperradar.hwconfig import can_codec as cc
from deeperradar.hwconfig import load_profile, secoc
from deeperradar.hwconfig.channels import mask_of
from deeperradar.hwconfig.emu.emulator import NullStreamer, RadarEmulator

MINI = load_profile("mini")
KEY = secoc.SecOcKey(bytes(range(16)))
IDS = sorted(m.frame_id for m in cc.database().messages)
HOST_IDS = [cc.frame_id(n) for n in ("RADAR_CMD", "RADAR_CFG_CHANNELS", "RADAR_CFG_PROFILE")]
HOST_IDS.append(cc.frame_id("RADAR_AUTH"))
SETTINGS = settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])


@st.composite
def junk(draw: st.DrawFn, ids: list[int]) -> tuple[int, bytes]:
    """Garbage, a frame of ours with random bytes, or one with random bytes and a valid CRC."""
    arb = draw(st.one_of(st.sampled_from(ids), st.integers(0, 0x7FF)))
    data = bytearray(draw(st.binary(min_size=0, max_size=8)))
    if data and draw(st.booleans()):  # a valid CRC, so the checks behind it run too
        data[0] = cc.frame_crc(arb, bytes(data))
    return arb, bytes(data)


@given(st.integers(0, 0x7FF), st.binary(min_size=0, max_size=64))
@SETTINGS
def test_decode_raises_only_frame_errors(arb: int, data: bytes) -> None:
    try:
        frame = cc.decode(arb, data)
    except cc.CanFrameError as err:
        assert isinstance(err.reason, cc.FrameReason)
        return
    assert frame.arbitration_id == arb and len(data) == cc.message(arb).length


def _status(counter: int, frame_counter: int) -> tuple[int, bytes]:
    values = {
        "STATE": cc.RadarState.RUNNING,
        "RX_ACTIVE_MASK": 0x1249,
        "TX_ACTIVE_MASK": 0xFFF,
        "CFG_COUNTER_ECHO": 3,
        "FRAME_COUNTER": frame_counter % 256,
        "ERROR_CODE": 0,
    }
    return cc.encode("RADAR_STATUS", values, counter)


@given(st.lists(st.lists(junk(IDS), max_size=4), min_size=1, max_size=24))
@SETTINGS
def test_validator_accounts_for_every_frame(junk_runs: list[list[tuple[int, bytes]]]) -> None:
    validator = cc.FrameValidator()
    status_id = cc.frame_id("RADAR_STATUS")
    accepted = 0
    total = 0
    for i, run in enumerate(junk_runs):
        junk_taken = False  # a junk status that passed took a counter slot of the good stream
        for arb, data in run:
            total += 1
            try:
                frame = validator.validate(arb, data)
            except cc.CanFrameError:
                continue
            accepted += 1
            junk_taken |= frame.arbitration_id == status_id
        total += 1
        try:
            frame = validator.validate(*_status(i % 16, i))
        except cc.CanFrameError:
            assert junk_taken, f"good status {i} rejected with no junk status accepted before it"
            continue
        accepted += 1
        assert frame.int("FRAME_COUNTER") == i % 256
    assert accepted + sum(validator.rejected.values()) == total


class Host:
    """A host with the radar's key; sends each frame + authenticator, resends like RadarLink."""

    def __init__(self, emu: RadarEmulator, bus: can.BusABC) -> None:
        self.emu, self.bus = emu, bus
        self.counter = cc.RollingCounter()
        self.fv = secoc.FreshnessCounter()

    def acks(self) -> list[cc.Decoded]:
        out = []
        while (msg := self.bus.recv(0.0)) is not None:
            if msg.arbitration_id == cc.frame_id("RADAR_FRESHNESS"):
                self.fv.sync(cc.decode(msg.arbitration_id, bytes(msg.data)).int("FRESHNESS"))
            if msg.arbitration_id == cc.frame_id("RADAR_CFG_ACK"):
                out.append(cc.decode(msg.arbitration_id, bytes(msg.data)))
        return out

    def transact(self, name: str, signals: dict[str, float]) -> cc.AckReason:
        """Send until acked OK (at most 4 tries); the last reason."""
        reason = cc.AckReason.NONE
        for _ in range(4):
            c = self.counter.next()
            arb, payload = cc.encode(name, signals, c)
            self.emu.handle(arb, payload)
            if not (name == "RADAR_CMD" and signals["CMD"] == cc.Command.SYNC):
                self.emu.handle(*secoc.authenticator(KEY, arb, payload, c, self.fv.next()))
            mine = [
                a
                for a in self.acks()
                if a.int("ACKED_MSG") == cc.AckedMsg[name] and a.int("CFG_COUNTER_ECHO") == c
            ]
            assert mine, f"{name} counter {c} got no ack"
            reason = cc.AckReason(mine[-1].int("REASON"))
            if reason == cc.AckReason.NONE:
                return reason
            assert reason == cc.AckReason.BAD_COUNTER, reason  # only junk can cause a refusal
        return reason


@given(st.lists(st.lists(junk(HOST_IDS + IDS), max_size=3), min_size=7, max_size=7))
@SETTINGS
def test_authenticating_radar_handles_every_good_frame(
    junk_runs: list[list[tuple[int, bytes]]],
) -> None:
    channel = f"fuzz-{uuid.uuid4().hex}"
    radar_bus = can.Bus(interface="virtual", channel=channel)
    host_bus = can.Bus(interface="virtual", channel=channel)
    try:
        emu = RadarEmulator(radar_bus, MINI, NullStreamer(), key=KEY)
        host = Host(emu, host_bus)
        rx = [0, 5, 10, 15]
        chan = {"PROFILE_ID": MINI.profile_id, "RX_EN_MASK": mask_of(rx), "TX_EN_MASK": 0xFFF}
        good = [
            ("RADAR_CMD", {"CMD": cc.Command.STOP}),
            ("RADAR_CFG_CHANNELS", chan),
            *[("RADAR_CFG_PROFILE", p) for p in cc.profile_pages(MINI)],
            ("RADAR_CMD", {"CMD": cc.Command.APPLY}),
        ]
        assert host.transact("RADAR_CMD", {"CMD": cc.Command.SYNC}) == cc.AckReason.NONE
        for run, (name, signals) in zip(junk_runs, good, strict=False):
            for arb, data in run:
                emu.handle(arb, data)  # must never raise
                emu.poll(0.0)
                assert emu.rx_mask in (0xFFFF, mask_of(rx))  # junk configures nothing
            host.acks()
            reason = host.transact(name, signals)
            assert reason == cc.AckReason.NONE, (name, reason)
        assert emu.state == cc.RadarState.CONFIGURED and emu.rx_mask == mask_of(rx)
    finally:
        radar_bus.shutdown()
        host_bus.shutdown()


@given(st.lists(st.tuples(junk(HOST_IDS + IDS), st.booleans()), max_size=40))
@SETTINGS
def test_radar_without_authentication_answers_every_good_frame(
    frames: list[tuple[tuple[int, bytes], bool]],
) -> None:
    # Without SecOC a junk frame with a valid CRC may act (that is what SecOC is for), but the
    # node never raises and every good frame still gets its ack.
    channel = f"fuzz-{uuid.uuid4().hex}"
    radar_bus = can.Bus(interface="virtual", channel=channel)
    host_bus = can.Bus(interface="virtual", channel=channel)
    try:
        emu = RadarEmulator(radar_bus, MINI, NullStreamer())
        counter = cc.RollingCounter()
        for (arb, data), then_good in frames:
            emu.handle(arb, data)
            emu.poll(0.0)
            if not then_good:
                continue
            while host_bus.recv(0.0) is not None:
                pass
            c = counter.next()
            emu.handle(*cc.encode("RADAR_CMD", {"CMD": cc.Command.STOP}, c))
            acks = []
            while (msg := host_bus.recv(0.0)) is not None:
                if msg.arbitration_id == cc.frame_id("RADAR_CFG_ACK"):
                    acks.append(cc.decode(msg.arbitration_id, bytes(msg.data)))
            assert [a.int("CFG_COUNTER_ECHO") for a in acks] == [c]
    finally:
        radar_bus.shutdown()
        host_bus.shutdown()
