"""Bad input to ``deeperradar-run`` and ``deeperradar-radar-emu``: one clear line, non-zero exit.

Each case drives the CLI's ``main`` as a user would call it (in-process, so the cases stay
fast); one case runs the installed command to show that no traceback reaches the terminal.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from deeperradar.hwconfig import load_profile
from deeperradar.hwconfig.emu.adc_sources import SimulatedSource, write_replay
from deeperradar.hwconfig.emu.cli_emulator import main as emu_main
from deeperradar.runtime.cli import main as run_main

MINI = load_profile("mini")
NOT_UTF8 = b'name = "\xff\xfe"\n'


def _run(capsys: pytest.CaptureFixture[str], *args: str) -> tuple[int, str, str]:
    code = run_main(["--emulate", "--udp-port", "0", *args])
    out, err = capsys.readouterr()
    return code, out, err


def _replay(directory: Path, n: int = 3, rx: tuple[int, ...] = (0, 1)) -> Path:
    sim = SimulatedSource(MINI, seed=0)
    return write_replay(directory, MINI, [sim.frame(i, rx, tuple(range(12))) for i in range(n)], rx)


def _one_error_line(err: str, needle: str) -> None:
    lines = [ln for ln in err.splitlines() if "error" in ln.lower()]
    assert len(lines) == 1 and needle in lines[0], err
    assert "Traceback" not in err


def test_profile_that_is_not_utf8(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_bytes(NOT_UTF8)
    code, _, err = _run(capsys, "--profile", str(bad), "--frames", "1")
    assert code == 2
    _one_error_line(err, "cannot read profile")


def test_channels_file_that_is_not_utf8(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bad = tmp_path / "channels.json"
    bad.write_bytes(b'{"rx": "\xff"}')
    code, _, err = _run(capsys, "--channels", str(bad), "--frames", "1")
    assert code == 2
    _one_error_line(err, "cannot read --channels")


def test_replay_index_that_is_not_utf8(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    rec = _replay(tmp_path / "rec")
    (rec / "index.json").write_bytes(b'{"format": "\xff"}')
    code, _, err = _run(capsys, "--rx", "0,1", "--emulate-replay", str(rec), "--frames", "1")
    assert code == 2
    _one_error_line(err, "cannot read replay index")


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["--frames", "0"], "--frames must be >= 1"),
        (["--duration", "-1"], "--duration must be positive"),
        (["--frames", "1", "--stall-budget", "0"], "--stall-budget"),
        (["--frames", "1", "--fft-threads", "0"], "--fft-threads"),
    ],
)
def test_bad_numbers(capsys: pytest.CaptureFixture[str], args: list[str], needle: str) -> None:
    code, out, err = _run(capsys, *args)
    assert code == 2 and "configured" not in out  # refused before the radar is touched
    _one_error_line(err, needle)


def test_bad_output_paths(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    a_file = tmp_path / "a_file"
    a_file.write_text("x")
    for args, needle in (
        (["--bringup-out", str(a_file)], "is not a directory"),
        (["--stats-json", str(tmp_path / "missing" / "s.json")], "does not exist"),
    ):
        code, out, err = _run(capsys, "--frames", "1", *args)
        assert code == 2 and "configured" not in out, (args, err)
        _one_error_line(err, needle)


def test_no_frame_delivered_is_a_failure(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """Every datagram lost on the way: the radar runs, nothing arrives; the watchdog ends
    the run after its budget, the radar is stopped, the record says why; exit 1."""
    stats = tmp_path / "stats.json"
    code, out, err = _run(
        capsys,
        "--rx",
        "0,1",
        "--emulate-drop",
        "1",
        "--frames",
        "3",
        "--stall-budget",
        "0.8",
        "--stats-json",
        str(stats),
    )
    assert code == 1 and "configured" in out
    _one_error_line(err, "no frame delivered for")
    saved = json.loads(stats.read_text())
    assert saved["frames_delivered"] == 0 and "stall budget" in saved["error"]
    assert any(e.startswith("stream stalled") for e in saved["events"])
    assert "radar stopped" in saved["events"] and saved["stopped_by"] == "error"
    assert saved["drops"]["stalled"] >= 5  # the frame periods of silence, estimated


def test_emulator_rejects_bad_arguments(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    escaping = _replay(tmp_path / "rec")
    index = json.loads((escaping / "index.json").read_text())
    index["frames"][1] = "../../etc/passwd"
    (escaping / "index.json").write_text(json.dumps(index))
    for args, needle in (
        (["--heartbeat-ms", "0"], "--heartbeat-ms must be positive"),
        (["--heartbeat-ms", "nan"], "--heartbeat-ms must be positive"),
        (["--source", str(tmp_path / "nowhere")], "--source must be 'sim' or"),
        (["--source", str(escaping)], "file names inside the replay directory"),
    ):
        code = emu_main(["--no-auth", "--udp-dest", "127.0.0.1:9", *args])
        _, err = capsys.readouterr()
        assert code == 2, (args, err)
        assert needle in err and "Traceback" not in err and len(err.strip().splitlines()) == 1


def test_installed_command_prints_no_traceback(tmp_path: Path) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_bytes(NOT_UTF8)
    script = Path(sys.executable).with_name("deeperradar-run")
    cmd = [str(script)] if script.exists() else [sys.executable, "-m", "deeperradar.runtime.cli"]
    proc = subprocess.run(
        [*cmd, "--emulate", "--profile", str(bad), "--frames", "1"],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    assert proc.stderr.startswith("deeperradar-run: error: cannot read profile")
