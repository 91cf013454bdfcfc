"""The emulated radar's CAN node: configuration, rejections with reasons, status, faults."""

from __future__ import annotations

import time
import uuid
from collections.abc import Iterator
from pathlib import Path

import can
import pytest

from deeperradar.hwconfig import can_codec as cc
from deeperradar.hwconfig import load_profile, secoc
from deeperradar.hwconfig.emu.emulator import EmulatorFaults, NullStreamer, RadarEmulator

MINI = load_profile("mini")


class Recorder(NullStreamer):
    """A streamer that records what the emulator asks of it, with a settable frame count."""

    def __init__(self) -> None:
        super().__init__()
        self.frames = 0

    @property
    def frame_counter(self) -> int:
        return self.frames


class Host:
    """Sends host frames straight into the emulator and reads its answers off the bus."""

    def __init__(self, emu: RadarEmulator, bus: can.BusABC) -> None:
        self.emu, self.bus, self.counter = emu, bus, cc.RollingCounter()

    def send(self, name: str, signals: dict[str, float], counter: int | None = None) -> int:
        c = self.counter.next() if counter is None else counter
        self.emu.handle(*cc.encode(name, signals, c))
        return c

    def frames(self, name: str, wait: float = 0.2, first: bool = False) -> list[cc.Decoded]:
        """Frames ``name`` read within ``wait`` s (others are discarded); stop at one if first."""
        out, deadline = [], time.monotonic() + wait
        while (msg := self.bus.recv(max(0.0, deadline - time.monotonic()))) is not None:
            frame = cc.decode(msg.arbitration_id, bytes(msg.data))
            if frame.name == name:
                out.append(frame)
            if out and first:
                break
        return out

    def ack(self) -> cc.Decoded:
        acks = self.frames("RADAR_CFG_ACK", first=True)
        assert len(acks) == 1, "no RADAR_CFG_ACK"
        return acks[0]

    def status(self) -> cc.Decoded:
        statuses = self.frames("RADAR_STATUS", wait=0.05)
        assert statuses, "no RADAR_STATUS"
        return statuses[-1]

    def configure(
        self, rx_mask: int, tx_mask: int = 0xFFF, profile_id: int = 2
    ) -> list[cc.Decoded]:
        acks = []
        chan = {"PROFILE_ID": profile_id, "RX_EN_MASK": rx_mask, "TX_EN_MASK": tx_mask}
        for name, values in [
            ("RADAR_CMD", {"CMD": cc.Command.STOP}),
            ("RADAR_CFG_CHANNELS", chan),
            *[("RADAR_CFG_PROFILE", p) for p in cc.profile_pages(MINI)],
            ("RADAR_CMD", {"CMD": cc.Command.APPLY}),
        ]:
            self.send(name, values)
            acks.append(self.ack())
        return acks


@pytest.fixture
def node() -> Iterator[tuple[RadarEmulator, Recorder, Host]]:
    channel = f"emu-{uuid.uuid4().hex}"
    radar_bus = can.Bus(interface="virtual", channel=channel)
    host_bus = can.Bus(interface="virtual", channel=channel)
    rec = Recorder()
    emu = RadarEmulator(radar_bus, MINI, rec, heartbeat_s=0.02)
    yield emu, rec, Host(emu, host_bus)
    emu.stop()
    radar_bus.shutdown()
    host_bus.shutdown()


def reasons(acks: list[cc.Decoded]) -> list[str]:
    return [cc.AckReason(a.int("REASON")).name for a in acks]


def test_boots_with_default_configuration(node: tuple[RadarEmulator, Recorder, Host]) -> None:
    emu, rec, _ = node
    assert emu.state == cc.RadarState.IDLE
    assert emu.rx_mask == 0xFFFF and emu.tx_mask == 0xFFF
    assert rec.rx == tuple(range(16)) and not rec.running


