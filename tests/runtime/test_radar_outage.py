"""A whole run (``runtime.session.run``) while the radar goes away (issue 9 item 4).

The radar is powered off (no CAN answers, no heartbeat, no ADC) for a while: within the
outage budget the run re-configures it when it comes back and the stream resumes; past the
budget the run ends with a clear `RadarOutageError`, its stats still written.
"""

from __future__ import annotations

import json
import threading
from collections.abc import Iterator
from pathlib import Path

import pytest
from emulated_radar import Radar, emulated_radar

from deeperradar.hwconfig import load_profile, secoc
from deeperradar.hwconfig.errors import RadarOutageError
from deeperradar.runtime.config import RuntimeConfig
from deeperradar.runtime.session import run

MINI = load_profile("mini")
KEY = secoc.SecOcKey(bytes(range(1, 17)))


def power(radar: Radar, on: bool) -> None:
    """Off: silent on CAN and UDP. On: answers again (the host must re-configure it)."""
    radar.emu.faults.drop_all_status = radar.emu.faults.never_ack = not on
    if not on:
        radar.streamer.stop()


@pytest.fixture
def radar() -> Iterator[Radar]:
    with emulated_radar(key=KEY) as running:
        yield running


def _config(radar: Radar, tmp_path: Path, frames: int, budget_s: float) -> RuntimeConfig:
    return RuntimeConfig(
        profile="mini",
        rx=(0, 3, 6, 9),
        can_channel=radar.channel,
        can_key=KEY,
        udp_port=radar.port,
        frames=frames,
        outage_budget_s=budget_s,
        stats_json=tmp_path / "stats.json",
    )


def test_run_rides_out_an_outage_within_the_budget(radar: Radar, tmp_path: Path) -> None:
    off = threading.Timer(0.6, power, (radar, False))
    on = threading.Timer(1.8, power, (radar, True))  # 1.2 s away: the old limit was ~0.7 s
    off.start()
    on.start()
    try:
        report = run(_config(radar, tmp_path, frames=20, budget_s=5.0))
    finally:
        off.cancel()
        on.cancel()
    assert report.error is None, report.error
    assert report.stats.delivered == 20
    events = report.summary["link_events"]
    assert any(e.startswith("radar unreachable") for e in events), events
    assert any(e.startswith("radar back: re-configured after") for e in events), events
    assert radar.emu.rx_mask == 0b10_0100_1001  # re-configured (and stopped at the end)


def test_run_past_the_outage_budget_is_a_clear_error(radar: Radar, tmp_path: Path) -> None:
    off = threading.Timer(0.5, power, (radar, False))
    off.start()
    try:
        report = run(_config(radar, tmp_path, frames=1000, budget_s=0.8))
    finally:
        off.cancel()
    assert isinstance(report.error, RadarOutageError), report.error
    assert "past the outage budget of 0.8 s" in str(report.error)
    assert report.exit_code == 2 and report.stats.delivered > 0
    stats = json.loads((tmp_path / "stats.json").read_text())
    assert "past the outage budget" in stats["error"]
