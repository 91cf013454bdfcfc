"""Pure CAN codecs for the radar database (``radar.dbc``): ``(arbitration_id, bytes)`` <-> values.

Every frame of the database carries, by convention checked at load time, a CRC signal
``*_CRC`` in byte 0 and a 4-bit rolling counter ``*_COUNTER`` in the low nibble of byte 1.
The CRC is CRC-8/SAE-J1850 (poly 0x1D, init 0xFF, xorout 0xFF; check("123456789") = 0x4B)
over the 11-bit id as two little-endian bytes followed by payload bytes 1..DLC-1, so a
frame copied under the wrong id fails its CRC too.

Nothing here touches a bus: `encode` builds payloads, `decode` parses them and raises
`CanFrameError` (with a `FrameReason`) for unknown ids, wrong DLC, bad CRC or values outside
the DBC's tables, and `CounterTracker` rejects repeated or stale counters.
"""

from __future__ import annotations

import enum
import logging
import math
from collections.abc import Hashable, Mapping
from dataclasses import dataclass
from functools import cache
from pathlib import Path

import cantools
from cantools.database.can import Database, Message, Signal
from cantools.database.errors import DecodeError, EncodeError, UnsupportedDatabaseFormatError

from .errors import CanError
from .profile import Profile

log = logging.getLogger(__name__)

DBC_PATH = Path(__file__).with_name("radar.dbc")
DEFAULT_BITRATE = 500_000  # bit/s, the database's classic-CAN rate
COUNTER_MODULO = 16
SignalValue = int | float


class Command(enum.IntEnum):
    """RADAR_CMD.CMD."""

    STOP = 1
    APPLY = 2
    START = 3
    RESET = 4
    SYNC = 5  # opens a host session: restarts the rolling counter stream, announces freshness


class AckedMsg(enum.IntEnum):
    """RADAR_CFG_ACK.ACKED_MSG: which host message an ack answers."""

    RADAR_CMD = 1
    RADAR_CFG_CHANNELS = 2
    RADAR_CFG_PROFILE = 3
    RADAR_AUTH = 4  # an authenticator with no frame to authenticate


class AckResult(enum.IntEnum):
    OK = 0
    REJECTED = 1


class AckReason(enum.IntEnum):
    """RADAR_CFG_ACK.REASON: why the radar refused a host frame."""

    NONE = 0
    BAD_CRC = 1
    BAD_COUNTER = 2
    BAD_DLC = 3
    PROFILE_ID_MISMATCH = 4
    RX_MASK_INVALID = 5
    TX_MASK_INVALID = 6
    PROFILE_PARAM_MISMATCH = 7
    WRONG_STATE = 8
    INCOMPLETE_CONFIG = 9
    REFUSED = 10
    BAD_COMMAND = 11
    AUTH_MISSING = 12  # no RADAR_AUTH followed the frame in time (unauthenticated frame)
    BAD_MAC = 13  # the authenticator does not verify under the radar's key
    STALE_FRESHNESS = 14  # it verifies, but with a freshness value already used: a replay
    AUTH_ORPHAN = 15  # a RADAR_AUTH whose frame never came (or carries another counter)


class RadarState(enum.IntEnum):
    """RADAR_STATUS.STATE."""

    IDLE = 0
    CONFIGURED = 1
    RUNNING = 2
    ERROR = 3


class ErrorCode(enum.IntEnum):
    """RADAR_STATUS.ERROR_CODE."""

    NONE = 0
    CONFIG_REJECTED = 1
    STREAM_FAULT = 2
    REBOOTED = 3
    INTERNAL = 4


# The Python enums mirror the DBC's VAL_ tables; `database()` refuses a DBC that disagrees.
_CHOICES: dict[tuple[str, str], type[enum.IntEnum]] = {
    ("RADAR_CMD", "CMD"): Command,
    ("RADAR_CFG_ACK", "ACKED_MSG"): AckedMsg,
    ("RADAR_CFG_ACK", "RESULT"): AckResult,
    ("RADAR_CFG_ACK", "REASON"): AckReason,
    ("RADAR_STATUS", "STATE"): RadarState,
    ("RADAR_STATUS", "ERROR_CODE"): ErrorCode,
}


class FrameReason(enum.Enum):
    """Why a received frame was rejected."""

    UNKNOWN_ID = "unknown id"
    BAD_DLC = "wrong DLC"
    BAD_CRC = "bad CRC"
    REPEATED_COUNTER = "repeated counter"
    STALE_COUNTER = "stale counter"
    BAD_VALUE = "value outside the DBC"


