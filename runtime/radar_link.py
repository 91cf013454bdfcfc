"""The host side of the radar link: push a channel configuration over CAN, verify it, watch it.

Sequence (DESIGN 3.4): RADAR_CMD STOP -> RADAR_CFG_CHANNELS -> three RADAR_CFG_PROFILE
pages -> RADAR_CMD APPLY, each answered by RADAR_CFG_ACK (matched by the echoed counter;
a missing ack is retried with a fresh counter, a bounded number of times) -> a RADAR_STATUS
whose masks, state and CFG_COUNTER_ECHO show exactly this configuration -> RADAR_CMD START.

`check()` (call it often, or let `watch()` call it from a thread) reads the heartbeat. A
heartbeat that stops, or a status that no longer shows the configuration (the radar
rebooted to its defaults), makes the link re-push and restart, and returns a `LinkEvent`.
A radar that refuses the configuration raises `RadarRejectedError`; inference never runs
silently on the wrong channels.
"""

from __future__ import annotations

import enum
import logging
import threading
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass

import can

from deeperradar.hwconfig import can_codec as cc
from deeperradar.hwconfig.channels import ChannelConfig
from deeperradar.hwconfig.errors import CanError, CanTimeoutError, RadarRejectedError
from deeperradar.hwconfig.profile import Profile

from .can_bus import TrafficLog

log = logging.getLogger(__name__)

# Rejections that a retransmission can cure (the frame was damaged or out of sequence).
_TRANSIENT = {cc.AckReason.BAD_CRC, cc.AckReason.BAD_COUNTER, cc.AckReason.BAD_DLC}
HEARTBEAT_MISSES = 3  # periods without a valid status before the heartbeat counts as lost


class RadarMismatchError(CanError):
    """The radar acknowledged a configuration but reports different active channels."""


class LinkEventKind(enum.Enum):
    HEARTBEAT_LOST = "heartbeat lost"
    CONFIG_LOST = "configuration lost"


@dataclass(frozen=True)
class LinkEvent:
    """Something `check()` noticed and repaired: what, details, and the re-push time."""

    kind: LinkEventKind
    detail: str
    repush_s: float


@dataclass(frozen=True)
class RadarStatus:
    """One accepted RADAR_STATUS, with the monotonic time it arrived."""

    state: cc.RadarState
    rx_mask: int
    tx_mask: int
    cfg_counter_echo: int
    frame_counter: int
    error_code: cc.ErrorCode
    received_at: float


@dataclass(frozen=True)
class _Expect:
    state: cc.RadarState
    rx_mask: int
    tx_mask: int
    echo: int

    def channels(self) -> tuple[int, int, int]:
        return self.rx_mask, self.tx_mask, self.echo

    def mismatch(self, s: RadarStatus) -> str | None:
        if (s.state, s.rx_mask, s.tx_mask, s.cfg_counter_echo) == (
            self.state,
            self.rx_mask,
            self.tx_mask,
            self.echo,
        ):
            return None
        return (
            f"radar reports {s.state.name} rx=0x{s.rx_mask:04X} tx=0x{s.tx_mask:03X} "
            f"echo={s.cfg_counter_echo} error={s.error_code.name}, expected {self.state.name} "
            f"rx=0x{self.rx_mask:04X} tx=0x{self.tx_mask:03X} echo={self.echo}"
        )


