"""A recorded CAN frame read back as the radar database names it: message, counter, signals.

``decode_frame`` is pure: an ``(arbitration_id, data)`` pair becomes a ``FrameRecord`` with
the DBC message name, its rolling counter and its physical signal values, and the names of
enumerated values (``COMMAND: "START"``); a frame the database refuses (unknown id, wrong
DLC, CRC or value) keeps its bytes and says why, so nothing of a log is lost. ``decode_log``
reads any log python-can reads (``can.asc`` of ``deeperradar-run --can-log``) through
``runtime.can_bus.read_log``; ``table`` renders records as text. The CAN topic of an MCAP
recording carries the same fields (``runtime.mcap_sink``).
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from deeperradar.hwconfig import can_codec as cc

from .can_bus import read_log


@dataclass(frozen=True)
class FrameRecord:
    """One logged frame: when, which way, its bytes, and what the database reads in them."""

    t_s: float  # seconds since the first frame of the log
    direction: str  # "tx" (this node sent it) or "rx"
    arbitration_id: int
    data: bytes
    name: str | None = None  # the DBC message; None when the frame was refused
    counter: int | None = None
    signals: dict[str, int | float] = field(default_factory=dict)
    choices: dict[str, str] = field(default_factory=dict)  # enumerated signals by name
    error: str | None = None  # why the database refused the frame

    def as_dict(self) -> dict[str, Any]:
        """JSON-able: the bytes as hex."""
        return {
            "t_s": self.t_s,
            "direction": self.direction,
            "id": self.arbitration_id,
            "data": self.data.hex(),
            "name": self.name,
            "counter": self.counter,
            "signals": dict(self.signals),
            "choices": dict(self.choices),
            "error": self.error,
        }


def decode_signals(arbitration_id: int, data: bytes) -> dict[str, Any]:
    """``name``, ``counter``, ``signals``, ``choices`` of a frame, or ``error`` (its reason)."""
    try:
        decoded = cc.decode(arbitration_id, data)
    except cc.CanFrameError as err:
        return {"name": None, "counter": None, "signals": {}, "choices": {}, "error": str(err)}
    message = cc.message(arbitration_id)
    choices = {}
    for sig in message.signals:
        if sig.choices and sig.name in decoded.signals:
            named = sig.choices.get(int(decoded.signals[sig.name]))
            if named is not None:
                choices[sig.name] = str(named)
    return {
        "name": decoded.name,
        "counter": decoded.counter,
        "signals": dict(decoded.signals),
        "choices": choices,
        "error": None,
    }


def decode_frame(
    t_s: float, direction: str, arbitration_id: int, data: bytes | bytearray
) -> FrameRecord:
    """The record of one frame (pure)."""
    raw = bytes(data)
    return FrameRecord(t_s, direction, arbitration_id, raw, **decode_signals(arbitration_id, raw))


def decode_log(path: str | Path) -> Iterator[FrameRecord]:
    """Every frame of a CAN log, in file order, decoded (``CanError`` if it cannot be read)."""
    messages = read_log(path)
    start = messages[0].timestamp if messages else 0.0
    for msg in messages:
        yield decode_frame(
            msg.timestamp - start, "rx" if msg.is_rx else "tx", msg.arbitration_id, msg.data
        )


def _value(v: int | float) -> str:
    return f"{v:g}" if isinstance(v, float) else str(v)


def table(records: Iterable[FrameRecord]) -> str:
    """One line per frame: time, direction, id, message, counter and ``SIGNAL=value`` pairs."""
    lines = [f"{'t (s)':>10}  dir  id     {'message':<20} ctr  signals"]
    for r in records:
        if r.name is None:
            what = f"{'?':<20} {'':>3}  {r.data.hex(' ')}  ({r.error})"
        else:
            pairs = " ".join(
                f"{k}={r.choices[k] if k in r.choices else _value(v)}" for k, v in r.signals.items()
            )
            what = f"{r.name:<20} {r.counter:>3}  {pairs}"
        lines.append(f"{r.t_s:10.6f}  {r.direction:<3}  0x{r.arbitration_id:03X}  {what}")
    return "\n".join(lines)