def test_configure_apply_start(node: tuple[RadarEmulator, Recorder, Host]) -> None:
    emu, rec, host = node
    acks = host.configure(rx_mask=0b1000_0000_0010_0101)
    assert reasons(acks) == ["NONE"] * 6
    assert [a.int("ACKED_MSG") for a in acks] == [1, 2, 3, 3, 3, 1]
    assert [a.int("CFG_COUNTER_ECHO") for a in acks] == [0, 1, 2, 3, 4, 5]
    assert emu.state == cc.RadarState.CONFIGURED and rec.rx == (0, 2, 5, 15)
    status = host.status()  # sent at once on APPLY
    assert status.int("RX_ACTIVE_MASK") == 0x8025 and status.int("CFG_COUNTER_ECHO") == 1
    assert status.int("STATE") == cc.RadarState.CONFIGURED
    host.send("RADAR_CMD", {"CMD": cc.Command.START})
    assert host.ack().int("RESULT") == cc.AckResult.OK
    assert rec.running and emu.state == cc.RadarState.RUNNING
    assert host.status().int("STATE") == cc.RadarState.RUNNING
    host.send("RADAR_CMD", {"CMD": cc.Command.STOP})
    host.ack()
    assert not rec.running and emu.state == cc.RadarState.CONFIGURED


@pytest.mark.parametrize(
    ("rx_mask", "tx_mask", "profile_id", "reason"),
    [
        (0b0100, 0xFFF, 2, "RX_MASK_INVALID"),  # one Rx: no angle
        (0, 0xFFF, 2, "RX_MASK_INVALID"),
        (0b11, 0, 2, "TX_MASK_INVALID"),
        (0b11, 0xFFF, 1, "PROFILE_ID_MISMATCH"),
    ],
)
def test_rejects_invalid_channels(
    node: tuple[RadarEmulator, Recorder, Host],
    rx_mask: int,
    tx_mask: int,
    profile_id: int,
    reason: str,
) -> None:
    emu, rec, host = node
    acks = host.configure(rx_mask, tx_mask, profile_id)
    assert reasons(acks)[1] == reason
    assert acks[1].int("RESULT") == cc.AckResult.REJECTED
    assert reasons(acks)[-1] == "INCOMPLETE_CONFIG"  # APPLY without accepted channels
    assert rec.rx == tuple(range(16)) and emu.state == cc.RadarState.IDLE
    assert emu.error_code == cc.ErrorCode.CONFIG_REJECTED


def test_rejects_profile_of_another_radar(node: tuple[RadarEmulator, Recorder, Host]) -> None:
    _, _, host = node
    host.send("RADAR_CFG_PROFILE", cc.profile_pages(load_profile("radial"))[0])
    assert reasons([host.ack()]) == ["PROFILE_PARAM_MISMATCH"]


def test_rejects_configuration_while_running(node: tuple[RadarEmulator, Recorder, Host]) -> None:
    _, rec, host = node
    host.send("RADAR_CMD", {"CMD": cc.Command.START})  # runs the default configuration
    host.ack()
    assert rec.running
    host.send("RADAR_CFG_CHANNELS", {"PROFILE_ID": 2, "RX_EN_MASK": 3, "TX_EN_MASK": 1})
    assert reasons([host.ack()]) == ["WRONG_STATE"]


def test_frame_level_rejections(node: tuple[RadarEmulator, Recorder, Host]) -> None:
    emu, _, host = node
    arb, data = cc.encode("RADAR_CMD", {"CMD": cc.Command.STOP}, 6)
    emu.handle(arb, bytes([data[0] ^ 0xFF]) + data[1:])
    ack = host.ack()
    assert reasons([ack]) == ["BAD_CRC"] and ack.int("CFG_COUNTER_ECHO") == 6
    emu.handle(arb, data[:3])
    assert reasons([host.ack()]) == ["BAD_DLC"]
    emu.handle(arb, data)
    assert reasons([host.ack()]) == ["NONE"]
    emu.handle(arb, data)  # the same frame again: a duplicate, not a new command
    assert reasons([host.ack()]) == ["BAD_COUNTER"]
    emu.handle(0x7FF, b"\x00")  # someone else's frame: ignored, no ack
    assert host.frames("RADAR_CFG_ACK", wait=0.05) == []


