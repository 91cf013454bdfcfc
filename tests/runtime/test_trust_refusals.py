"""Issue 15.6: refusals that come before the radar is touched, each in one line.

A radar running another profile than the export's, ``--stats-json`` where nothing can be
written, a key file whose bytes are ambiguous, a mistyped ``--freshness-file``.
"""

from __future__ import annotations

from pathlib import Path

import pytest
from emulated_radar import emulated_radar
from export_fixture import write_fixture_export

from deeperradar.hwconfig import can_codec as cc
from deeperradar.hwconfig import load_profile, secoc
from deeperradar.hwconfig.emu.cli_emulator import main as emu_main
from deeperradar.hwconfig.emu.emulator import RadarEmulator
from deeperradar.hwconfig.errors import RadarRejectedError
from deeperradar.runtime.can_bus import read_log
from deeperradar.runtime.cli import main as run_main
from deeperradar.runtime.config import RuntimeConfig
from deeperradar.runtime.session import run

MINI = load_profile("mini")
RADIAL = load_profile("radial")
KEY = secoc.SecOcKey(bytes.fromhex("0f0e0d0c0b0a09080706050403020100"))


@pytest.mark.parametrize("key", [None, KEY], ids=["no-auth", "secoc"])
def test_export_for_another_profile_is_refused_before_any_state_change(
    tmp_path: Path, key: secoc.SecOcKey | None
) -> None:
    """A radial export against a radar that runs mini, run without --profile: the manifest's
    profile is used, the radar's answer to SYNC names its own, and the run stops there,
    before the STOP that would have halted the radar. No empty boxes file stays behind."""
    write_fixture_export(tmp_path / "export", RADIAL, (0, 3, 7))
    with emulated_radar(stream=False, key=key) as radar:
        _refused_for_its_profile(radar.emu, radar.channel, tmp_path, key)


def _refused_for_its_profile(
    emu: RadarEmulator, channel: str, tmp_path: Path, key: secoc.SecOcKey | None
) -> None:
    config = RuntimeConfig(
        export=tmp_path / "export",
        allow_unsigned=True,
        can_channel=channel,
        can_key=key,
        udp_port=0,
        frames=1,
        boxes_out=tmp_path / "boxes.jsonl",
        can_log=tmp_path / "can.asc",
    )
    report = run(config)
    assert isinstance(report.error, RadarRejectedError), report.error
    assert "the radar runs profile id 2" in str(report.error), report.error
    assert emu.state == cc.RadarState.IDLE and emu.rejected == {}
    sent = [
        cc.decode(m.arbitration_id, bytes(m.data))
        for m in read_log(tmp_path / "can.asc")
        if m.arbitration_id == cc.frame_id("RADAR_CMD")
    ]
    assert sent and {cc.Command(f.int("CMD")) for f in sent} == {cc.Command.SYNC}
    assert not (tmp_path / "boxes.jsonl").exists()  # a rerun is not blocked
    (tmp_path / "can.asc").unlink()
    assert "profile id" in str(run(config).error)


@pytest.mark.parametrize("target", ["/proc/deeperradar-stats.json", "readonly"])
def test_stats_json_where_nothing_can_be_written_is_one_line_exit_2(
    tmp_path: Path, target: str, capsys: pytest.CaptureFixture[str]
) -> None:
    if target == "readonly":
        ro = tmp_path / "ro"
        ro.mkdir()
        ro.chmod(0o500)  # root ignores this; /proc covers root (writes there always fail)
        target = str(ro / "stats.json")
    rc = run_main(
        ["--emulate", "--profile", "mini", "--udp-port", "0", "--frames", "1"]
        + ["--stats-json", target]
    )
    out, err = capsys.readouterr()
    if target.endswith("ro/stats.json") and rc == 0:
        pytest.skip("running as root: a mode-500 directory is writable")
    assert rc == 2 and "configured" not in out  # refused before the radar was touched
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "--stats-json" in lines[0] and "Traceback" not in err


def test_sixteen_ascii_bytes_key_file_is_refused(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    key_file = tmp_path / "key"
    key_file.write_bytes(b"0123456789abcdef")  # 16 hex digits: an 8-byte key, or raw bytes?
    key_file.chmod(0o600)
    rc = run_main(["--emulate", "--udp-port", "0", "--frames", "1", "--key-file", str(key_file)])
    err = capsys.readouterr().err
    assert rc == 2 and "ambiguous" in err and "32 hex digits" in err
    assert len(err.strip().splitlines()) == 1


def test_mistyped_freshness_file_is_refused(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    key_file = tmp_path / "key"
    secoc.write_key(key_file)
    real = tmp_path / "radar.fv"
    real.write_text("41\n")
    rc = emu_main(
        ["--no-adc", "--key-file", str(key_file), "--freshness-file", str(tmp_path / "radar.f")]
    )
    err = capsys.readouterr().err
    assert rc == 2 and "radar.f does not exist" in err and "Traceback" not in err
    assert real.read_text() == "41\n"
