"""The SecOC session: both sides' challenges, and the radar's authenticated answers.

A host session opens with RADAR_CMD SYNC carrying the host's random HOST_NONCE (40 bits);
the radar answers with RADAR_SESSION: its profile id and its own random RADAR_NONCE. Every
MAC of the session, in both directions, covers ``session_bytes(HOST_NONCE, RADAR_NONCE)``:

- host -> radar (RADAR_AUTH, `hwconfig.secoc`): a recorded session replayed after the radar
  restarted (or lost its freshness state) is authenticated under the radar's old nonce and
  refused as BAD_MAC, so freshness need not be trusted across restarts;
- radar -> host (RADAR_RAUTH, here): the radar authenticates what the host acts on
  (RADAR_CFG_ACK, RADAR_STATUS, RADAR_FRESHNESS, RADAR_SESSION) with a 48-bit sequence
  number that starts at 1 with each session; the host's nonce makes an answer recorded in
  an earlier session worthless, the sequence number one recorded earlier in this session.

Each authenticated radar frame is followed by its RADAR_RAUTH (the radar sends the two
back to back); the host holds the frame until its authenticator verifies (`RadarFrameGate`)
and drops it otherwise.
"""

from __future__ import annotations

import secrets
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass

from . import can_codec as cc
from . import secoc
from .errors import CanError

NONCE_BITS = 40
SEQ_LSB_MOD = 1 << 12
# The radar frames that the host acts on, and so that the radar authenticates.
AUTHENTICATED = frozenset({"RADAR_CFG_ACK", "RADAR_STATUS", "RADAR_FRESHNESS", "RADAR_SESSION"})


def new_nonce() -> int:
    """A random 40-bit challenge from the OS's CSPRNG (never 0: 0 means "no session")."""
    while True:
        nonce = secrets.randbits(NONCE_BITS)
        if nonce:
            return nonce


def session_bytes(host_nonce: int, radar_nonce: int) -> bytes:
    """The 10 bytes every MAC of the session covers: HOST_NONCE || RADAR_NONCE, big-endian."""
    return host_nonce.to_bytes(5, "big") + radar_nonce.to_bytes(5, "big")


class RadarSigner:
    """The radar's side: authenticates its frames for one session (RADAR_RAUTH)."""

    def __init__(
        self, key: secoc.SecOcKey, session: bytes, counter: cc.RollingCounter | None = None
    ) -> None:
        self.key = key
        self.session = session
        self.seq = 0  # last sequence number used in this session
        # The frame's rolling counter runs on across sessions (one stream per frame id).
        self._counter = counter if counter is not None else cc.RollingCounter()

    def authenticator(self, arbitration_id: int, payload: bytes) -> tuple[int, bytes]:
        """The RADAR_RAUTH frame that follows the radar frame (``arbitration_id``, ``payload``)."""
        self.seq += 1
        mac = secoc.mac40(self.key, arbitration_id, payload, self.seq, self.session)
        values = {"SEQ_LSB": self.seq % SEQ_LSB_MOD, "MAC": mac}
        return cc.encode("RADAR_RAUTH", values, self._counter.next())


@dataclass(frozen=True)
class _Held:
    frame: cc.Decoded
    payload: bytes


class RadarFrameGate:
    """The host's side: holds each authenticated-kind radar frame until its RADAR_RAUTH.

    `offer` holds a validated radar frame (returning why the one held before was dropped,
    if one was: it got no authenticator); `authenticate` takes a RADAR_RAUTH and returns the
    held frame when the MAC verifies under this session with a fresh sequence number, else
    the reason it did not. A RADAR_SESSION frame is verified under the session it announces
    (the host's nonce and the radar's new one) and, when it verifies, becomes the session.
    """

    def __init__(self, key: secoc.SecOcKey) -> None:
        self.key = key
        self.host_nonce: int | None = None
        self._verifier: secoc.FreshnessVerifier | None = None  # None: no session yet
        self._held: _Held | None = None

    @property
    def open(self) -> bool:
        return self._verifier is not None

    @property
    def session(self) -> bytes:
        """The open session's challenges, which the host's MACs cover."""
        if self._verifier is None:
            raise CanError("no authenticated session with the radar (no RADAR_SESSION yet)")
        return self._verifier.session

    def begin(self, host_nonce: int) -> None:
        """A SYNC with ``host_nonce`` goes out: only its RADAR_SESSION opens the next session."""
        self.host_nonce = host_nonce
        self._verifier = None
        self._held = None

    def offer(self, frame: cc.Decoded, payload: bytes) -> str | None:
        dropped = None if self._held is None else "UNAUTHENTICATED"
        self._held = _Held(frame, payload)
        return dropped

    def authenticate(self, rauth: cc.Decoded) -> tuple[cc.Decoded | None, str | None]:
        """(the authenticated frame, None) or (None, why not)."""
        held, self._held = self._held, None
        if held is None:
            return None, "AUTH_ORPHAN"
        verifier = self._verifier
        if held.frame.name == "RADAR_SESSION":
            # Only the answer to our own SYNC opens a session, once: a replay of it later
            # in the session must not restart the sequence numbers.
            if self.host_nonce is None or verifier is not None:
                return None, "UNEXPECTED_SESSION"
            session = session_bytes(self.host_nonce, held.frame.int("RADAR_NONCE"))
            verifier = secoc.FreshnessVerifier(self.key, session=session)
        if verifier is None:
            return None, "NO_SESSION"
        result = verifier.verify(
            held.frame.arbitration_id, held.payload, rauth.int("SEQ_LSB"), rauth.int("MAC")
        )
        if result is secoc.AuthResult.STALE:
            return None, "STALE_RADAR_SEQ"
        if result is not secoc.AuthResult.OK:
            return None, "BAD_RADAR_MAC"
        self._verifier = verifier
        return held.frame, None