class CanFrameError(CanError):
    """A CAN frame was rejected; ``reason`` says why, ``arbitration_id`` which frame."""

    def __init__(self, message: str, reason: FrameReason, arbitration_id: int) -> None:
        super().__init__(message)
        self.reason = reason
        self.arbitration_id = arbitration_id


@dataclass(frozen=True)
class Decoded:
    """One validated frame: message name, id, rolling counter and physical signal values."""

    name: str
    arbitration_id: int
    counter: int
    signals: dict[str, SignalValue]

    def __getitem__(self, signal: str) -> SignalValue:
        return self.signals[signal]

    def int(self, signal: str) -> int:
        return int(self.signals[signal])


# ---------------------------------------------------------------------- CRC and counters
def _crc8_table(poly: int) -> tuple[int, ...]:
    table = []
    for byte in range(256):
        crc = byte
        for _ in range(8):
            crc = ((crc << 1) ^ poly) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
        table.append(crc)
    return tuple(table)


_CRC8_J1850 = _crc8_table(0x1D)


def crc8_sae_j1850(data: bytes) -> int:
    """CRC-8/SAE-J1850: poly 0x1D, init 0xFF, no reflection, xorout 0xFF."""
    crc = 0xFF
    for byte in data:
        crc = _CRC8_J1850[crc ^ byte]
    return crc ^ 0xFF


def frame_crc(arbitration_id: int, payload: bytes) -> int:
    """CRC of one frame: id as 2 little-endian bytes, then payload bytes 1.. (byte 0 holds it)."""
    return crc8_sae_j1850(arbitration_id.to_bytes(2, "little") + bytes(payload[1:]))


def next_counter(counter: int) -> int:
    return (counter + 1) % COUNTER_MODULO


class RollingCounter:
    """The sender side of a 4-bit rolling counter: `next()` gives 0, 1, ..., 15, 0, ..."""

    def __init__(self, start: int = 0) -> None:
        self._value = start % COUNTER_MODULO

    def next(self) -> int:
        value = self._value
        self._value = next_counter(value)
        return value


class CounterTracker:
    """The receiver side: per stream (key), accept counters that move forward by 1..max_delta.

    ``delta = (counter - last) mod 16``: 0 is a repeated frame (a stuck sender or a duplicate),
    1..max_delta is fresh (delta > 1 means frames were lost: counted in ``lost``), anything
    else is stale (older than the last accepted frame). A sender that restarted (a rebooted
    radar) starts its own sequence anew: after ``resync_after`` rejected frames that follow
    one another by exactly one, the tracker adopts the new sequence.
    """

    def __init__(self, max_delta: int = 7, resync_after: int = 2) -> None:
        if not 1 <= max_delta < COUNTER_MODULO:
            raise ValueError(f"max_delta must be in 1..{COUNTER_MODULO - 1}, got {max_delta}")
        if resync_after < 1:
            raise ValueError(f"resync_after must be >= 1, got {resync_after}")
        self.max_delta = max_delta
        self.resync_after = resync_after
        self.lost = 0
        self._last: dict[Hashable, int] = {}
        self._run: dict[Hashable, tuple[int, int]] = {}  # key -> (last rejected, run length)

    def reset(self, key: Hashable | None = None) -> None:
        """Forget one stream's history (all streams when ``key`` is None)."""
        if key is None:
            self._last.clear()
            self._run.clear()
        else:
            self._last.pop(key, None)
            self._run.pop(key, None)

    def check(self, key: Hashable, counter: int, arbitration_id: int = -1) -> None:
        """Accept ``counter`` for stream ``key`` or raise CanFrameError (repeated / stale)."""
        last = self._last.get(key)
        if last is None:
            self._accept(key, counter)
            return
        delta = (counter - last) % COUNTER_MODULO
        if 1 <= delta <= self.max_delta:
            self.lost += delta - 1
            self._accept(key, counter)
            return
        prev = self._run.get(key)
        run = prev[1] + 1 if prev is not None and counter == next_counter(prev[0]) else 1
        if run >= self.resync_after:
            log.info("counter stream %r resynchronised at %d (sender restarted?)", key, counter)
            self._accept(key, counter)
            return
        self._run[key] = (counter, run)
        reason = FrameReason.REPEATED_COUNTER if delta == 0 else FrameReason.STALE_COUNTER
        raise CanFrameError(
            f"frame 0x{arbitration_id:03X}: {reason.value}: counter {counter} after {last} "
            f"(accepted: {last + 1}..{last + self.max_delta} mod {COUNTER_MODULO})",
            reason,
            arbitration_id,
        )

    def _accept(self, key: Hashable, counter: int) -> None:
        self._last[key] = counter
        self._run.pop(key, None)


