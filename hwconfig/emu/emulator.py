"""The emulated radar front-end: a CAN node that speaks ``radar.dbc`` and drives an ADC streamer.

State machine (RADAR_STATUS.STATE)::

    IDLE --CFG_CHANNELS + 3 CFG_PROFILE pages + APPLY--> CONFIGURED --START--> RUNNING
    RUNNING --STOP--> CONFIGURED (IDLE if never configured); any --RESET/reboot--> IDLE
    a streamer that fails to start --> ERROR (leave with RESET)

It boots into its default configuration (all Rx, all Tx, IDLE) and answers every host frame
with RADAR_CFG_ACK; configurations it cannot run are rejected with an `AckReason`. STATUS is
sent every GenMsgCycleTime (the DBC's heartbeat period) and at once on every state change.

Host sessions: RADAR_CMD SYNC is accepted with any rolling counter and restarts the host
counter stream there, so a new host session never starts out of sequence (with a key, each
proposed session has its own stream, checked after the MAC: a stranger's SYNC moves none).
SYNC answers with RADAR_SESSION (profile id, a new random radar challenge). With a key
(`hwconfig.secoc`), every other host frame waits for its RADAR_AUTH (at most
``auth_timeout_s``) and runs only if the MAC verifies under this session
(`hwconfig.secoc_session`) and a fresh freshness value; it is otherwise refused with
AUTH_MISSING, BAD_MAC or STALE_FRESHNESS and changes nothing. SYNC also answers with
RADAR_FRESHNESS (the last accepted value, kept across reboots in ``freshness_file``), and
every ack, status, freshness and session frame of an open session is followed by its
RADAR_RAUTH. A reboot closes the session.

Fault injection (`EmulatorFaults`, for tests): refuse every configuration, never ack, ack
but apply another Rx mask, drop the periodic heartbeat (or every status), and reboot after
a number of streamed frames. `reboot()` does the same on demand.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

import can

from .. import can_codec as cc
from .. import secoc
from .. import secoc_session as ss
from ..adc_auth import SessionMac
from ..channels import indices_of, mask_of
from ..drop_log import DropLog
from ..errors import CanError, ConfigError
from ..profile import Profile

log = logging.getLogger(__name__)

# Frame-level rejections map onto the ack reasons the host understands.
_FRAME_TO_ACK = {
    cc.FrameReason.BAD_DLC: cc.AckReason.BAD_DLC,
    cc.FrameReason.BAD_CRC: cc.AckReason.BAD_CRC,
    cc.FrameReason.REPEATED_COUNTER: cc.AckReason.BAD_COUNTER,
    cc.FrameReason.STALE_COUNTER: cc.AckReason.BAD_COUNTER,
    cc.FrameReason.BAD_VALUE: cc.AckReason.BAD_COMMAND,
}
_AUTH_TO_ACK = {
    secoc.AuthResult.BAD_MAC: cc.AckReason.BAD_MAC,
    secoc.AuthResult.STALE: cc.AckReason.STALE_FRESHNESS,
}
_HOST_MESSAGES = {
    "RADAR_CMD": cc.AckedMsg.RADAR_CMD,
    "RADAR_CFG_CHANNELS": cc.AckedMsg.RADAR_CFG_CHANNELS,
    "RADAR_CFG_PROFILE": cc.AckedMsg.RADAR_CFG_PROFILE,
}
_N_PROFILE_PAGES = 3


@dataclass(frozen=True)
class _Unauthenticated:
    """A host frame that passed its CRC and counter and waits for its RADAR_AUTH."""

    name: str
    frame: cc.Decoded
    data: bytes
    deadline: float  # time.monotonic() after which it is rejected as AUTH_MISSING


class Streamer(Protocol):
    """What the emulator needs of an ADC streamer (``hwconfig.emu.adc_stream.AdcStreamer``)."""

    def set_channels(self, rx: Sequence[int], tx: Sequence[int]) -> None: ...
    def start(self) -> None: ...
    def stop(self) -> None: ...
    @property
    def frame_counter(self) -> int: ...


class NullStreamer:
    """A streamer that streams nothing: CAN-only emulation and tests."""

    def __init__(self) -> None:
        self.rx: tuple[int, ...] = ()
        self.tx: tuple[int, ...] = ()
        self.running = False

    def set_channels(self, rx: Sequence[int], tx: Sequence[int]) -> None:
        self.rx, self.tx = tuple(rx), tuple(tx)

    def start(self) -> None:
        self.running = True

    def stop(self) -> None:
        self.running = False

    @property
    def frame_counter(self) -> int:
        return 0


@dataclass
class EmulatorFaults:
    """Knobs that make the emulated radar misbehave; all off by default."""

    refuse_all: bool = False  # reject every RADAR_CFG_CHANNELS with REFUSED
    never_ack: bool = False  # process host frames but send no RADAR_CFG_ACK
    ack_delay_s: float = 0.0  # send each RADAR_CFG_ACK this late (a loaded radar or bus)
    apply_rx_mask: int | None = None  # ack OK but run this Rx mask instead
    apply_tx_mask: int | None = None  # ack OK but transmit with this Tx mask instead
    drop_heartbeats: bool = False  # no periodic STATUS (state-change STATUS still sent)
    drop_all_status: bool = False  # no STATUS at all
    reboot_after_frames: int | None = None  # reboot once when the streamer reaches N frames


class RadarEmulator:
    """CAN node of the emulated radar; run it with `start()` (thread) or `poll()` (step)."""

    def __init__(
        self,
        bus: can.BusABC,
        profile: Profile,
        streamer: Streamer,
        *,
        heartbeat_s: float | None = None,
        faults: EmulatorFaults | None = None,
        autostart_after_reboot: bool = False,
        key: secoc.SecOcKey | None = None,
        auth_timeout_s: float = 0.04,
        freshness_file: Path | None = None,
    ) -> None:
        cycle_ms = cc.message("RADAR_STATUS").cycle_time
        self.heartbeat_s = heartbeat_s if heartbeat_s is not None else (cycle_ms or 100) / 1e3
        if self.heartbeat_s <= 0:
            raise CanError(f"heartbeat period must be positive, got {self.heartbeat_s}")
        self.bus = bus
        self.profile = profile
        self.streamer = streamer
        self.faults = faults if faults is not None else EmulatorFaults()
        self.autostart_after_reboot = autostart_after_reboot
        # SecOC: None is a radar without authentication. The freshness state survives reboots
        # (a real radar keeps it in non-volatile memory).
        self._verifier: secoc.FreshnessVerifier | None = None
        if key is not None:
            # freshness_file: the non-volatile memory a real radar keeps it in (else RAM).
            store = secoc.FreshnessStore(freshness_file) if freshness_file is not None else None
            self._verifier = secoc.FreshnessVerifier(
                key,
                store.load() if store is not None else 0,
                on_accept=store.save if store is not None else None,
            )
        self.auth_timeout_s = auth_timeout_s
        self._freshness_counter = cc.RollingCounter()
        self._session_counter = cc.RollingCounter()
        self._sessions = ss.RadarSessions(self._verifier) if self._verifier is not None else None
        set_mac = getattr(streamer, "set_mac", None)  # SecOC on: the ADC frames carry a MAC
        if key is not None and set_mac is not None:
            set_mac(SessionMac(key, self._adc_session))
        self._unauthenticated: _Unauthenticated | None = None
        self.rejected: dict[str, int] = {}  # reason name -> count, frames and configurations
        self._drops = DropLog(log, "radar emulator rejects")  # logged at a bounded rate
        self.reboots = 0
        self._expected_pages = [
            cc.quantized("RADAR_CFG_PROFILE", page) for page in cc.profile_pages(profile)
        ]
        self._lock = threading.RLock()
        self._stop = threading.Event()
        self._reboot_requested = threading.Event()
        self._thread: threading.Thread | None = None
        self._boot(initial=True)

    # ------------------------------------------------------------------ state
    def _boot(self, initial: bool = False) -> None:
        """Forget everything: default channels, IDLE, fresh counters (a power cycle)."""
        self.state = cc.RadarState.IDLE
        self.error_code = cc.ErrorCode.NONE if initial else cc.ErrorCode.REBOOTED
        self.rx: tuple[int, ...] = tuple(range(self.profile.n_rx))
        self.tx: tuple[int, ...] = tuple(range(self.profile.n_tx))
        self.cfg_counter_echo = 0
        self._applied = False
        self._pending: tuple[tuple[int, ...], tuple[int, ...], int] | None = None
        self._pages_ok: set[int] = set()
        self._unauthenticated = None
        self._close_session()
        self._host = cc.CounterTracker()
        self._streams: dict[ss.RadarSigner | None, cc.CounterTracker] = {}  # with a key
        self._ack_counter = cc.RollingCounter()
        self._status_counter = cc.RollingCounter()
        self._next_heartbeat = time.monotonic()
        self.streamer.stop()
        self.streamer.set_channels(self.rx, self.tx)

    def reboot(self) -> None:
        """Power-cycle the radar: it comes back with its default configuration."""
        with self._lock:
            log.warning("radar emulator reboots to its default configuration")
            self.reboots += 1
            self._boot()
            if self.autostart_after_reboot:
                self._start_streaming()
            self._send_status()

    def request_reboot(self) -> None:
        """Ask for a reboot at the next `poll` (safe from signal handlers and other threads)."""
        self._reboot_requested.set()

    @property
    def rx_mask(self) -> int:
        return mask_of(self.rx)

    @property
    def tx_mask(self) -> int:
        return mask_of(self.tx)

    # ------------------------------------------------------------------ running
    def start(self) -> None:
        """Run the node in a background thread until `stop()`."""
        if self._thread is not None and self._thread.is_alive():
            return
        self._stop.clear()
        self._thread = threading.Thread(target=self.run, name="radar-emulator", daemon=True)
        self._thread.start()

    def run(self) -> None:
        """Serve the bus until `stop()` is called (from a signal handler or another thread)."""
        while not self._stop.is_set():
            due = self._next_heartbeat
            waiting = self._unauthenticated
            if waiting is not None:
                due = min(due, waiting.deadline)
            self.poll(max(0.0, min(0.05, due - time.monotonic())))

    def stop(self) -> None:
        self._stop.set()
        thread, self._thread = self._thread, None
        if thread is not None and thread is not threading.current_thread():
            thread.join(timeout=5.0)
        self.streamer.stop()

    def poll(self, timeout: float = 0.0) -> None:
        """One step: handle at most one received frame, then send a due heartbeat."""
        try:
            msg = self.bus.recv(timeout=timeout)
        except can.CanError as err:
            log.error("radar emulator cannot read the bus: %s", err)
            time.sleep(timeout)
            msg = None
        with self._lock:
            if msg is not None and not msg.is_error_frame and not msg.is_remote_frame:
                self.handle(msg.arbitration_id, bytes(msg.data))
            self._expire_unauthenticated()
            now = time.monotonic()
            if now >= self._next_heartbeat:
                # Deadlines on a grid: a slow step does not shift every later heartbeat.
                self._next_heartbeat = max(self._next_heartbeat + self.heartbeat_s, now)
                if not self.faults.drop_heartbeats:
                    self._send_status()
            limit = self.faults.reboot_after_frames
            if limit is not None and self.streamer.frame_counter >= limit:
                self.faults.reboot_after_frames = None
                self._reboot_requested.set()
            if self._reboot_requested.is_set():
                self._reboot_requested.clear()
                self.reboot()

    # ------------------------------------------------------------------ host frames
    def handle(self, arbitration_id: int, data: bytes) -> None:
        """Process one host frame and answer it (pure apart from the bus and streamer)."""
        try:
            name = cc.message(arbitration_id).name
        except cc.CanFrameError:
            return  # not ours: other nodes share the bus
        if name == "RADAR_AUTH":
            if self._verifier is not None:  # a radar without SecOC does not know the frame
                with self._lock:
                    self._authenticate(self._verifier, arbitration_id, data)
            return
        if name not in _HOST_MESSAGES:
            return  # our own kind of frame (another radar) or object output
        acked = _HOST_MESSAGES[name]
        echo = data[1] & 0x0F if len(data) > 1 else 0
        with self._lock:
            try:
                frame = cc.decode(arbitration_id, data)
                if name == "RADAR_CMD" and frame.int("CMD") == cc.Command.SYNC:
                    self._sync(frame)
                    return
                # One counter stream for all host frames: the host counts every frame it sends.
                # With a key it is the session's stream, checked once the MAC says which.
                if self._sessions is None:
                    self._host.check("host", frame.counter, arbitration_id)
            except cc.CanFrameError as err:
                self._drops.drop(err.reason.name, str(err))
                self._ack(acked, echo, self._reject_frame(_FRAME_TO_ACK[err.reason]))
                return
            if self._verifier is None:
                self._execute(name, frame)
                return
            # A new frame while another waits for its authenticator: that one stays unproven.
            self._expire_unauthenticated(force=True)
            self._unauthenticated = _Unauthenticated(
                name, frame, bytes(data), time.monotonic() + self.auth_timeout_s
            )

    def _execute(self, name: str, frame: cc.Decoded) -> None:
        if name == "RADAR_CMD":
            reason = self._command(cc.Command(frame.int("CMD")))
        elif name == "RADAR_CFG_CHANNELS":
            reason = self._channels(frame)
        else:
            reason = self._profile_page(frame)
        self._ack(_HOST_MESSAGES[name], frame.counter, reason)
        if name == "RADAR_CMD":
            self._send_status()  # state changes are announced at once

    def _sync(self, frame: cc.Decoded) -> None:
        """RADAR_CMD SYNC: a host session begins; its counter stream starts at this frame."""
        # The answers to this SYNC are authenticated under the session it proposes.
        signer, radar_nonce = None, ss.new_nonce()
        if self._sessions is not None:
            proposal = self._sessions.propose(frame.int("HOST_NONCE"))
            if proposal is None:  # every slot holds a younger proposal: unanswered, no change
                self.rejected["SYNC_LIMITED"] = self.rejected.get("SYNC_LIMITED", 0) + 1
                self._drops.drop("SYNC_LIMITED", "a SYNC while 4 younger proposals are open")
                return
            radar_nonce, signer = proposal
            # Each proposal has its own counter stream, from its SYNC: a stranger's SYNC
            # does not move the stream of the host whose frames verify.
            live = {p for _, p in self._sessions.pending} | {self._sessions.current}
            self._streams = {p: t for p, t in self._streams.items() if p in live}
            self._streams[signer] = cc.CounterTracker()
            self._streams[signer].check("host", frame.counter, frame.arbitration_id)
        self._expire_unauthenticated(force=True)
        if self._sessions is None:
            self._host.reset()
            self._host.check("host", frame.counter, frame.arbitration_id)
        values = {"PROFILE_ID": self.profile.profile_id, "RADAR_NONCE": radar_nonce}
        self._send(*cc.encode("RADAR_SESSION", values, self._session_counter.next()), signer)
        if self._verifier is not None:
            values = {"FRESHNESS": self._verifier.last}
            self._send(
                *cc.encode("RADAR_FRESHNESS", values, self._freshness_counter.next()), signer
            )
        self._ack(cc.AckedMsg.RADAR_CMD, frame.counter, cc.AckReason.NONE, signer)

    def _adc_session(self) -> bytes | None:
        """The session the ADC MAC is under: the current one (a host proved the key in it)."""
        current = self._sessions.current if self._sessions is not None else None
        return None if current is None else current.session

    def _close_session(self) -> None:
        """A reboot ends the session: host MACs cannot verify until the next SYNC."""
        if self._sessions is not None:
            self._sessions.close()

    def _authenticate(
        self, verifier: secoc.FreshnessVerifier, arbitration_id: int, data: bytes
    ) -> None:
        """A RADAR_AUTH: verify it against the frame waiting for it, then run that frame."""
        echo = data[1] & 0x0F if len(data) > 1 else 0
        try:
            auth = cc.decode(arbitration_id, data)
        except cc.CanFrameError as err:
            self._drops.drop(err.reason.name, f"RADAR_AUTH: {err}")
            self._ack(cc.AckedMsg.RADAR_AUTH, echo, self._reject_frame(_FRAME_TO_ACK[err.reason]))
            return
        waiting = self._unauthenticated
        if waiting is None or waiting.frame.counter != auth.counter:
            reason = self._reject(cc.AckReason.AUTH_ORPHAN, f"RADAR_AUTH counter {auth.counter}")
            self._ack(cc.AckedMsg.RADAR_AUTH, auth.counter, reason)
            return
        self._unauthenticated = None
        try:
            assert self._sessions is not None  # there is a verifier
            result = self._sessions.verify(
                waiting.frame.arbitration_id, waiting.data, auth.int("FV_LSB"), auth.int("MAC")
            )
        except ConfigError as err:  # the freshness value could not be kept: do not use it
            log.error("radar emulator: %s", err)
            reason = self._reject(cc.AckReason.REFUSED, str(err))
            self._ack(_HOST_MESSAGES[waiting.name], waiting.frame.counter, reason)
            return
        if result is secoc.AuthResult.OK:
            stream = self._streams.get(self._sessions.current, self._host)
            try:
                stream.check("host", waiting.frame.counter, waiting.frame.arbitration_id)
            except cc.CanFrameError as err:
                self._drops.drop(err.reason.name, str(err))
                reason = self._reject_frame(_FRAME_TO_ACK[err.reason])
                self._ack(_HOST_MESSAGES[waiting.name], waiting.frame.counter, reason)
                return
            self._execute(waiting.name, waiting.frame)
            return
        reason = _AUTH_TO_ACK[result]
        self._reject(reason, f"{waiting.name} counter {waiting.frame.counter}: {result.value}")
        self._ack(_HOST_MESSAGES[waiting.name], waiting.frame.counter, reason)

    def _expire_unauthenticated(self, force: bool = False) -> None:
        """Reject the frame waiting for its authenticator if it waited too long (or ``force``)."""
        waiting = self._unauthenticated
        if waiting is None or not (force or time.monotonic() >= waiting.deadline):
            return
        self._unauthenticated = None
        reason = self._reject(
            cc.AckReason.AUTH_MISSING,
            f"{waiting.name} counter {waiting.frame.counter} came without its RADAR_AUTH",
        )
        self._ack(_HOST_MESSAGES[waiting.name], waiting.frame.counter, reason)

    def _channels(self, frame: cc.Decoded) -> cc.AckReason:
        if self.state == cc.RadarState.RUNNING:
            return self._reject(cc.AckReason.WRONG_STATE, "configuration while running")
        if self.faults.refuse_all:
            return self._reject(cc.AckReason.REFUSED, "fault injection: refuse all")
        if frame.int("PROFILE_ID") != self.profile.profile_id:
            return self._reject(
                cc.AckReason.PROFILE_ID_MISMATCH,
                f"PROFILE_ID {frame.int('PROFILE_ID')}, radar runs {self.profile.profile_id}",
            )
        rx_mask, tx_mask = frame.int("RX_EN_MASK"), frame.int("TX_EN_MASK")
        if rx_mask >> self.profile.n_rx or rx_mask.bit_count() < 2:
            return self._reject(cc.AckReason.RX_MASK_INVALID, f"RX_EN_MASK 0x{rx_mask:04X}")
        if tx_mask >> self.profile.n_tx or tx_mask == 0:
            return self._reject(cc.AckReason.TX_MASK_INVALID, f"TX_EN_MASK 0x{tx_mask:03X}")
        self._pending = (tuple(indices_of(rx_mask)), tuple(indices_of(tx_mask)), frame.counter)
        self._pages_ok = set()  # a new configuration needs its profile pages again
        return cc.AckReason.NONE

    def _profile_page(self, frame: cc.Decoded) -> cc.AckReason:
        if self.state == cc.RadarState.RUNNING:
            return self._reject(cc.AckReason.WRONG_STATE, "profile while running")
        page = frame.int("PRF_PAGE")
        if not cc.same_values(frame.signals, self._expected_pages[page]):
            return self._reject(
                cc.AckReason.PROFILE_PARAM_MISMATCH,
                f"profile page {page} {frame.signals} differs from {self._expected_pages[page]}",
            )
        self._pages_ok.add(page)
        return cc.AckReason.NONE

    def _command(self, command: cc.Command) -> cc.AckReason:
        if command == cc.Command.STOP:
            self.streamer.stop()
            if self.state != cc.RadarState.ERROR:
                applied = self._applied
                self.state = cc.RadarState.CONFIGURED if applied else cc.RadarState.IDLE
            return cc.AckReason.NONE
        if command == cc.Command.RESET:
            self._boot()
            return cc.AckReason.NONE
        if self.state in (cc.RadarState.RUNNING, cc.RadarState.ERROR):
            return self._reject(cc.AckReason.WRONG_STATE, f"{command.name} in {self.state.name}")
        if command == cc.Command.APPLY:
            if self._pending is None or len(self._pages_ok) != _N_PROFILE_PAGES:
                return self._reject(
                    cc.AckReason.INCOMPLETE_CONFIG,
                    f"APPLY with channels={self._pending is not None}, "
                    f"profile pages {sorted(self._pages_ok)}",
                )
            rx, tx, counter = self._pending
            if self.faults.apply_rx_mask is not None:
                rx = tuple(indices_of(self.faults.apply_rx_mask))
            if self.faults.apply_tx_mask is not None:
                tx = tuple(indices_of(self.faults.apply_tx_mask))
            self.rx, self.tx, self.cfg_counter_echo = rx, tx, counter
            self.streamer.set_channels(rx, tx)
            self._applied = True
            self.state = cc.RadarState.CONFIGURED
            self.error_code = cc.ErrorCode.NONE
            log.info("radar emulator applied rx=%s tx=%s", list(rx), list(tx))
            return cc.AckReason.NONE
        return cc.AckReason.NONE if self._start_streaming() else cc.AckReason.REFUSED

    def _start_streaming(self) -> bool:
        try:
            self.streamer.start()
        except Exception as err:  # any streamer failure is the radar's ERROR state, not a crash
            log.error("radar emulator: streamer failed to start: %s", err)
            self.state, self.error_code = cc.RadarState.ERROR, cc.ErrorCode.STREAM_FAULT
            return False
        self.state = cc.RadarState.RUNNING
        return True

    def _reject_frame(self, reason: cc.AckReason) -> cc.AckReason:
        """A frame refused before its content was read (CRC, DLC, counter): counted, no state."""
        self.rejected[reason.name] = self.rejected.get(reason.name, 0) + 1
        return reason

    def _reject(self, reason: cc.AckReason, detail: str) -> cc.AckReason:
        self._drops.drop(reason.name, detail)
        self.rejected[reason.name] = self.rejected.get(reason.name, 0) + 1
        self.error_code = cc.ErrorCode.CONFIG_REJECTED
        return reason

    # ------------------------------------------------------------------ radar frames
    def _ack(
        self,
        acked: cc.AckedMsg,
        echo: int,
        reason: cc.AckReason,
        signer: ss.RadarSigner | None = None,
    ) -> None:
        if self.faults.never_ack:
            return
        result = cc.AckResult.OK if reason == cc.AckReason.NONE else cc.AckResult.REJECTED
        values = {"CFG_COUNTER_ECHO": echo, "ACKED_MSG": acked, "RESULT": result, "REASON": reason}
        frame = cc.encode("RADAR_CFG_ACK", values, self._ack_counter.next())
        if self.faults.ack_delay_s > 0:
            later = threading.Timer(self.faults.ack_delay_s, self._send, (*frame, signer))
            later.daemon = True
            later.start()
            return
        self._send(*frame, signer)

    def _send_status(self) -> None:
        if self.faults.drop_all_status:
            return
        values = {
            "STATE": self.state,
            "RX_ACTIVE_MASK": self.rx_mask,
            "TX_ACTIVE_MASK": self.tx_mask,
            "CFG_COUNTER_ECHO": self.cfg_counter_echo,
            "FRAME_COUNTER": self.streamer.frame_counter % 256,
            "ERROR_CODE": self.error_code,
        }
        self._send(*cc.encode("RADAR_STATUS", values, self._status_counter.next()))

    def _send(self, arbitration_id: int, data: bytes, signer: ss.RadarSigner | None = None) -> None:
        """Send a radar frame, followed by its RADAR_RAUTH under ``signer`` (default: the
        current session's) when authentication is on and a session is open."""
        self._send_one(arbitration_id, data)
        if signer is None and self._sessions is not None:
            signer = self._sessions.current
        if signer is not None and cc.message(arbitration_id).name in ss.AUTHENTICATED:
            self._send_one(*signer.authenticator(arbitration_id, data))

    def _send_one(self, arbitration_id: int, data: bytes) -> None:
        msg = can.Message(arbitration_id=arbitration_id, data=data, is_extended_id=False)
        try:
            self.bus.send(msg, timeout=0.1)
        except can.CanError as err:
            # A full or absent bus must not kill the node: the host notices the silence.
            log.error("radar emulator cannot send 0x%03X: %s", arbitration_id, err)
