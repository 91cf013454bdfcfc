"""A recorded CAN log read back with the radar DBC, and a log whose time never steps back."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import can
import pytest

from deeperradar.hwconfig import can_codec as cc
from deeperradar.runtime.can_bus import TrafficLog, read_log
from deeperradar.runtime.can_decode import decode_frame, decode_log, table
from deeperradar.runtime.cli_can_decode import main

T0 = 1_700_000_000.0


def _frame(name: str, signals: dict[str, int], counter: int, t: float) -> can.Message:
    ident, data = cc.encode(name, signals, counter)
    return can.Message(timestamp=t, arbitration_id=ident, data=data, is_extended_id=False)


def _status(counter: int, t: float, state: int = cc.RadarState.RUNNING) -> can.Message:
    return _frame(
        "RADAR_STATUS",
        {k: 0 for k in cc.message("RADAR_STATUS").signal_tree if k not in _ROLES}
        | {"STATE": int(state)},
        counter,
        t,
    )


_ROLES = {"RADAR_STATUS_CRC", "RADAR_STATUS_COUNTER"}


@pytest.mark.parametrize("suffix", [".asc", ".blf", ".csv"])
def test_a_log_never_steps_back_in_time(tmp_path: Path, suffix: str) -> None:
    # the sender stamps a frame before it goes out, the reader when the bus saw it: the two
    # threads can hand them to the log out of order
    stamps = [T0 + 0.010, T0 + 0.005, T0 + 0.020, T0 + 0.001, T0 + 0.030]
    assert sorted(stamps) != stamps  # what goes in does step back
    path = tmp_path / f"can{suffix}"
    with TrafficLog(path) as log:
        for i, t in enumerate(stamps):
            (log.sent if i % 2 else log.received)(_status(i, t))
    back = read_log(path)
    times = [m.timestamp for m in back]
    assert len(back) == len(stamps)
    assert all(b >= a for a, b in zip(times, times[1:], strict=False)), times
    assert times[-1] - times[0] == pytest.approx(0.020, abs=1e-5)  # no absolute-time jump
    assert [m.data for m in back] == [_status(i, t).data for i, t in enumerate(stamps)]


def test_a_frame_decodes_to_its_message_counter_signals_and_enum_names() -> None:
    msg = _status(5, T0, cc.RadarState.CONFIGURED)
    rec = decode_frame(0.25, "rx", msg.arbitration_id, msg.data)
    assert (rec.name, rec.counter, rec.error) == ("RADAR_STATUS", 5, None)
    assert rec.signals["STATE"] == int(cc.RadarState.CONFIGURED)
    assert rec.choices["STATE"] == "CONFIGURED"
    assert "RADAR_STATUS_CRC" not in rec.signals and "RADAR_STATUS_COUNTER" not in rec.signals


def test_a_refused_frame_keeps_its_bytes_and_says_why() -> None:
    msg = _status(1, T0)
    broken = bytes([msg.data[0] ^ 0xFF, *msg.data[1:]])
    rec = decode_frame(0.0, "rx", msg.arbitration_id, broken)
    assert rec.name is None and rec.data == broken and "CRC" in (rec.error or "")
    unknown = decode_frame(0.0, "rx", 0x7FF, b"\x01\x02")
    assert unknown.name is None and "not in the radar database" in (unknown.error or "")
    assert "0x7FF" in table([unknown]) and "01 02" in table([unknown])


def _log(tmp_path: Path) -> Path:
    path = tmp_path / "can.asc"
    with TrafficLog(path) as log:
        log.sent(_frame("RADAR_CMD", {"CMD": int(cc.Command.START)}, 3, T0))
        log.received(_status(0, T0 + 0.5))
    return path


def test_a_log_decodes_in_file_order_with_times_from_its_start(tmp_path: Path) -> None:
    records = list(decode_log(_log(tmp_path)))
    assert [(r.direction, r.name) for r in records] == [("tx", "RADAR_CMD"), ("rx", "RADAR_STATUS")]
    assert records[0].t_s == 0.0 and records[1].t_s == pytest.approx(0.5, abs=1e-5)
    assert records[0].choices["CMD"] == "START"


def test_the_command_writes_a_table_or_json_lines(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = _log(tmp_path)
    assert main([str(path)]) == 0
    text = capsys.readouterr().out
    assert "RADAR_CMD" in text and "CMD=START" in text and "STATE=RUNNING" in text
    out = tmp_path / "can.jsonl"
    assert main([str(path), "--json", "--name", "RADAR_STATUS", "--out", str(out)]) == 0
    (line,) = out.read_text().splitlines()
    doc = json.loads(line)
    assert doc["name"] == "RADAR_STATUS" and doc["choices"]["STATE"] == "RUNNING"


def test_bad_input_is_one_line_and_exit_2(tmp_path: Path) -> None:
    done = subprocess.run(
        [sys.executable, "-m", "deeperradar.runtime.cli_can_decode", str(tmp_path / "none.asc")],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert done.returncode == 2
    assert done.stderr.splitlines() == [
        f"deeperradar-can-decode: error: no CAN log at {tmp_path / 'none.asc'}"
    ]