# ---------------------------------------------------------------------- the database
@cache
def database() -> Database:
    """The radar DBC, loaded once and checked against the conventions this module relies on."""
    try:
        db = cantools.database.load_file(str(DBC_PATH))
    except (OSError, UnsupportedDatabaseFormatError) as err:
        raise CanError(f"cannot load the radar database {DBC_PATH}: {err}") from err
    if not isinstance(db, Database):
        raise CanError(f"{DBC_PATH} is not a CAN database")
    for msg in db.messages:
        if msg.is_extended_frame or msg.frame_id > 0x7FF:
            raise CanError(f"{msg.name}: only classic 11-bit ids are allowed")
        _role(msg, "_CRC"), _role(msg, "_COUNTER")
    for (msg_name, sig_name), enum_type in _CHOICES.items():
        choices = db.get_message_by_name(msg_name).get_signal_by_name(sig_name).choices
        in_dbc = {int(k): str(v) for k, v in (choices or {}).items()}
        if in_dbc != {e.value: e.name for e in enum_type}:
            raise CanError(f"{msg_name}.{sig_name}: VAL_ table {in_dbc} differs from {enum_type}")
    return db


def _role(msg: Message, suffix: str) -> Signal:
    # By convention the CRC is the byte-0 signal *_CRC and the counter the 4-bit *_COUNTER
    # at bit 8 (other counters, such as FRAME_COUNTER, are ordinary signals).
    start, length = (0, 8) if suffix == "_CRC" else (8, 4)
    found = [
        s for s in msg.signals if s.name.endswith(suffix) and (s.start, s.length) == (start, length)
    ]
    if len(found) != 1:
        raise CanError(f"{msg.name}: expected one {length}-bit *{suffix} signal at bit {start}")
    return found[0]


def message(name_or_id: str | int) -> Message:
    """The DBC message by name or arbitration id (CanFrameError UNKNOWN_ID if absent)."""
    try:
        if isinstance(name_or_id, str):
            return database().get_message_by_name(name_or_id)
        return database().get_message_by_frame_id(name_or_id)
    except KeyError as err:
        ident = name_or_id if isinstance(name_or_id, str) else f"0x{name_or_id:03X}"
        raise CanFrameError(
            f"frame {ident} is not in the radar database",
            FrameReason.UNKNOWN_ID,
            name_or_id if isinstance(name_or_id, int) else -1,
        ) from err


def frame_id(name: str) -> int:
    return int(message(name).frame_id)


def encode(name: str, signals: Mapping[str, SignalValue], counter: int) -> tuple[int, bytes]:
    """Build frame ``name`` from physical values: returns (arbitration_id, payload).

    ``signals`` names every signal except the CRC and counter (for multiplexed messages:
    the page signal and that page's signals); a signal with a DBC start value
    (GenSigStartValue, e.g. RADAR_CMD.HOST_NONCE) may be left out and takes it. Values
    outside the DBC's ranges are errors.
    """
    msg = message(name)
    crc_name, counter_name = _role(msg, "_CRC").name, _role(msg, "_COUNTER").name
    if not 0 <= counter < COUNTER_MODULO:
        raise CanError(f"{name}: counter must be in 0..{COUNTER_MODULO - 1}, got {counter}")
    values: dict[str, SignalValue] = {
        s.name: s.initial for s in msg.signals if isinstance(s.initial, int | float)
    }
    values.update({**signals, crc_name: 0, counter_name: counter})
    try:
        payload = bytearray(msg.encode(values, strict=True))
    except (EncodeError, KeyError, ValueError) as err:
        raise CanError(f"cannot encode {name} from {dict(signals)}: {err}") from err
    payload[0] = frame_crc(msg.frame_id, bytes(payload))
    return int(msg.frame_id), bytes(payload)


