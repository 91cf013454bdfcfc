"""Reading a run's CAN log back (python-can's ASC reader): what the host pushed, what the
radar reported. Shared by the end-to-end tests of the runtime, the export and the netns link."""

from __future__ import annotations

from pathlib import Path

from deeperradar.hwconfig import can_codec as cc
from deeperradar.runtime.can_bus import read_log


def pushed(log: Path, signal: str) -> list[int]:
    """``signal`` (e.g. RX_EN_MASK, TX_EN_MASK) of every RADAR_CFG_CHANNELS the host sent."""
    return [
        cc.decode(m.arbitration_id, bytes(m.data)).int(signal)
        for m in read_log(log)
        if m.arbitration_id == cc.frame_id("RADAR_CFG_CHANNELS") and not m.is_rx
    ]


def reported_while_running(log: Path, signal: str) -> list[int]:
    """``signal`` (e.g. TX_ACTIVE_MASK) of every RADAR_STATUS received in state RUNNING."""
    status = [
        cc.decode(m.arbitration_id, bytes(m.data))
        for m in read_log(log)
        if m.arbitration_id == cc.frame_id("RADAR_STATUS") and m.is_rx
    ]
    return [s.int(signal) for s in status if s.int("STATE") == cc.RadarState.RUNNING]
