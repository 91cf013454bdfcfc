"""SecOC-style authentication of the host's configuration and command frames (AUTOSAR-like).

Each authenticated host frame (RADAR_CMD, RADAR_CFG_CHANNELS, RADAR_CFG_PROFILE) is followed
by one RADAR_AUTH frame that carries the same rolling counter, the 12 low bits of a 48-bit
monotonic freshness value (FV) and a MAC: the 40 most significant bits of AES-128-CMAC
(RFC 4493) over

    frame id (2 bytes, big-endian) || payload (the DLC bytes as sent) || FV (6 bytes, big-endian)
        || session (HOST_NONCE || RADAR_NONCE of the last SYNC, 5 bytes big-endian each)

The session is the two sides' challenges (`hwconfig.secoc_session`): a session recorded on
the bus and replayed later, after the radar restarted or lost its freshness state, is
authenticated under a session that no longer exists and changes nothing. The radar's own
frames are authenticated the same way (RADAR_RAUTH, `hwconfig.secoc_session`).

Why an authenticator frame and not CAN FD: the database is classic CAN (8-byte frames, the
design's default and what every radar controller speaks), an 8-byte frame has no room for a
MAC beside its signals, and a separate frame leaves every existing message unchanged, so a
radar without authentication (``--no-auth``) speaks exactly the same frames. The cost is one
more 8-byte frame per configuration frame (about 0.25 ms each at 500 kbit/s).

The radar keeps the last FV it accepted (non-volatile on a real radar) and rebuilds a
received FV as the smallest value above it with the transmitted low bits; a frame whose MAC
verifies only under an FV it already used is a replay (`AuthResult.STALE`). The host learns
where to continue from RADAR_FRESHNESS, which the radar sends in answer to RADAR_CMD SYNC.

The key (16 bytes) comes from a file or the environment variable ``DEEPERRADAR_CAN_KEY``.
A key is written as 32 hex digits (surrounding white space ignored); a file of exactly 16
raw bytes is taken as the key itself only when it is not printable text: 16 printable ASCII
characters could be a mistyped hex key as well as raw bytes, and are refused. The key is
never logged: `SecOcKey` prints only a fingerprint, so two sides can be compared without
showing the key.
"""

from __future__ import annotations

import ctypes
import enum
import hashlib
import hmac
import logging
import os
from collections.abc import Callable, Mapping
from pathlib import Path

from cryptography.hazmat.primitives import cmac
from cryptography.hazmat.primitives.ciphers import algorithms

from . import can_codec as cc
from .errors import CanError, ConfigError
from .files import read_private, write_atomic

log = logging.getLogger(__name__)

KEY_ENV = "DEEPERRADAR_CAN_KEY"
KEY_BYTES = 16  # AES-128
FRESHNESS_BITS = 48
FRESHNESS_MAX = (1 << FRESHNESS_BITS) - 1
FV_LSB_BITS = 12
MAC_BITS = 40
_FV_LSB_MOD = 1 << FV_LSB_BITS


class SecOcKey:
    """A 128-bit key; its repr and str show a fingerprint only, never the key."""

    __slots__ = ("_key",)

    def __init__(self, key: bytes) -> None:
        if len(key) != KEY_BYTES:
            raise ConfigError(f"a SecOC key is {KEY_BYTES} bytes (AES-128), got {len(key)}")
        self._key = bytes(key)

    @classmethod
    def generate(cls) -> SecOcKey:
        """A fresh random key (for one process that runs both ends, e.g. ``--emulate``)."""
        return cls(os.urandom(KEY_BYTES))

    @property
    def fingerprint(self) -> str:
        """8 hex digits that identify the key (a hash of it) without revealing it."""
        return hashlib.sha256(b"deeperradar secoc key id\0" + self._key).hexdigest()[:8]

    def cmac(self, data: bytes) -> bytes:
        """Full 16-byte AES-CMAC of ``data``."""
        c = cmac.CMAC(algorithms.AES(self._key))
        c.update(data)
        return c.finalize()

    def __repr__(self) -> str:
        return f"SecOcKey(fingerprint={self.fingerprint})"

    __str__ = __repr__

    def __eq__(self, other: object) -> bool:
        return isinstance(other, SecOcKey) and hmac.compare_digest(self._key, other._key)

    def __hash__(self) -> int:
        return hash(self.fingerprint)


def _printable(raw: bytes) -> bool:
    return all(0x20 <= b < 0x7F or b in b"\t\r\n" for b in raw)


