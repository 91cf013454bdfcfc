"""``RuntimeConfig`` checks and ``session.run(config)`` in-process against the emulated radar."""

from __future__ import annotations

import dataclasses
import json
import threading
from pathlib import Path

import can
import numpy as np
import pytest

from deeperradar.hwconfig import can_codec as cc
from deeperradar.hwconfig import load_profile
from deeperradar.hwconfig.emu.adc_sources import SimulatedSource, write_replay
from deeperradar.hwconfig.errors import ConfigError
from deeperradar.runtime.can_bus import read_log
from deeperradar.runtime.config import EmulateConfig, RuntimeConfig
from deeperradar.runtime.session import run

MINI = load_profile("mini")


def _config(tmp: Path, **kw: object) -> RuntimeConfig:
    base = RuntimeConfig(
        rx=(0, 4, 8),
        udp_port=0,
        can_channel=f"session-{tmp.name}",
        emulate=EmulateConfig(),
        stats_json=tmp / "stats.json",
        can_log=tmp / "can.asc",
    )
    return dataclasses.replace(base, **kw)


@pytest.mark.parametrize(
    ("kw", "needle"),
    [
        ({"frames": 0}, "--frames must be >= 1"),
        ({"duration_s": -1.0}, "--duration must be positive"),
        ({"duration_s": float("nan")}, "--duration must be positive"),
        ({"frames": 2, "duration_s": 1.0}, "not both"),
        ({"rx": (1,), "channels": Path("c.json")}, "not both"),
        ({"retries": -1}, "--retries"),
        ({"queue_size": 0}, "--queue-size"),
        ({"udp_port": 70000}, "--udp-port"),
        ({"fft_threads": 0}, "--fft-threads"),
        ({"ort_threads": 0}, "--ort-threads"),
        ({"stall_budget_s": 0.0}, "--stall-budget"),
        ({"emulate": "drop"}, "--emulate-drop"),
    ],
)
def test_config_rejects_bad_values(kw: dict[str, object], needle: str) -> None:
    with pytest.raises(ConfigError, match=needle):
        if kw.get("emulate") == "drop":
            EmulateConfig(drop=1.5)
        else:
            RuntimeConfig(**kw)  # type: ignore[arg-type]


def test_config_is_frozen_and_resolves_the_bus_channel() -> None:
    config = RuntimeConfig(can_interface="udp_multicast")
    assert config.bus_channel == "239.74.163.2"
    with pytest.raises(dataclasses.FrozenInstanceError):
        config.frames = 3  # type: ignore[misc]


def test_run_delivers_frames_then_stops_the_radar(tmp_path: Path) -> None:
    report = run(_config(tmp_path, frames=3))
    assert report.error is None and report.exit_code == 0 and report.stopped_by == "frames"
    assert report.stats.delivered == 3 and "radar stopped" in report.summary["events"]
    saved = json.loads((tmp_path / "stats.json").read_text())
    assert saved["frames_delivered"] == 3 and saved["error"] is None
    assert saved["config"]["rx"] == [0, 4, 8] and saved["can_rejected"] == {}
    assert _last_command(tmp_path / "can.asc") == cc.Command.STOP


def test_bad_output_paths_fail_before_the_radar_is_touched(tmp_path: Path) -> None:
    not_a_dir = tmp_path / "file"
    not_a_dir.write_text("x")
    for kw, needle in (
        ({"stats_json": tmp_path / "missing" / "s.json"}, "does not exist"),
        ({"bringup_out": not_a_dir}, "is not a directory"),
        ({"can_log": tmp_path}, "is a directory"),
    ):
        report = run(_config(tmp_path, frames=1, **kw))
        assert report.exit_code == 2 and needle in str(report.error), report.error
        assert report.stats.delivered == 0 and report.summary["config"] is None


def _last_command(path: Path) -> int:
    msg_id = cc.frame_id("RADAR_CMD")
    sent = [m for m in read_log(path) if m.arbitration_id == msg_id and not m.is_rx]
    return int(cc.decode(msg_id, bytes(sent[-1].data)).signals["CMD"])


def test_failure_after_start_still_stops_the_radar_and_writes_the_record(tmp_path: Path) -> None:
    """The radar streams two good frames, then its source dies: the run ends with an error,
    and still the radar gets STOP and the stats, --stats-json and bringup.json are written."""
    rx = (0, 1)
    sim = SimulatedSource(MINI, seed=0)
    frames = [sim.frame(i, rx, tuple(range(12))) for i in range(10)]
    rec = write_replay(tmp_path / "rec", MINI, frames, rx)
    for i in range(2, 10):
        (rec / f"frame_{i:06d}.bin").write_bytes(b"")  # unreadable: the streamer gives up
    out = tmp_path / "bringup"
    config = _config(
        tmp_path,
        rx=rx,
        frames=50,
        stall_budget_s=0.8,
        bringup_out=out,
        emulate=EmulateConfig(replay=rec),
    )
    report = run(config)
    assert report.error is not None and report.exit_code == 2 and report.stopped_by == "error"
    assert report.stats.delivered == 2 and "radar stopped" in report.summary["events"]
    saved = json.loads((tmp_path / "stats.json").read_text())
    assert saved["frames_delivered"] == 2 and saved["error"] == str(report.error)
    bringup = json.loads((out / "bringup.json").read_text())
    assert bringup["frames_written"] == 2 and bringup["run"]["error"] == str(report.error)
    assert _last_command(tmp_path / "can.asc") == cc.Command.STOP


def test_rejected_can_frames_reach_the_stats(tmp_path: Path) -> None:
    """Damaged RADAR_STATUS frames on the bus: counted by reason in the stats and the JSON."""
    channel = f"session-{tmp_path.name}"
    stop = threading.Event()

    def inject() -> None:
        status_id = cc.frame_id("RADAR_STATUS")
        rng = np.random.default_rng(3)
        with can.Bus(interface="virtual", channel=channel) as bus:
            while not stop.wait(0.03):
                bus.send(
                    can.Message(arbitration_id=status_id, data=b"\x01\x02", is_extended_id=False)
                )
                junk = rng.integers(0, 256, 8, dtype=np.uint8).tobytes()
                bus.send(can.Message(arbitration_id=status_id, data=junk, is_extended_id=False))

    thread = threading.Thread(target=inject, daemon=True)
    thread.start()
    try:
        report = run(_config(tmp_path, duration_s=1.0))
    finally:
        stop.set()
        thread.join()
    assert report.error is None, report.error
    saved = json.loads((tmp_path / "stats.json").read_text())
    rejected = saved["can_rejected"]
    assert rejected.get("BAD_DLC", 0) >= 3 and rejected.get("BAD_CRC", 0) >= 3, rejected
    assert "CAN frames rejected: BAD_DLC" in report.stats.table()