class RadarSessions:
    """The radar's side: the current session and the ones the latest SYNCs proposed.

    SYNC is unauthenticated, so a SYNC alone must not end the session a rightful host is
    running: it only proposes one (`propose`; the answers to that SYNC are authenticated
    under it). The proposal becomes current when a host frame authenticated under it
    verifies, which proves that the SYNC came from a holder of the key. Until then host
    frames verify under the proposals or the current session, and the radar's other frames
    (heartbeats) stay authenticated under the current one.

    Up to `MAX_PROPOSALS` proposals stay open, and none is evicted before it is `HOLD_S`
    old: a SYNC that finds every slot taken by a younger proposal is refused (`propose`
    returns None and the radar does not answer it). So a stranger who answers a host's SYNC
    with SYNCs of its own cannot push the host's proposal out before the host used it, and
    foreign SYNCs make the radar answer at most `MAX_PROPOSALS` per `HOLD_S`.
    """

    MAX_PROPOSALS = 4
    # Longer than a host takes from its SYNC to its first authenticated frame (milliseconds),
    # shorter than the SYNC retries of a host whose answers are lost (one per ack timeout,
    # 0.1 s) take to fill the slots: a host's own retries never lock it out.
    HOLD_S = 0.25

    def __init__(
        self, verifier: secoc.FreshnessVerifier, clock: Callable[[], float] = time.monotonic
    ) -> None:
        self.verifier = verifier
        self.current: RadarSigner | None = None
        self.pending: deque[tuple[float, RadarSigner]] = deque()  # (proposed at, signer)
        self.refused = 0  # SYNCs refused for want of a free slot
        self._clock = clock
        self._counter = cc.RollingCounter()  # RADAR_RAUTH's rolling counter, across sessions

    def propose(self, host_nonce: int) -> tuple[int, RadarSigner] | None:
        """A SYNC with ``host_nonce``: a new radar challenge and the session it makes, or
        None when every slot holds a proposal younger than `HOLD_S` (the SYNC is refused)."""
        now = self._clock()
        if len(self.pending) >= self.MAX_PROPOSALS:
            if now - self.pending[0][0] < self.HOLD_S:
                self.refused += 1
                return None
            self.pending.popleft()
        radar_nonce = new_nonce()
        session = session_bytes(host_nonce, radar_nonce)
        signer = RadarSigner(self.verifier.key, session, self._counter)
        self.pending.append((now, signer))
        return radar_nonce, signer

    def verify(
        self, arbitration_id: int, payload: bytes, fv_lsb: int, mac: int
    ) -> secoc.AuthResult:
        """Verify a host frame's RADAR_AUTH under the proposed, then the current session."""
        proposed = [signer for _, signer in reversed(self.pending)]
        candidates = [*proposed, *([self.current] if self.current else [])]
        for signer in candidates:
            self.verifier.session = signer.session
            result = self.verifier.verify(arbitration_id, payload, fv_lsb, mac)
            if result is secoc.AuthResult.OK and signer is not self.current:
                self.current = signer
                self.pending.clear()
            if result is not secoc.AuthResult.BAD_MAC:
                return result
        return secoc.AuthResult.BAD_MAC

    def close(self) -> None:
        """A reboot: no session until the next SYNC (host MACs cannot verify)."""
        self.current = None
        self.pending.clear()
