"""The host's end of the radar's request/ack protocol on one CAN bus.

`HostEndpoint` sends host frames and reads the radar's answers: one rolling-counter stream
for everything this host sends, opened by RADAR_CMD SYNC (the radar accepts it with any
counter, so a new session is never out of sequence). SYNC carries the host's random
challenge and the radar answers with RADAR_SESSION (its profile id, checked here before any
frame that changes the radar's state, and its own challenge). With a key, every other host
frame is followed by its RADAR_AUTH authenticator (``hwconfig.secoc``), MACed under the
session, the freshness value continuing from the radar's RADAR_FRESHNESS answer to SYNC and
never below the last value this host used (its own ``freshness_store``). `transact` sends one
frame until the radar acks it OK (bounded retries; refusals raise `RadarRejectedError`).

With a key, the radar frames the host acts on (acks, statuses, freshness, session) count
only when their RADAR_RAUTH verifies (``hwconfig.secoc_session``): a spoofed or replayed one
is dropped and counted (``rejected_frames``), never acted on.

Received frames are validated (CRC, DLC, counters); rejected ones are counted and reported
through ``on_rejected``, never used. Acks answer this host's frames or, when they match none
of them (nor a late answer to one of its timed-out tries), are collected as *foreign*:
another node is talking to the radar. Statuses go to ``on_status``. (On a bus that hands a
node its own frames back, udp_multicast, `TrafficLog` logs each of them once.)
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Mapping, Sequence

import can

from deeperradar.hwconfig import can_codec as cc
from deeperradar.hwconfig import secoc
from deeperradar.hwconfig import secoc_session as ss
from deeperradar.hwconfig.drop_log import DropLog
from deeperradar.hwconfig.errors import CanError, CanTimeoutError, RadarRejectedError

from .can_bus import TrafficLog

log = logging.getLogger(__name__)

# Rejections that a retransmission can cure (the frame was damaged, out of sequence, or its
# authenticator came late).
TRANSIENT = {
    cc.AckReason.BAD_CRC,
    cc.AckReason.BAD_COUNTER,
    cc.AckReason.BAD_DLC,
    cc.AckReason.AUTH_MISSING,
}
# What a refusal means for the person running the host.
HINTS = {
    cc.AckReason.BAD_MAC: "the radar's SecOC key differs from this host's",
    cc.AckReason.AUTH_MISSING: (
        "the radar requires authenticated configuration: give its key "
        f"(--key-file or ${secoc.KEY_ENV})"
    ),
    cc.AckReason.STALE_FRESHNESS: "freshness value already used (replay, or a second host)",
}
LATE_ACK_S = 1.0  # an ack this late for a try that timed out is still taken as ours
RADAR_IDS = {
    cc.frame_id("RADAR_CFG_ACK"),
    cc.frame_id("RADAR_STATUS"),
    cc.frame_id("RADAR_FRESHNESS"),
    cc.frame_id("RADAR_SESSION"),
    cc.frame_id("RADAR_RAUTH"),
}


class HostEndpoint:
    """Sends host frames (counted, optionally authenticated) and dispatches the radar's."""

    def __init__(
        self,
        bus: can.BusABC,
        ack_timeout_s: float,
        retries: int,
        *,
        key: secoc.SecOcKey | None = None,
        traffic_log: TrafficLog | None = None,
        on_status: Callable[[cc.Decoded], None] | None = None,
        on_rejected: Callable[[str], None] | None = None,
        context: str = "",
        profile_id: int | None = None,
        freshness_store: secoc.FreshnessStore | None = None,
    ) -> None:
        self.bus = bus
        self.context = context  # said after the frame in a refusal, e.g. " for profile 'mini'"
        self.ack_timeout_s = ack_timeout_s
        self.retries = retries
        self.key = key
        self.traffic_log = traffic_log
        self.on_status = on_status
        self.on_rejected = on_rejected
        self.rejected_frames: dict[str, int] = {}
        self.validator = cc.FrameValidator()
        self._counter = cc.RollingCounter()
        self.profile_id = profile_id  # the radar must run this profile (None: not checked)
        self._freshness = secoc.FreshnessCounter(freshness_store)
        self._gate = ss.RadarFrameGate(key) if key is not None else None
        self._radar_freshness: tuple[int, int] | None = None  # (value, frame sequence)
        self._session: tuple[int, int] | None = None  # (PROFILE_ID, frame sequence)
        self.unauthenticated = 0  # radar frames dropped for want of a valid authenticator
        # Anyone on the bus can send bad frames: counted always, logged at a bounded rate.
        self._drops = DropLog(log, "radar link drops a frame")
        self._unauthentic_drops = DropLog(log, "radar link drops an unauthenticated radar frame")
        self._frame_seq = 0  # radar frames accepted so far
        self._acks: list[cc.Decoded] = []
        self._ours: set[tuple[int, int]] = set()  # (ACKED_MSG, counter) of the transaction
        self._unanswered: dict[tuple[int, int], float] = {}  # tries that timed out -> until
        self._foreign: list[str] = []  # acks for frames this host did not send, unreported

    @property
    def session(self) -> bytes | None:
        """The open SecOC session's challenges (the ADC MAC's too); None: no key or session."""
        return self._gate.session if self._gate is not None and self._gate.open else None

    # ------------------------------------------------------------------ the protocol
    def sync(self, tries: int | None = None) -> None:
        """SYNC: a new session; the radar counts this host's frames from here, says its
        profile and challenge (RADAR_SESSION) and, with a key, its freshness."""
        before, sessions = self._frame_seq, self._session
        bad_macs = self.rejected_frames.get("BAD_RADAR_MAC", 0)
        unauthenticated = self.unauthenticated
        tries = 1 + self.retries if tries is None else tries
        for _ in range(tries):
            # A fresh challenge per try: a late answer to an earlier try opens no session.
            nonce = ss.new_nonce()
            if self._gate is not None:
                self._gate.begin(nonce)
            signals = {"CMD": cc.Command.SYNC, "HOST_NONCE": nonce}
            try:
                self.transact("RADAR_CMD", signals, "SYNC", 1, authenticate=False)
                break
            except CanTimeoutError:
                continue
        else:
            if self.key is not None and self._session is sessions:  # no session opened
                if self.rejected_frames.get("BAD_RADAR_MAC", 0) > bad_macs:
                    reason = cc.AckReason.BAD_MAC
                    raise RadarRejectedError(
                        f"radar answered SYNC{self.context} with authenticators that do not "
                        f"verify: {reason.name}{_hint(reason)}; nothing was changed on the radar",
                        int(reason),
                    )
                if self.unauthenticated > unauthenticated:
                    raise RadarRejectedError(
                        "radar answered SYNC without authenticating its answer (no RADAR_RAUTH): "
                        "it does not authenticate configuration (start the host with --no-auth "
                        "for such a radar)",
                        int(cc.AckReason.NONE),
                    )
            raise CanTimeoutError(
                f"no RADAR_CFG_ACK for RADAR_CMD (SYNC) after {tries} tries of "
                f"{self.ack_timeout_s * 1e3:.0f} ms on {self.bus.channel_info}"
            )
        session = self._await(lambda: self._session, before, "RADAR_SESSION")
        if self.profile_id is not None and session != self.profile_id:
            raise RadarRejectedError(
                f"the radar runs profile id {session}, this host's configuration is for profile "
                f"id {self.profile_id}{self.context}: nothing was changed on the radar; run the "
                "export (or --profile) made for the radar's profile",
                int(cc.AckReason.PROFILE_ID_MISMATCH),
            )
        if self.key is None:
            return
        self._freshness.sync(self._await(lambda: self._radar_freshness, before, "RADAR_FRESHNESS"))

    def _await(
        self, latest: Callable[[], tuple[int, int] | None], after_seq: int, name: str
    ) -> int:
        """The value of the first ``name`` frame accepted after ``after_seq``."""
        # The radar sends it before its ack to SYNC; allow a moment for reordering.
        deadline = time.monotonic() + self.ack_timeout_s
        while (got := latest()) is None or got[1] <= after_seq:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                raise RadarRejectedError(
                    f"radar acknowledged SYNC but sent no {name}"
                    + (
                        ": it does not authenticate configuration (start the host with "
                        "--no-auth for such a radar)"
                        if name == "RADAR_FRESHNESS"
                        else ": it does not speak this database's session protocol"
                    ),
                    int(cc.AckReason.NONE),
                )
            self.pump(remaining)
        return got[0]

    def transact(
        self,
        name: str,
        signals: Mapping[str, cc.SignalValue],
        what: str,
        tries: int | None = None,
        authenticate: bool = True,
    ) -> int:
        """Send one host frame until it is acked OK; returns the counter it was acked with."""
        acked = cc.AckedMsg[name]
        last_reason: cc.AckReason | None = None
        tries = 1 + self.retries if tries is None else tries
        self._ours.clear()
        sent: list[int] = []  # this frame's tries: an OK to any of them is the frame applied
        for attempt in range(tries):
            counter = self._counter.next()
            sent.append(counter)
            self._ours.add((int(acked), counter))
            arbitration_id, payload = cc.encode(name, signals, counter)
            auth = None
            if authenticate and self.key is not None and self._gate is not None:
                # The authenticator is made (and its freshness kept) before the frame goes
                # out: a frame that cannot be authenticated never reaches the bus.
                fv = self._freshness.next()
                session = self._gate.session
                auth = secoc.authenticator(self.key, arbitration_id, payload, counter, fv, session)
            self.send(arbitration_id, payload)
            if auth is not None:
                self.send(*auth)
            ack = self._wait_ack(acked, counter, sent)
            if ack is None:
                log.warning("no ack for %s %s (try %d)", name, what, attempt + 1)
                # Its ack may still come, late: that one is ours, not another node's.
                self._unanswered[(int(acked), counter)] = time.monotonic() + LATE_ACK_S
                continue
            reason = cc.AckReason(ack.int("REASON"))
            if ack.int("RESULT") == cc.AckResult.OK:
                return ack.int("CFG_COUNTER_ECHO")
            if reason not in TRANSIENT:
                raise RadarRejectedError(
                    f"radar rejected {name} ({what}){self.context}: {reason.name}{_hint(reason)}",
                    int(reason),
                )
            log.warning("radar asks to resend %s %s: %s", name, what, reason.name)
            last_reason = reason
        tries_text = f"{tries} tries of {self.ack_timeout_s * 1e3:.0f} ms"
        if last_reason is not None:
            raise RadarRejectedError(
                f"radar kept rejecting {name} ({what}) after {tries_text}: "
                f"{last_reason.name}{_hint(last_reason)}",
                int(last_reason),
            )
        raise CanTimeoutError(
            f"no RADAR_CFG_ACK for {name} ({what}) after {tries_text} on {self.bus.channel_info}"
        )

    def take_foreign(self) -> list[str]:
        """Acks seen for frames this host did not send, since the last call."""
        out, self._foreign = self._foreign, []
        return out

    def _wait_ack(
        self, acked: cc.AckedMsg, counter: int, tries: Sequence[int] = ()
    ) -> cc.Decoded | None:
        """The ack of try ``counter``, or a late OK of an earlier try of the same frame
        (``tries``): the radar applied that one, so a retry it refuses (START while already
        RUNNING: WRONG_STATE) is not a failure. A late refusal of an earlier try is skipped."""
        deadline = time.monotonic() + self.ack_timeout_s
        while True:
            for ack in self._acks:
                echo = ack.int("CFG_COUNTER_ECHO")
                late_ok = echo in tries and ack.int("RESULT") == cc.AckResult.OK
                if ack.int("ACKED_MSG") == acked and (echo == counter or late_ok):
                    self._acks.clear()  # older acks answer frames we no longer wait for
                    return ack
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                return None
            self.pump(remaining)

    # ------------------------------------------------------------------ bus I/O
    def send(self, arbitration_id: int, data: bytes) -> None:
        msg = can.Message(
            arbitration_id=arbitration_id, data=data, is_extended_id=False, timestamp=time.time()
        )
        try:
            self.bus.send(msg, timeout=self.ack_timeout_s)
        except can.CanError as err:
            raise CanError(
                f"cannot send 0x{arbitration_id:03X} on {self.bus.channel_info}: {err}"
            ) from err
        if self.traffic_log is not None:
            self.traffic_log.sent(msg)

    def pump(self, timeout: float) -> bool:
        """Read and dispatch at most one frame; False when none came within ``timeout``."""
        try:
            msg = self.bus.recv(timeout=timeout)
        except can.CanError as err:
            raise CanError(f"cannot read {self.bus.channel_info}: {err}") from err
        if msg is None:
            return False
        if self.traffic_log is not None:
            self.traffic_log.received(msg)
        if msg.is_error_frame or msg.is_remote_frame or msg.is_extended_id:
            return True
        if msg.arbitration_id not in RADAR_IDS:
            return True  # host frames of another node, object output: not ours to judge
        try:
            if self._gate is None:
                frame = self.validator.validate(msg.arbitration_id, bytes(msg.data))
            else:
                # With a key the rolling counters are not tracked: anyone can send a frame
                # with a plausible counter and so push the tracking off the radar's own
                # stream. The session's sequence numbers (RADAR_RAUTH) keep frames fresh.
                frame = cc.decode(msg.arbitration_id, bytes(msg.data))
        except cc.CanFrameError as err:
            key = err.reason.name
            self.rejected_frames[key] = self.rejected_frames.get(key, 0) + 1
            if self.on_rejected is not None:
                self.on_rejected(key)
            self._drops.drop(key, str(err))
            return True
        if self._gate is not None:
            if frame.name == "RADAR_RAUTH":
                authentic, why = self._gate.authenticate(frame)
                if authentic is None:
                    self._unauthentic(why or "UNAUTHENTICATED")
                    return True
                frame = authentic
            else:
                dropped = self._gate.offer(frame, bytes(msg.data))
                if dropped is not None:
                    self._unauthentic(dropped)
                return True  # acted on once its authenticator verifies
        elif frame.name == "RADAR_RAUTH":
            return True  # a radar that authenticates its frames; this host has no key
        self._dispatch(frame)
        return True

    def _dispatch(self, frame: cc.Decoded) -> None:
        self._frame_seq += 1
        if frame.name == "RADAR_CFG_ACK":
            self._on_ack(frame)
        elif frame.name == "RADAR_FRESHNESS":
            self._radar_freshness = (frame.int("FRESHNESS"), self._frame_seq)
        elif frame.name == "RADAR_SESSION":
            self._session = (frame.int("PROFILE_ID"), self._frame_seq)
        elif self.on_status is not None:
            self.on_status(frame)

    def _unauthentic(self, reason: str) -> None:
        """A radar frame not acted on: spoofed, replayed, or its authenticator lost."""
        self.unauthenticated += 1
        self.rejected_frames[reason] = self.rejected_frames.get(reason, 0) + 1
        if self.on_rejected is not None:
            self.on_rejected(reason)
        self._unauthentic_drops.drop(reason)

    def flush_drops(self) -> None:
        """Log the dropped frames not yet summarised (the run ends)."""
        self._drops.flush()
        self._unauthentic_drops.flush()

    def _on_ack(self, frame: cc.Decoded) -> None:
        ours = (frame.int("ACKED_MSG"), frame.int("CFG_COUNTER_ECHO"))
        if ours in self._ours:
            self._acks.append(frame)
            return
        now = time.monotonic()
        self._unanswered = {k: t for k, t in self._unanswered.items() if t > now}
        if self._unanswered.pop(ours, None) is not None:
            return  # the late answer to one of our own tries
        # An answer to a frame this host did not send: another node talks to the radar.
        result = cc.AckResult(frame.int("RESULT")).name
        self._foreign.append(
            f"radar answered {cc.AckedMsg(ours[0]).name} counter {ours[1]} that this host did "
            f"not send: {result} {cc.AckReason(frame.int('REASON')).name}"
        )
        del self._foreign[:-16]


def _hint(reason: cc.AckReason) -> str:
    return f" ({HINTS[reason]})" if reason in HINTS else ""
