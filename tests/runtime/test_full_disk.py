"""A full disk, for real: a 160 KiB tmpfs under every output of ``deeperradar-run``.

Whatever fills up (the replay recording, the CAN log, the bring-up maps, the stats file),
the run ends with one clear error line and a non-zero exit, and no file is left under its
real name half written: a recording is either whole frames plus a valid index, or no index.
"""

from __future__ import annotations

import json
import os
import subprocess
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from deeperradar.hwconfig import load_profile
from deeperradar.hwconfig.adc import frame_nbytes
from deeperradar.hwconfig.emu.adc_sources import ReplaySource, ReplayWriter, SimulatedSource
from deeperradar.hwconfig.errors import FrameError
from deeperradar.runtime.cli import main as run_main

pytestmark = pytest.mark.tmpfs
MINI = load_profile("mini")
RX = (5, 6)


@pytest.fixture
def disk(tmp_path: Path) -> Iterator[Path]:
    """A mounted 160 KiB tmpfs: room for two frames of 2 Rx (64 KiB each), not three."""
    if os.name != "posix" or os.geteuid() != 0:
        pytest.skip("needs root to mount a tmpfs")
    where = tmp_path / "disk"
    where.mkdir()
    try:
        subprocess.run(
            ["mount", "-t", "tmpfs", "-o", "size=160k", "tmpfs", str(where)],
            check=True,
            capture_output=True,
            timeout=10,
        )
    except (OSError, subprocess.CalledProcessError, subprocess.TimeoutExpired) as err:
        pytest.skip(f"cannot mount a tmpfs here: {err}")
    try:
        yield where
    finally:
        subprocess.run(["umount", "-l", str(where)], capture_output=True, timeout=10)


def _fill(disk: Path, leave: int = 0) -> None:
    """Fill the disk up to ``leave`` bytes of free space."""
    with open(disk / "filler", "wb") as f:
        while True:
            st = os.statvfs(disk)
            free = st.f_bavail * st.f_frsize - leave
            if free <= 0:
                break
            try:
                f.write(b"\0" * min(free, 4096))
                f.flush()
            except OSError:
                break


def _run(capsys: pytest.CaptureFixture[str], *args: str) -> tuple[int, str]:
    code = run_main(["--emulate", "--udp-port", "0", "--rx", "5,6", *args])
    _, err = capsys.readouterr()
    return code, err


def _error_line(err: str) -> str:
    lines = [ln for ln in err.splitlines() if ln.startswith("deeperradar-run: error:")]
    assert len(lines) == 1 and "Traceback" not in err, err
    return lines[0]


def test_replay_writer_on_a_full_disk_names_no_partial_file(disk: Path) -> None:
    frame = SimulatedSource(MINI).frame(0, RX, tuple(range(12)))
    writer = ReplayWriter(disk / "rec", MINI, rx=RX)
    writer.append(frame)  # 64 KiB each: two fit
    writer.append(frame)
    with pytest.raises(FrameError, match="No space left"):
        writer.append(frame)  # the third does not
    _fill(disk)
    with pytest.raises(FrameError, match="cannot write replay index"):
        writer.close()
    names = sorted(p.name for p in (disk / "rec").iterdir())
    assert names == ["frame_000000.bin", "frame_000001.bin"]  # no 0-byte index, no partial
    assert (disk / "rec" / "frame_000001.bin").read_bytes() == frame


def test_record_onto_a_full_disk(
    disk: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    stats = tmp_path / "stats.json"
    code, err = _run(
        capsys, "--frames", "6", "--record", str(disk / "rec"), "--stats-json", str(stats)
    )
    assert code == 2 and "No space left" in _error_line(err)
    rec = disk / "rec"
    assert not [p for p in rec.iterdir() if p.name.startswith(".")]  # no temporary left
    for f in rec.glob("frame_*.bin"):
        assert f.stat().st_size == frame_nbytes(MINI, len(RX)), f  # every named frame is whole
    if (rec / "index.json").exists():  # written if it fitted: then it is valid and complete
        replay = ReplaySource(rec, MINI)
        assert sorted(p.name for p in replay.files) == sorted(p.name for p in rec.glob("frame_*"))
    saved = json.loads(stats.read_text())
    assert saved["error"] and "radar stopped" in saved["events"]


def test_can_log_onto_a_full_disk_fails_the_run(
    disk: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    _fill(disk)
    stats = tmp_path / "stats.json"
    code, err = _run(
        capsys, "--frames", "2", "--can-log", str(disk / "can.asc"), "--stats-json", str(stats)
    )
    line = _error_line(err)
    assert code == 2 and "CAN log" in line and "No space left" in line
    assert json.loads(stats.read_text())["error"] == line.removeprefix("deeperradar-run: error: ")


def test_bringup_onto_a_full_disk(
    disk: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    _fill(disk, leave=8192)  # room for the directory, not for a map
    stats = tmp_path / "stats.json"
    code, err = _run(
        capsys, "--frames", "3", "--bringup-out", str(disk / "b"), "--stats-json", str(stats)
    )
    line = _error_line(err)
    assert code == 2 and "cannot write" in line and "No space left" in line
    left = sorted(p.name for p in (disk / "b").iterdir())
    assert all(not n.startswith(".") for n in left), left  # no temporary left behind
    for name in left:  # whatever is named is whole
        if name.endswith(".npz"):
            with np.load(disk / "b" / name) as z:
                assert z["ra"].shape == (MINI.n_angle, MINI.n_range)
    assert json.loads(stats.read_text())["error"]


def test_stats_json_onto_a_full_disk(disk: Path, capsys: pytest.CaptureFixture[str]) -> None:
    _fill(disk)
    code, err = _run(capsys, "--frames", "2", "--stats-json", str(disk / "stats.json"))
    line = _error_line(err)
    assert code == 2 and "stats.json" in line and "No space left" in line
    assert not (disk / "stats.json").exists() and not list(disk.glob(".stats*"))