def parse_key(text: str | bytes, source: str) -> SecOcKey:
    """A key from 32 hex digits (surrounding white space ignored) or 16 raw binary bytes.

    16 bytes that are all printable text are refused: they read as a (short) hex or
    ASCII key as well as raw bytes, and guessing would put a weak or wrong key in use.
    """
    raw = text.encode() if isinstance(text, str) else bytes(text)
    if len(raw) == KEY_BYTES and isinstance(text, bytes):
        if _printable(raw):
            raise ConfigError(
                f"SecOC key from {source}: 16 bytes of printable text are ambiguous (raw key "
                f"bytes or a mistyped hex key?); write the key as {2 * KEY_BYTES} hex digits"
            )
        return SecOcKey(raw)
    stripped = raw.strip()
    try:
        key = bytes.fromhex(stripped.decode("ascii"))
    except (UnicodeDecodeError, ValueError) as err:
        raise ConfigError(
            f"SecOC key from {source}: expected {2 * KEY_BYTES} hex digits or "
            f"{KEY_BYTES} raw bytes, got {len(raw)} bytes that are neither"
        ) from err
    if len(key) != KEY_BYTES:
        raise ConfigError(
            f"SecOC key from {source}: expected {2 * KEY_BYTES} hex digits, got {len(stripped)}"
        )
    return SecOcKey(key)


def load_key(path: Path | None = None, env: Mapping[str, str] | None = None) -> SecOcKey | None:
    """The key from ``path`` if given, else from $DEEPERRADAR_CAN_KEY; None when neither is set.

    A key file that others may read is refused: the key must stay between host and radar.
    """
    if path is not None:
        data = read_private(path, "the SecOC key file")
        return parse_key(data, f"file {path}")
    value = (os.environ if env is None else env).get(KEY_ENV)
    if value is None or not value.strip():
        return None
    return parse_key(value, f"${KEY_ENV}")


def scrub_key_env() -> bool:
    """Remove $DEEPERRADAR_CAN_KEY from this process once the key is read; True if it was set.

    ``os.environ`` forgets it (no child inherits it) and, on Linux, the value's bytes in
    the process's initial environment block (what ``/proc/PID/environ`` shows) are
    overwritten first: unsetting alone leaves them there.
    """
    if KEY_ENV not in os.environ:
        return False
    _overwrite_initial_environ(KEY_ENV.encode() + b"=")
    del os.environ[KEY_ENV]
    return True


def _overwrite_initial_environ(prefix: bytes) -> None:
    try:
        libc = ctypes.CDLL(None)
        environ = ctypes.POINTER(ctypes.c_void_p).in_dll(libc, "environ")
    except (OSError, ValueError, AttributeError):
        return  # no C environ to reach: os.environ alone is what can be done
    i = 0
    while (address := environ[i]) is not None:
        entry = ctypes.string_at(address)
        if entry.startswith(prefix):
            ctypes.memset(address + len(prefix), ord("x"), len(entry) - len(prefix))
        i += 1


def write_key(path: Path, key: SecOcKey | None = None) -> SecOcKey:
    """Write ``key`` (a new random one by default) as hex to ``path``, mode 600."""
    key = key if key is not None else SecOcKey.generate()
    try:
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
        with os.fdopen(fd, "w") as f:
            f.write(key._key.hex() + "\n")
    except OSError as err:
        raise ConfigError(f"cannot write the SecOC key file {path}: {err}") from err
    return key


