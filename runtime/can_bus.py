"""Opening a CAN bus and logging its traffic: the runtime's one place that touches python-can I/O.

`open_bus` (the project's one bus opener, `hwconfig.can_options.open_bus`, shared with the
emulated radar) takes python-can's usual triple (interface, channel, bitrate), e.g.
``("socketcan", "can0")`` on a vehicle, ``("virtual", "test")`` in tests or
``("udp_multicast", "239.74.163.2")`` between processes, and turns python-can's and the OS's
errors into the project's `CanError`. `TrafficLog` writes every frame the link sends or
receives in any format `can.Logger` knows (.asc, .blf, .log, .csv, .trc), its times never
stepping back, so python-can's `can.LogReader`, Vector tools and ``deeperradar-can-decode``
read it back.
"""

from __future__ import annotations

import logging
import threading
import time
from collections import deque
from pathlib import Path

import can

from deeperradar.hwconfig.can_codec import DEFAULT_BITRATE
from deeperradar.hwconfig.can_options import open_bus
from deeperradar.hwconfig.errors import CanError

__all__ = ["DEFAULT_BITRATE", "TrafficLog", "open_bus", "read_log"]

log = logging.getLogger(__name__)


class TrafficLog:
    """A CAN log file of every frame sent and received, readable by `can.LogReader`.

    ``own_echo``: the bus hands this node its own frames back (python-can's udp_multicast,
    `hwconfig.can_options.hands_back_own_frames`); each frame sent is then logged once, as
    sent, and its returning copy is not logged again as received.
    """

    def __init__(self, path: str | Path, own_echo: bool = False) -> None:
        self.path = Path(path)
        self.own_echo = own_echo
        self._echoes: deque[tuple[int, bytes]] = deque(maxlen=256)  # sent, not yet back
        self._lock = threading.Lock()
        self._last = 0.0  # the latest time written
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._writer = can.Logger(str(self.path))
        except (OSError, ValueError) as err:
            raise CanError(f"cannot write CAN log {self.path}: {err}") from err
        self.frames = 0

    def sent(self, msg: can.Message) -> None:
        """Record a frame this node transmitted (direction Tx)."""
        if self.own_echo:
            with self._lock:
                self._echoes.append((msg.arbitration_id, bytes(msg.data)))
        self._write(msg, is_rx=False)

    def received(self, msg: can.Message) -> None:
        """Record a frame read from the bus (direction Rx), unless it is our own echo."""
        if self.own_echo:
            frame = (msg.arbitration_id, bytes(msg.data))
            with self._lock:
                if frame in self._echoes:
                    self._echoes.remove(frame)  # each sent frame comes back once
                    return
        self._write(msg, is_rx=True)

    def _write(self, msg: can.Message, is_rx: bool) -> None:
        with self._lock:  # the link's reader and sender threads both log
            # A frame sent is stamped before it goes out, one received when the bus saw it:
            # the two threads can hand them over out of order. A log's time never steps back
            # (an ASC line older than the first would even be written as absolute time).
            self._last = max(self._last, msg.timestamp or time.time())
            copy = can.Message(
                timestamp=self._last,
                arbitration_id=msg.arbitration_id,
                is_extended_id=msg.is_extended_id,
                data=bytes(msg.data),
                is_rx=is_rx,
                channel=msg.channel,
            )
            try:
                self._writer.on_message_received(copy)
            except (OSError, ValueError) as err:
                raise CanError(f"cannot write CAN log {self.path}: {err}") from err
            self.frames += 1

    def close(self) -> None:
        """Flush and close the file (a log may be incomplete before this)."""
        self._writer.stop()

    def __enter__(self) -> TrafficLog:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def read_log(path: str | Path) -> list[can.Message]:
    """Every frame of a CAN log file, in file order, via python-can's `can.LogReader`."""
    try:
        with can.LogReader(str(path)) as reader:
            return list(reader)
    except (OSError, ValueError) as err:
        raise CanError(f"cannot read CAN log {path}: {err}") from err
