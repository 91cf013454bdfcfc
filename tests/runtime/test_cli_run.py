"""``deeperradar-run --emulate`` end to end, as a user runs it: configure, stream, bring-up."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import can
import cantools
import numpy as np
import pytest

from deeperradar.hwconfig import can_codec as cc
from deeperradar.hwconfig import load_profile
from deeperradar.hwconfig.emu.adc_sources import ReplaySource, SimulatedSource
from deeperradar.runtime.can_bus import read_log

MINI = load_profile("mini")
DBC = Path(__file__).resolve().parents[2] / "hwconfig" / "radar.dbc"


def _command() -> list[str]:
    """The installed console script beside this interpreter, else the module."""
    script = Path(sys.executable).with_name("deeperradar-run")
    return [str(script)] if script.exists() else [sys.executable, "-m", "deeperradar.runtime.cli"]


def _run(
    tmp: Path, *args: str, timeout: float = 60.0
) -> tuple[subprocess.CompletedProcess[str], dict[str, Any]]:
    cmd = _command()
    stats = tmp / "stats.json"
    proc = subprocess.run(
        [
            *cmd,
            "--emulate",
            "--can-interface",
            "virtual",
            "--profile",
            "mini",
            "--udp-port",
            "0",
            "--stats-json",
            str(stats),
            *args,
        ],
        capture_output=True,
        text=True,
        timeout=timeout,
        check=False,
    )
    assert proc.returncode == 0, proc.stderr
    return proc, json.loads(stats.read_text())


def test_run_emulated_bringup_end_to_end(tmp_path: Path) -> None:
    rx = [0, 2, 5, 9]
    out, log = tmp_path / "bringup", tmp_path / "can.asc"
    proc, stats = _run(
        tmp_path,
        "--rx",
        ",".join(map(str, rx)),
        "--duration",
        "1.5",
        "--bringup-out",
        str(out),
        "--can-log",
        str(log),
    )
    assert "configured mini: rx=[0, 2, 5, 9]" in proc.stdout
    assert "latency p99" in proc.stdout and "frames delivered" in proc.stdout
    assert stats["frames_delivered"] >= 5
    bad = {k: v for k, v in stats["drops"].items() if v and k not in ("unconsumed",)}
    assert not bad or sum(bad.values()) <= 1, bad  # a loaded CI host may lose one frame

    maps = sorted(out.glob("ra_*.npz"))
    assert len(maps) == stats["frames_processed"] >= 5
    with np.load(maps[-1]) as z:
        assert z["ra"].shape == (MINI.n_angle, MINI.n_range) and z["ra"].dtype == np.float32
        assert list(z["rx"]) == rx and np.all(np.isfinite(z["ra"])) and z["ra"].max() > 0
    assert (out / "latest.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert json.loads((out / "bringup.json").read_text())["frames_written"] == len(maps)

    db = cantools.database.load_file(str(DBC))
    cfg = db.get_message_by_name("RADAR_CFG_CHANNELS")
    with can.LogReader(str(log)) as reader:
        pushed = [
            db.decode_message(m.arbitration_id, m.data)
            for m in reader
            if m.arbitration_id == cfg.frame_id
        ]
    assert pushed and all(p["RX_EN_MASK"] == sum(1 << r for r in rx) for p in pushed)


def test_run_survives_radar_reboot(tmp_path: Path) -> None:
    out = tmp_path / "bringup"
    _, stats = _run(
        tmp_path,
        "--rx",
        "1,3,4",
        "--duration",
        "2",
        "--emulate-reboot-after",
        "4",
        "--bringup-out",
        str(out),
    )
    assert any("configuration lost" in e for e in stats["link_events"]), stats
    counters = []
    for path in sorted(out.glob("ra_*.npz")):
        with np.load(path) as z:
            counters.append(int(z["frame_counter"]))
            assert list(z["rx"]) == [1, 3, 4]  # never a frame of the rebooted default set
    assert max(counters) >= 8, counters  # the stream resumed after the reboot at frame 4


def test_run_records_a_replay_that_streams_again(tmp_path: Path) -> None:
    """--record keeps the delivered frames byte-exact; --emulate-replay streams them again."""
    rx = (1, 4, 7)
    first, second = tmp_path / "first", tmp_path / "second"
    _, stats = _run(tmp_path, "--rx", "1,4,7", "--frames", "6", "--record", str(first))
    recorded = ReplaySource(first, MINI)
    assert recorded.rx == rx and len(recorded) == stats["frames_delivered"] == 6
    frames = [recorded.frame(i, rx, ()) for i in range(len(recorded))]
    # what the emulated radar synthesised (seed 0), frame counters from 0 on
    sim = SimulatedSource(MINI, seed=0)
    radar = [sim.frame(i, rx, tuple(range(MINI.n_tx))) for i in range(16)]
    assert all(f in radar for f in frames) and frames[0] != frames[1]

    _, stats2 = _run(
        tmp_path,
        "--rx",
        "4,7",  # a subset of the recorded Rx: the replay streams only those
        "--frames",
        "4",
        "--emulate-replay",
        str(first),
        "--record",
        str(second),
    )
    replayed = ReplaySource(second, MINI)
    assert replayed.rx == (4, 7) and len(replayed) == stats2["frames_delivered"] == 4
    subset = {recorded.frame(i, (4, 7), ()) for i in range(len(recorded))}
    assert all(replayed.frame(i, (4, 7), ()) in subset for i in range(len(replayed)))

    # a second recording into the same directory is refused before the radar starts
    before = sorted(p.name for p in first.iterdir())
    proc = subprocess.run(
        [*_command(), "--emulate", "--frames", "1", "--udp-port", "0", "--record", str(first)],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert proc.returncode == 2 and "already holds a replay" in proc.stderr
    assert sorted(p.name for p in first.iterdir()) == before


def test_run_without_rx_runs_the_whole_array(tmp_path: Path) -> None:
    _, stats = _run(tmp_path, "--frames", "2")
    assert stats["config"]["rx"] == list(range(MINI.n_rx)) and stats["frames_delivered"] == 2


def test_run_reports_bad_rx_clearly(tmp_path: Path) -> None:
    cmd = _command()
    proc = subprocess.run(
        [*cmd, "--emulate", "--rx", "3,1", "--frames", "1"],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert proc.returncode == 2 and "error" in proc.stderr and "ascending" in proc.stderr


def test_run_without_torch(tmp_path: Path) -> None:
    """The runtime's whole receive path runs with torch unimportable."""
    code = (
        "import sys; sys.modules['torch'] = None; "
        "from deeperradar.runtime.cli import main; "
        "sys.exit(main(sys.argv[1:]))"
    )
    stats = tmp_path / "stats.json"
    proc = subprocess.run(
        [
            sys.executable,
            "-c",
            code,
            "--emulate",
            "--rx",
            "2,7",
            "--frames",
            "3",
            "--udp-port",
            "0",
            "--bringup-out",
            str(tmp_path / "b"),
            "--stats-json",
            str(stats),
        ],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert proc.returncode == 0, proc.stderr
    assert json.loads(stats.read_text())["frames_delivered"] == 3
    assert "torch" not in proc.stderr


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_signal_ends_the_run_cleanly_with_its_record(tmp_path: Path, sig: int) -> None:
    """An open-ended run stopped by SIGTERM or SIGINT: radar stopped, every record written."""
    stats, out, log = tmp_path / "stats.json", tmp_path / "bringup", tmp_path / "can.asc"
    proc = subprocess.Popen(
        [
            *_command(),
            "--emulate",
            "--udp-port",
            "0",
            "--rx",
            "0,3",
            "--bringup-out",
            str(out),
            "--stats-json",
            str(stats),
            "--can-log",
            str(log),
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        assert proc.stdout is not None
        assert proc.stdout.readline().startswith("configured mini"), proc.stderr
        deadline = time.monotonic() + 30
        while not (out / "ra_000001.npz").exists() and time.monotonic() < deadline:
            time.sleep(0.05)
        proc.send_signal(sig)
        _, err = proc.communicate(timeout=30)
    finally:
        proc.kill()
    assert proc.returncode == 0, err
    saved = json.loads(stats.read_text())
    assert saved["stopped_by"] == f"signal {int(sig)}" and saved["error"] is None
    assert saved["frames_delivered"] >= 2 and "radar stopped" in saved["events"]
    assert (
        json.loads((out / "bringup.json").read_text())["run"]["stopped_by"] == saved["stopped_by"]
    )
    cmd_id = cc.frame_id("RADAR_CMD")
    sent = [m for m in read_log(log) if m.arbitration_id == cmd_id and not m.is_rx]
    assert cc.decode(cmd_id, bytes(sent[-1].data)).signals["CMD"] == cc.Command.STOP