# ---------------------------------------------------------------------- the MAC
def mac40(
    key: SecOcKey, arbitration_id: int, payload: bytes, freshness: int, session: bytes = b""
) -> int:
    """The truncated MAC (40 most significant bits of the CMAC) as an integer.

    ``session``: the session's challenges (`secoc_session.session_bytes`, 10 bytes).
    """
    if not 0 <= freshness <= FRESHNESS_MAX:
        raise ConfigError(f"freshness value must be in 0..{FRESHNESS_MAX}, got {freshness}")
    data = (
        arbitration_id.to_bytes(2, "big")
        + bytes(payload)
        + freshness.to_bytes(6, "big")
        + bytes(session)
    )  # (2 + DLC + 6 + len(session),) bytes
    return int.from_bytes(key.cmac(data)[: MAC_BITS // 8], "big")


def authenticator(
    key: SecOcKey,
    arbitration_id: int,
    payload: bytes,
    counter: int,
    freshness: int,
    session: bytes = b"",
) -> tuple[int, bytes]:
    """The RADAR_AUTH frame for the host frame (``arbitration_id``, ``payload``, ``counter``)."""
    values = {
        "FV_LSB": freshness % _FV_LSB_MOD,
        "MAC": mac40(key, arbitration_id, payload, freshness, session),
    }
    return cc.encode("RADAR_AUTH", values, counter)


class AuthResult(enum.Enum):
    OK = "ok"
    BAD_MAC = "bad MAC"
    STALE = "stale or replayed freshness"


class FreshnessVerifier:
    """The radar's side: verifies authenticators and keeps the last accepted freshness value.

    ``on_accept(value)`` runs before a value counts as used (e.g. `FreshnessStore.save`); if
    it raises, the frame is not accepted, so a value is never used without being kept.
    ``session`` is mixed into every MAC (the current session's challenges).
    """

    def __init__(
        self,
        key: SecOcKey,
        last: int = 0,
        on_accept: Callable[[int], None] | None = None,
        session: bytes = b"",
    ) -> None:
        self.key = key
        self.last = last  # 0: nothing accepted yet (the host's first value is 1)
        self.on_accept = on_accept
        self.session = session

    def verify(self, arbitration_id: int, payload: bytes, fv_lsb: int, mac: int) -> AuthResult:
        """Check one authenticator; on OK the freshness value is consumed."""
        ahead = self.last + (fv_lsb - self.last - 1) % _FV_LSB_MOD + 1  # smallest > last
        if ahead <= FRESHNESS_MAX and self._matches(arbitration_id, payload, ahead, mac):
            if self.on_accept is not None:
                self.on_accept(ahead)
            self.last = ahead
            return AuthResult.OK
        behind = self.last - (self.last - fv_lsb) % _FV_LSB_MOD  # largest <= last
        if behind >= 1 and self._matches(arbitration_id, payload, behind, mac):
            return AuthResult.STALE
        return AuthResult.BAD_MAC

    def _matches(self, arbitration_id: int, payload: bytes, freshness: int, mac: int) -> bool:
        want = mac40(self.key, arbitration_id, payload, freshness, self.session)
        want_bytes = want.to_bytes(5, "big")
        return hmac.compare_digest(want_bytes, (mac & ((1 << MAC_BITS) - 1)).to_bytes(5, "big"))


class FreshnessStore:
    """The radar's non-volatile freshness state: the last accepted value, in a small file.

    Written atomically (temporary file + rename), so a power cut leaves the old value or the
    new one, never a torn file.
    """

    def __init__(self, path: Path) -> None:
        self.path = path
        # A witness of the last value beside the file: a deleted or copied-back (rewound)
        # freshness file is then noticed, reported (``loss``) and the value restored.
        self.witness = path.with_name(f".{path.name}.witness")
        self.loss: str | None = None

    def load(self, create: bool = True) -> int:
        """The stored value (see `_load`), never below its witness: a loss is reported."""
        witnessed = self._witnessed()
        missing = not os.path.lexists(self.path)
        value = -1 if missing and witnessed is not None else self._load(create)
        if witnessed is not None and value < witnessed:
            how = "deleted" if value < 0 else f"rewound to {value}"
            self.loss = (
                f"freshness file {self.path} was {how}; its witness says {witnessed}: "
                "continuing from the witness (a replay of old values stays refused)"
            )
            log.warning("%s", self.loss)
            return witnessed
        return value

    def _witnessed(self) -> int | None:
        try:
            return int(self.witness.read_text(encoding="ascii").strip())
        except (OSError, ValueError, UnicodeDecodeError):
            return None

    def _load(self, create: bool) -> int:
        """The stored value; 0 when the file does not exist yet and ``create`` (a new radar).

        ``create=False`` (a file the user named): a missing file is an error, not a silent 0,
        so a mistyped path cannot roll the freshness back.
        """
        try:
            text = self.path.read_text(encoding="ascii")
        except FileNotFoundError as err:
            if create and self.path.parent.is_dir():
                return 0
            raise ConfigError(
                f"freshness file {self.path} does not exist"
                + ("" if self.path.parent.is_dir() else f" (nor its directory {self.path.parent})")
                + "; check the path, or create it with the value 0 for a new key"
            ) from err
        except (OSError, UnicodeDecodeError) as err:
            raise ConfigError(f"cannot read the freshness file {self.path}: {err}") from err
        try:
            value = int(text.strip())
        except ValueError as err:
            raise ConfigError(
                f"freshness file {self.path}: expected one integer, got {text[:40]!r}"
            ) from err
        if not 0 <= value <= FRESHNESS_MAX:
            raise ConfigError(f"freshness file {self.path}: {value} outside 0..{FRESHNESS_MAX}")
        return value

    def save(self, value: int) -> None:
        try:
            write_atomic(self.path, f"{value}\n", fsync=True, mode=0o600)
            write_atomic(self.witness, f"{value}\n", fsync=True, mode=0o600)
        except OSError as err:
            raise ConfigError(f"cannot keep the freshness value in {self.path}: {err}") from err


class FreshnessCounter:
    """The host's side: hands out strictly increasing freshness values from a synced start.

    With a ``store`` (the host's own non-volatile state for this key) the counter never
    goes back below a value it used before, whatever the radar says, and every value is
    kept before it is used.
    """

    def __init__(self, store: FreshnessStore | None = None) -> None:
        self._next: int | None = None
        self.store = store
        self._used = store.load() if store is not None else 0

    @property
    def synced(self) -> bool:
        return self._next is not None

    def sync(self, radar_last: int) -> None:
        """Continue above the radar's last accepted value (from an authenticated
        RADAR_FRESHNESS) and above the last value this host used."""
        self._next = max(radar_last, self._used) + 1

    def next(self) -> int:
        if self._next is None:
            raise CanError("freshness value not synchronised with the radar (no SYNC yet)")
        if self._next > FRESHNESS_MAX:
            raise CanError("freshness values exhausted: the radar needs a new key")
        value = self._next
        if self.store is not None:
            self.store.save(value)  # kept before use: a restart never reuses it
        self._next, self._used = value + 1, value
        return value