class RadarLink:
    """Configures and supervises one radar over a python-can bus (which the caller owns)."""

    def __init__(
        self,
        bus: can.BusABC,
        profile: Profile,
        config: ChannelConfig,
        ack_timeout_s: float = 0.1,
        retries: int = 3,
        *,
        heartbeat_timeout_s: float | None = None,
        traffic_log: TrafficLog | None = None,
    ) -> None:
        config.check_profile(profile)
        if ack_timeout_s <= 0 or retries < 0:
            raise CanError(
                f"need ack_timeout_s > 0 and retries >= 0, got {ack_timeout_s}, {retries}"
            )
        period_s = (cc.message("RADAR_STATUS").cycle_time or 100) / 1e3
        self.bus = bus
        self.profile = profile
        self.config = config
        self.ack_timeout_s = ack_timeout_s
        self.retries = retries
        self.heartbeat_timeout_s = (
            heartbeat_timeout_s if heartbeat_timeout_s is not None else HEARTBEAT_MISSES * period_s
        )
        self.readback_timeout_s = max(ack_timeout_s, 1.5 * period_s)
        self.traffic_log = traffic_log
        self.status: RadarStatus | None = None
        self.events: list[LinkEvent] = []
        self.rejected_frames: dict[str, int] = {}
        self._validator = cc.FrameValidator()
        self._counter = cc.RollingCounter()
        self._acks: list[cc.Decoded] = []
        self._status_seq = 0
        self._expect: _Expect | None = None  # what the status must show; None while unverified
        self._lost: str | None = None  # first mismatch seen since the last verification
        self._configured = False  # configure() succeeded once: supervise from then on
        self._want_running = False
        self._lock = threading.RLock()
        self._watch_stop = threading.Event()
        self._watcher: threading.Thread | None = None

    # ------------------------------------------------------------------ public API
    def configure(self) -> float:
        """Push and verify the configuration; returns the seconds it took."""
        with self._lock:
            t0 = time.monotonic()
            self._push()
            self._configured = True
            return time.monotonic() - t0

    def start(self) -> None:
        """Start the radar (after `configure`) and verify that it runs this configuration."""
        with self._lock:
            if self._expect is None:
                raise CanError("start() before configure(): the radar's channels are unverified")
            self._start(self._expect)

    def stop(self) -> None:
        """Stop the radar's streaming; the configuration stays applied."""
        with self._lock:
            self._want_running = False
            expect, self._expect = self._expect, None
            self._transact("RADAR_CMD", {"CMD": cc.Command.STOP}, "STOP")
            if expect is not None:
                self._expect = _Expect(cc.RadarState.CONFIGURED, *expect.channels())
                self._lost = None

    def check(self) -> LinkEvent | None:
        """Read pending frames; re-push if the heartbeat is lost or the radar forgot."""
        with self._lock:
            while self._pump(0.0):
                pass
            if not self._configured:
                return None  # nothing pushed yet: nothing to supervise
            kind, detail = self._trouble()
            if kind is None:
                return None
            log.warning("radar link: %s: %s; re-pushing the configuration", kind.value, detail)
            # A rebooted radar restarts its own counters: do not reject its new sequence.
            self._validator.tracker.reset()
            t0 = time.monotonic()
            configured = self._push()
            if self._want_running:
                self._start(configured)
            event = LinkEvent(kind, detail, time.monotonic() - t0)
            self.events.append(event)
            return event

    def watch(
        self,
        interval_s: float = 0.05,
        on_event: Callable[[LinkEvent], None] | None = None,
        on_error: Callable[[CanError], None] | None = None,
    ) -> None:
        """Call `check()` every ``interval_s`` from a daemon thread until `close()`."""

        def loop() -> None:
            while not self._watch_stop.wait(interval_s):
                try:
                    event = self.check()
                except CanError as err:
                    log.error("radar link watchdog: %s", err)
                    if on_error is not None:
                        on_error(err)
                    continue
                if event is not None and on_event is not None:
                    on_event(event)

        if self._watcher is not None:
            raise CanError("the radar link is already being watched")
        self._watch_stop.clear()
        self._watcher = threading.Thread(target=loop, name="radar-link-watch", daemon=True)
        self._watcher.start()

    def close(self) -> None:
        """Stop the watchdog; the bus stays open (its opener closes it)."""
        self._watch_stop.set()
        watcher, self._watcher = self._watcher, None
        if watcher is not None:
            watcher.join(timeout=5.0)

    def __enter__(self) -> RadarLink:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ------------------------------------------------------------------ the sequence
    def _push(self) -> _Expect:
        self._expect = None
        self._transact("RADAR_CMD", {"CMD": cc.Command.STOP}, "STOP")
        cfg = self.config
        channels = {
            "PROFILE_ID": cfg.profile_id,
            "RX_EN_MASK": cfg.rx_mask,
            "TX_EN_MASK": cfg.tx_mask,
        }
        echo = self._transact("RADAR_CFG_CHANNELS", channels, f"rx=0x{cfg.rx_mask:04X}")
        for page in cc.profile_pages(self.profile):
            self._transact("RADAR_CFG_PROFILE", page, f"profile page {page['PRF_PAGE']}")
        seq = self._status_seq
        self._transact("RADAR_CMD", {"CMD": cc.Command.APPLY}, "APPLY")
        expect = _Expect(cc.RadarState.CONFIGURED, cfg.rx_mask, cfg.tx_mask, echo)
        self._readback(expect, seq)
        self._expect, self._lost = expect, None
        return expect

    def _start(self, configured: _Expect) -> None:
        self._expect = None
        seq = self._status_seq
        self._transact("RADAR_CMD", {"CMD": cc.Command.START}, "START")
        expect = _Expect(cc.RadarState.RUNNING, *configured.channels())
        self._readback(expect, seq)
        self._expect, self._lost, self._want_running = expect, None, True

    def _readback(self, expect: _Expect, after_seq: int) -> None:
        """Wait for a status newer than ``after_seq`` that shows exactly ``expect``."""
        deadline = time.monotonic() + self.readback_timeout_s
        while True:
            s = self.status
            if s is not None and self._status_seq > after_seq:
                problem = expect.mismatch(s)
                if problem is None:
                    return
                if s.cfg_counter_echo == expect.echo and (s.rx_mask, s.tx_mask) != (
                    expect.rx_mask,
                    expect.tx_mask,
                ):
                    # It took this very configuration and runs other channels: a radar fault.
                    raise RadarMismatchError(f"configuration acknowledged but {problem}")
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                last = expect.mismatch(s) if s is not None else "no RADAR_STATUS received"
                raise CanTimeoutError(
                    f"radar status did not confirm the configuration within "
                    f"{self.readback_timeout_s * 1e3:.0f} ms: {last}"
                )
            self._pump(remaining)

    def _transact(self, name: str, signals: Mapping[str, cc.SignalValue], what: str) -> int:
        """Send one host frame until it is acked OK; returns the counter it was acked with."""
        acked = cc.AckedMsg[name]
        last_reason: cc.AckReason | None = None
        for attempt in range(1 + self.retries):
            counter = self._counter.next()
            self._send(*cc.encode(name, signals, counter))
            ack = self._wait_ack(acked, counter)
            if ack is None:
                log.warning("no ack for %s %s (try %d)", name, what, attempt + 1)
                continue
            reason = cc.AckReason(ack.int("REASON"))
            if ack.int("RESULT") == cc.AckResult.OK:
                return counter
            if reason not in _TRANSIENT:
                raise RadarRejectedError(
                    f"radar rejected {name} ({what}) for profile {self.profile.name!r}: "
                    f"{reason.name}",
                    int(reason),
                )
            log.warning("radar asks to resend %s %s: %s", name, what, reason.name)
            last_reason = reason
        tries = f"{1 + self.retries} tries of {self.ack_timeout_s * 1e3:.0f} ms"
        if last_reason is not None:
            raise RadarRejectedError(
                f"radar kept rejecting {name} ({what}) after {tries}: {last_reason.name}",
                int(last_reason),
            )
        raise CanTimeoutError(
            f"no RADAR_CFG_ACK for {name} ({what}) after {tries} on {self.bus.channel_info}"
        )

    def _wait_ack(self, acked: cc.AckedMsg, counter: int) -> cc.Decoded | None:
        deadline = time.monotonic() + self.ack_timeout_s
        while True:
            for ack in self._acks:
                if ack.int("ACKED_MSG") == acked and ack.int("CFG_COUNTER_ECHO") == counter:
                    self._acks.clear()  # older acks answer frames we no longer wait for
                    return ack
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                return None
            self._pump(remaining)

    def _trouble(self) -> tuple[LinkEventKind | None, str]:
        now = time.monotonic()
        last = self.status.received_at if self.status is not None else None
        if last is None or now - last > self.heartbeat_timeout_s:
            age = "never" if last is None else f"{(now - last) * 1e3:.0f} ms ago"
            return LinkEventKind.HEARTBEAT_LOST, f"last valid RADAR_STATUS {age}"
        if self._lost is not None:
            return LinkEventKind.CONFIG_LOST, self._lost
        if self._expect is None:
            return LinkEventKind.CONFIG_LOST, "the previous push did not complete"
        return None, ""

    # ------------------------------------------------------------------ bus I/O
    def _send(self, arbitration_id: int, data: bytes) -> None:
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

    def _pump(self, timeout: float) -> bool:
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
        if msg.arbitration_id not in _RADAR_IDS:
            return True  # host frames of another node, object output: not ours to judge
        try:
            frame = self._validator.validate(msg.arbitration_id, bytes(msg.data))
        except cc.CanFrameError as err:
            key = err.reason.name
            self.rejected_frames[key] = self.rejected_frames.get(key, 0) + 1
            log.warning("radar link drops a frame: %s", err)
            return True
        if frame.name == "RADAR_CFG_ACK":
            self._acks.append(frame)
        else:
            self._on_status(frame)
        return True

    def _on_status(self, frame: cc.Decoded) -> None:
        s = RadarStatus(
            state=cc.RadarState(frame.int("STATE")),
            rx_mask=frame.int("RX_ACTIVE_MASK"),
            tx_mask=frame.int("TX_ACTIVE_MASK"),
            cfg_counter_echo=frame.int("CFG_COUNTER_ECHO"),
            frame_counter=frame.int("FRAME_COUNTER"),
            error_code=cc.ErrorCode(frame.int("ERROR_CODE")),
            received_at=time.monotonic(),
        )
        self.status = s
        self._status_seq += 1
        if self._expect is not None and self._lost is None:
            self._lost = self._expect.mismatch(s)


_RADAR_IDS = {cc.frame_id("RADAR_CFG_ACK"), cc.frame_id("RADAR_STATUS")}
