"""``deeperradar-run`` against an authenticating radar: the key from a file, wrong or missing keys.

The emulated radar runs in this process on a ``virtual`` bus (its key loaded from the same
file the runtime is given); the runtime is driven through its CLI entry point.
"""

from __future__ import annotations

import json
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import can
import pytest
from emulated_radar import emulated_radar

from deeperradar.hwconfig import can_codec as cc
from deeperradar.hwconfig import load_profile, secoc
from deeperradar.hwconfig.can_options import open_bus
from deeperradar.hwconfig.emu.emulator import RadarEmulator
from deeperradar.runtime.cli import main

MINI = load_profile("mini")


@dataclass
class Radar:
    emu: RadarEmulator
    channel: str
    port: int
    key_file: Path
    key: secoc.SecOcKey


@pytest.fixture
def radar(tmp_path: Path) -> Iterator[Radar]:
    key_file = tmp_path / "radar.key"
    key = secoc.write_key(key_file)
    with emulated_radar(key=secoc.load_key(key_file)) as running:
        yield Radar(running.emu, running.channel, running.port, key_file, key)


def _run(radar: Radar, tmp_path: Path, *extra: str) -> tuple[int, dict[str, object]]:
    stats = tmp_path / "stats.json"
    code = main(
        [
            "--profile", "mini", "--rx", "0,3,6,9", "--can-interface", "virtual",
            "--can-channel", radar.channel, "--udp-port", str(radar.port), "--frames", "3",
            "--stats-json", str(stats), *extra,
        ]
    )  # fmt: skip
    return code, json.loads(stats.read_text()) if stats.exists() else {}


def test_key_from_a_file_configures_and_streams(
    radar: Radar, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    code, stats = _run(radar, tmp_path, "--key-file", str(radar.key_file))
    out = capsys.readouterr()
    assert code == 0, out.err
    assert stats["frames_delivered"] == 3
    assert radar.emu.rejected == {}
    assert f"SecOC key {radar.key.fingerprint}" in out.out  # both ends hold the same key
    hex_key = radar.key_file.read_text().strip()
    assert hex_key not in out.out + out.err + json.dumps(stats)


def test_key_from_the_environment(
    radar: Radar, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv(secoc.KEY_ENV, radar.key_file.read_text().strip())
    code, stats = _run(radar, tmp_path)
    assert code == 0 and stats["frames_delivered"] == 3


def test_wrong_key_is_a_clear_error_and_changes_nothing(
    radar: Radar, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    wrong = tmp_path / "wrong.key"
    secoc.write_key(wrong)
    code, _ = _run(radar, tmp_path, "--key-file", str(wrong))
    err = capsys.readouterr().err
    assert code != 0 and "Traceback" not in err
    assert "BAD_MAC (the radar's SecOC key differs from this host's)" in err
    assert radar.emu.rx_mask == 0xFFFF and radar.emu.state == cc.RadarState.IDLE


def test_no_auth_against_an_authenticating_radar(
    radar: Radar, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    code, _ = _run(radar, tmp_path, "--no-auth")
    err = capsys.readouterr().err
    assert code != 0 and "AUTH_MISSING" in err and "--key-file" in err
    assert radar.emu.state == cc.RadarState.IDLE


def test_no_key_at_all_says_how_to_give_one(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.delenv(secoc.KEY_ENV, raising=False)
    code = main(["--profile", "mini", "--frames", "1"])
    err = capsys.readouterr().err
    assert code == 2 and "Traceback" not in err and len(err.strip().splitlines()) == 1
    assert "no SecOC key: give --key-file PATH or set $DEEPERRADAR_CAN_KEY" in err


def test_rejected_can_frames_reach_the_stats(
    radar: Radar, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    # Issue 9 item 9: rejected frames were counted inside the link but never reported.
    values = {
        "STATE": cc.RadarState.IDLE,
        "RX_ACTIVE_MASK": 0xFFFF,
        "TX_ACTIVE_MASK": 0xFFF,
        "CFG_COUNTER_ECHO": 0,
        "FRAME_COUNTER": 0,
        "ERROR_CODE": 0,
    }
    arb, data = cc.encode("RADAR_STATUS", values, 0)

    def spoof() -> None:
        # Once the radar runs, the host is configured and listening (a fixed delay was lost
        # on a loaded machine, where configuring took longer than it).
        deadline = time.monotonic() + 30.0
        while radar.emu.state != cc.RadarState.RUNNING and time.monotonic() < deadline:
            time.sleep(0.005)
        bus = open_bus("virtual", radar.channel)
        for bad in (bytes([data[0] ^ 1]) + data[1:], bytes([data[0] ^ 2]) + data[1:], data[:5]):
            bus.send(can.Message(arbitration_id=arb, data=bad, is_extended_id=False))
        bus.shutdown()

    sender = threading.Thread(target=spoof, daemon=True)
    sender.start()
    code, stats = _run(radar, tmp_path, "--key-file", str(radar.key_file), "--frames", "8")
    sender.join(timeout=30.0)
    out = capsys.readouterr().out
    assert code == 0
    assert stats["can_rejected"] == {"BAD_CRC": 2, "BAD_DLC": 1}
    assert "CAN frames rejected: BAD_CRC" in out


def test_a_deleted_host_freshness_file_is_a_reported_event(
    radar: Radar, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Issue 24.6: deleting the host's freshness file was silent; now the run reports it and
    goes on above the value it had used."""
    from deeperradar.hwconfig.freshness_store import host_store

    monkeypatch.setenv("DEEPERRADAR_STATE_DIR", str(tmp_path / "state"))
    code, stats = _run(radar, tmp_path, "--key-file", str(radar.key_file))
    assert code == 0 and not any("freshness loss" in e for e in stats["events"])
    store = host_store(radar.key)
    used = store.load()
    assert used > 0
    store.path.unlink()
    code, stats = _run(radar, tmp_path, "--key-file", str(radar.key_file))
    assert code == 0, stats
    losses = [e for e in stats["events"] if "freshness loss" in e]
    assert len(losses) == 1 and "was deleted" in losses[0] and f"says {used}" in losses[0]
    assert host_store(radar.key).load() > used