def decode(arbitration_id: int, data: bytes) -> Decoded:
    """Parse and check one frame (id known, DLC exact, CRC right, enums in their tables)."""
    msg = message(arbitration_id)
    data = bytes(data)
    if len(data) != msg.length:
        raise CanFrameError(
            f"{msg.name} (0x{arbitration_id:03X}): DLC {len(data)}, expected {msg.length}",
            FrameReason.BAD_DLC,
            arbitration_id,
        )
    want = frame_crc(arbitration_id, data)
    if data[0] != want:
        raise CanFrameError(
            f"{msg.name} (0x{arbitration_id:03X}): CRC 0x{data[0]:02X}, expected 0x{want:02X}",
            FrameReason.BAD_CRC,
            arbitration_id,
        )
    try:
        raw = msg.decode(data, decode_choices=False, scaling=True)
    except DecodeError as err:
        raise CanFrameError(f"{msg.name}: {err}", FrameReason.BAD_VALUE, arbitration_id) from err
    if not isinstance(raw, Mapping):
        raise CanFrameError(f"{msg.name}: not a plain frame", FrameReason.BAD_VALUE, arbitration_id)
    signals: dict[str, SignalValue] = {}
    for key, value in raw.items():
        if not isinstance(value, int | float):
            raise CanFrameError(
                f"{msg.name}.{key}: unexpected value {value!r}",
                FrameReason.BAD_VALUE,
                arbitration_id,
            )
        signals[key] = value
    for (msg_name, sig_name), enum_type in _CHOICES.items():
        if msg_name == msg.name and int(signals[sig_name]) not in enum_type._value2member_map_:
            raise CanFrameError(
                f"{msg.name}.{sig_name}={signals[sig_name]} is not one of "
                f"{[e.name for e in enum_type]}",
                FrameReason.BAD_VALUE,
                arbitration_id,
            )
    counter = int(signals.pop(_role(msg, "_COUNTER").name))
    signals.pop(_role(msg, "_CRC").name)
    return Decoded(msg.name, arbitration_id, counter, signals)


class FrameValidator:
    """Decode + counter check for a receiver: every accepted frame is fresh and intact.

    Rejections are counted per reason in ``rejected`` and raised as CanFrameError, so the
    caller decides whether a bad frame is fatal; nothing is dropped silently.
    """

    def __init__(self, tracker: CounterTracker | None = None) -> None:
        self.tracker = tracker if tracker is not None else CounterTracker()
        self.rejected: dict[FrameReason, int] = {}

    def validate(self, arbitration_id: int, data: bytes, key: Hashable | None = None) -> Decoded:
        """Return the decoded frame; its counter is tracked under ``key`` (default: the id)."""
        try:
            frame = decode(arbitration_id, data)
            self.tracker.check(
                arbitration_id if key is None else key, frame.counter, arbitration_id
            )
        except CanFrameError as err:
            self.rejected[err.reason] = self.rejected.get(err.reason, 0) + 1
            raise
        return frame


# ---------------------------------------------------------------------- profile pages
def profile_pages(profile: Profile) -> list[dict[str, SignalValue]]:
    """RADAR_CFG_PROFILE pages (physical values) describing ``profile``'s chirp and frame."""
    return [
        {
            "PRF_PAGE": 0,
            "N_SAMPLE": profile.n_sample,
            "N_CHIRP": profile.n_chirp,
            "FRAME_PERIOD": profile.frame_period_s * 1e3,  # s -> ms
        },
        {
            "PRF_PAGE": 1,
            "START_FREQ": profile.start_freq_hz,
            "RAMP_SLOPE": profile.slope_hz_per_s * 1e-12,  # Hz/s -> MHz/us
        },
        {
            "PRF_PAGE": 2,
            "SAMPLE_RATE": profile.sample_rate_hz * 1e-3,  # Hz -> kHz
            "CHIRP_PERIOD": profile.chirp_period_s * 1e6,  # s -> us
        },
    ]


def quantized(name: str, signals: Mapping[str, SignalValue]) -> dict[str, SignalValue]:
    """The values ``signals`` take after one trip through frame ``name`` (DBC resolution)."""
    arbitration_id, payload = encode(name, signals, 0)
    return decode(arbitration_id, payload).signals


def same_values(a: Mapping[str, SignalValue], b: Mapping[str, SignalValue]) -> bool:
    """Equal keys and values equal to within float rounding of the DBC scale."""
    return a.keys() == b.keys() and all(
        math.isclose(float(a[k]), float(b[k]), rel_tol=1e-9, abs_tol=1e-9) for k in a
    )