def test_fault_refuse_and_never_ack(node: tuple[RadarEmulator, Recorder, Host]) -> None:
    emu, _, host = node
    emu.faults.refuse_all = True
    assert reasons(host.configure(0b11))[1] == "REFUSED"
    emu.faults = EmulatorFaults(never_ack=True)
    host.send("RADAR_CMD", {"CMD": cc.Command.STOP})
    assert host.frames("RADAR_CFG_ACK", wait=0.05) == []


def test_fault_applies_other_mask(node: tuple[RadarEmulator, Recorder, Host]) -> None:
    emu, rec, host = node
    emu.faults.apply_rx_mask = 0x00FF
    assert reasons(host.configure(0b11)) == ["NONE"] * 6
    assert rec.rx == tuple(range(8)) and host.status().int("RX_ACTIVE_MASK") == 0x00FF


def test_reboot_restores_defaults(node: tuple[RadarEmulator, Recorder, Host]) -> None:
    emu, rec, host = node
    host.configure(0b1010)
    host.send("RADAR_CMD", {"CMD": cc.Command.START})
    host.ack()
    emu.reboot()
    status = host.status()
    assert status.int("STATE") == cc.RadarState.IDLE and status.int("RX_ACTIVE_MASK") == 0xFFFF
    assert status.int("ERROR_CODE") == cc.ErrorCode.REBOOTED and status.counter == 0
    assert rec.rx == tuple(range(16)) and not rec.running and emu.reboots == 1


def test_heartbeat_is_periodic_and_can_be_dropped(
    node: tuple[RadarEmulator, Recorder, Host],
) -> None:
    emu, rec, host = node
    emu.start()
    beats = host.frames("RADAR_STATUS", wait=0.2)
    assert len(beats) >= 4  # 20 ms period over 200 ms, with a wide margin for a busy CPU
    counters = [b.counter for b in beats]
    assert all((b - a) % 16 == 1 for a, b in zip(counters, counters[1:], strict=False))
    emu.faults.drop_heartbeats = True
    time.sleep(0.05)
    host.frames("RADAR_STATUS", wait=0.0)
    assert host.frames("RADAR_STATUS", wait=0.15) == []


def test_reboot_hook_after_frames(node: tuple[RadarEmulator, Recorder, Host]) -> None:
    emu, rec, host = node
    host.configure(0b11)
    emu.faults.reboot_after_frames = 5
    rec.frames = 4
    emu.poll(0.0)
    assert emu.reboots == 0
    rec.frames = 5
    emu.poll(0.0)
    assert emu.reboots == 1 and emu.rx_mask == 0xFFFF and emu.faults.reboot_after_frames is None


def test_cli_rejects_bad_input(capsys: pytest.CaptureFixture[str]) -> None:
    from deeperradar.hwconfig.emu.cli_emulator import main

    assert main(["--profile", "no-such-profile", "--no-adc", "--no-auth"]) == 2
    assert "unknown profile" in capsys.readouterr().err
    assert main(["--can-interface", "no-such-interface", "--no-adc", "--no-auth"]) == 2
    assert "unknown CAN interface 'no-such-interface'" in capsys.readouterr().err
    # Authentication is on unless switched off: without a key, say how to give one.
    assert main(["--no-adc"]) == 2
    err = capsys.readouterr().err
    assert "no SecOC key: give --key-file PATH or set $DEEPERRADAR_CAN_KEY" in err
    assert "--no-auth" in err and "Traceback" not in err
    with pytest.raises(SystemExit):
        main(["--udp-dest", "localhost"])  # no port


def test_sync_restarts_the_host_counter_stream(node: tuple[RadarEmulator, Recorder, Host]) -> None:
    _, _, host = node
    host.configure(0b11)  # counters 0..5
    host.send("RADAR_CMD", {"CMD": cc.Command.STOP}, counter=14)  # a new host's stream
    assert reasons([host.ack()]) == ["BAD_COUNTER"]
    host.send("RADAR_CMD", {"CMD": cc.Command.SYNC}, counter=14)
    assert reasons([host.ack()]) == ["NONE"]
    host.send("RADAR_CMD", {"CMD": cc.Command.STOP}, counter=15)
    assert reasons([host.ack()]) == ["NONE"]
    assert host.frames("RADAR_FRESHNESS", wait=0.05) == []  # no SecOC: nothing to announce


def _auth_node() -> tuple[RadarEmulator, Recorder, Host, list[can.BusABC]]:
    channel = f"emu-auth-{uuid.uuid4().hex}"
    buses = [can.Bus(interface="virtual", channel=channel) for _ in range(2)]
    rec = Recorder()
    key = secoc.SecOcKey(bytes(16))
    emu = RadarEmulator(buses[0], MINI, rec, key=key, auth_timeout_s=0.03)
    return emu, rec, Host(emu, buses[1]), buses


def test_authenticating_radar_waits_for_the_authenticator() -> None:
    emu, rec, host, buses = _auth_node()
    try:
        c = host.send("RADAR_CMD", {"CMD": cc.Command.SYNC})
        announced = host.frames("RADAR_FRESHNESS", wait=0.05, first=True)
        assert [f.int("FRESHNESS") for f in announced] == [0]
        host.frames("RADAR_CFG_ACK", wait=0.0)
        c = host.send("RADAR_CMD", {"CMD": cc.Command.START})  # no RADAR_AUTH follows
        assert host.frames("RADAR_CFG_ACK", wait=0.0) == []  # still waiting for it
        time.sleep(0.05)
        emu.poll(0.0)
        ack = host.ack()
        assert (ack.int("CFG_COUNTER_ECHO"), reasons([ack])) == (c, ["AUTH_MISSING"])
        assert not rec.running and emu.rejected["AUTH_MISSING"] == 1
        # An authenticator with nothing to authenticate is refused too.
        arb, payload = cc.encode("RADAR_CMD", {"CMD": cc.Command.START}, 9)
        emu.handle(*secoc.authenticator(secoc.SecOcKey(bytes(16)), arb, payload, 9, 1))
        ack = host.ack()
        assert ack.int("ACKED_MSG") == cc.AckedMsg.RADAR_AUTH and reasons([ack]) == ["AUTH_ORPHAN"]
        # A good pair runs; the freshness state survives a reboot (non-volatile).
        c = host.counter.next()
        arb, payload = cc.encode("RADAR_CMD", {"CMD": cc.Command.START}, c)
        emu.handle(arb, payload)
        emu.handle(*secoc.authenticator(secoc.SecOcKey(bytes(16)), arb, payload, c, 1))
        assert reasons([host.ack()]) == ["NONE"] and rec.running
        emu.reboot()
        host.frames("RADAR_STATUS", wait=0.0)
        host.send("RADAR_CMD", {"CMD": cc.Command.SYNC})
        announced = host.frames("RADAR_FRESHNESS", wait=0.05, first=True)
        assert [f.int("FRESHNESS") for f in announced] == [1]
    finally:
        emu.stop()
        for bus in buses:
            bus.shutdown()


def test_cli_bad_freshness_file_is_a_clear_error(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from deeperradar.hwconfig.emu.cli_emulator import main

    bad = tmp_path / "fv"
    bad.write_text("not a number\n")
    key = tmp_path / "k"
    secoc.write_key(key)
    assert main(["--no-adc", "--key-file", str(key), "--freshness-file", str(bad)]) == 2
    err = capsys.readouterr().err
    assert "expected one integer" in err and "Traceback" not in err
