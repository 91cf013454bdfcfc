"""The host side of the radar link: push a channel configuration over CAN, verify it, watch it.

Sequence (DESIGN 3.4): RADAR_CMD SYNC -> STOP -> RADAR_CFG_CHANNELS -> three
RADAR_CFG_PROFILE pages -> RADAR_CMD APPLY, each answered by RADAR_CFG_ACK (matched by the
echoed counter; a missing ack is retried with a fresh counter, a bounded number of times)
-> a RADAR_STATUS whose masks, state and CFG_COUNTER_ECHO show exactly this configuration
-> RADAR_CMD START. The frames themselves, SYNC (counter resynchronisation: a new session
never starts out of sequence) and SecOC authentication are `runtime.can_host`'s; a radar
that refuses a frame raises `RadarRejectedError` naming why (BAD_MAC: the keys differ;
AUTH_MISSING: it wants a key).

`check()` (call it often, or let `watch()` call it from a thread) reads the heartbeat. A
heartbeat that stops, a status that no longer shows the configuration (the radar rebooted
to its defaults), or a RUNNING radar whose FRAME_COUNTER stands still makes the link re-push
and restart, and returns a `LinkEvent`. A radar that cannot be reached is an outage: while
it lasts less than ``outage_budget_s`` `check()` returns OUTAGE events and tries again;
when the radar answers, a RECOVERED event; past the budget it raises `RadarOutageError`.
A radar that refuses the configuration raises `RadarRejectedError`; inference never runs
silently on the wrong channels. Acks for frames this host did not send (someone else on the
bus) are reported as FOREIGN_FRAME events.
"""

from __future__ import annotations

import argparse
import enum
import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

import can

from deeperradar.hwconfig import can_codec as cc
from deeperradar.hwconfig import secoc
from deeperradar.hwconfig.channels import ChannelConfig
from deeperradar.hwconfig.errors import (
    CanError,
    CanTimeoutError,
    ConfigError,
    RadarOutageError,
    RadarRejectedError,
)
from deeperradar.hwconfig.profile import Profile

from .can_bus import TrafficLog
from .can_host import HostEndpoint

log = logging.getLogger(__name__)

HEARTBEAT_MISSES = 3  # periods without a valid status before the heartbeat counts as lost
STALL_PERIODS = 5  # frame periods a RUNNING radar's FRAME_COUNTER may stand still
DEFAULT_OUTAGE_BUDGET_S = 5.0  # how long a radar may be unreachable before the run fails
RESYNCS = 2  # new SYNCs when a session is displaced before its first frame (foreign SYNCs)


class RadarMismatchError(CanError):
    """The radar acknowledged a configuration but reports different active channels."""


class LinkEventKind(enum.Enum):
    HEARTBEAT_LOST = "heartbeat lost"
    CONFIG_LOST = "configuration lost"
    STREAM_STALLED = "stream stalled"  # RUNNING, but FRAME_COUNTER does not advance
    OUTAGE = "radar unreachable"  # a re-push failed; tried again until the outage budget
    RECOVERED = "radar back"  # the first successful re-push after an outage
    FOREIGN_FRAME = "foreign frame"  # the radar answered a frame this host did not send


@dataclass(frozen=True)
class LinkEvent:
    """Something `check()` noticed (and repaired, where repush_s > 0): what and details."""

    kind: LinkEventKind
    detail: str
    repush_s: float

    def __str__(self) -> str:
        done = f"; re-pushed in {self.repush_s * 1e3:.1f} ms" if self.repush_s > 0 else ""
        return f"{self.kind.value}: {self.detail}{done}"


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
    """Configures and supervises one radar over a python-can bus (which the caller owns).

    ``key`` turns on SecOC authentication (None: a radar without it). ``outage_budget_s`` is
    how long the radar may stay unreachable before `check()` gives up; ``stall_timeout_s``
    how long a RUNNING radar's FRAME_COUNTER may stand still (default: `STALL_PERIODS` frame
    periods; ``math.inf``: not checked). ``on_rejected(reason)`` is called for every received frame
    the link drops (bad CRC, stale counter, wrong DLC, ...).
    """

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
        key: secoc.SecOcKey | None = None,
        outage_budget_s: float = DEFAULT_OUTAGE_BUDGET_S,
        stall_timeout_s: float | None = None,
        on_rejected: Callable[[str], None] | None = None,
        freshness_store: secoc.FreshnessStore | None = None,
    ) -> None:
        config.check_profile(profile)
        if ack_timeout_s <= 0 or retries < 0:
            raise CanError(
                f"need ack_timeout_s > 0 and retries >= 0, got {ack_timeout_s}, {retries}"
            )
        if not outage_budget_s >= 0:
            raise ConfigError(f"outage budget must be >= 0 s, got {outage_budget_s}")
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
        self.outage_budget_s = outage_budget_s
        # The counter is only seen once per heartbeat: allow at least two heartbeats.
        self.stall_timeout_s = (
            max(STALL_PERIODS * profile.frame_period_s, 2 * self.heartbeat_timeout_s)
            if stall_timeout_s is None
            else stall_timeout_s
        )
        self.key = key
        self.status: RadarStatus | None = None
        self.events: list[LinkEvent] = []
        self._host = HostEndpoint(
            bus,
            ack_timeout_s,
            retries,
            key=key,
            traffic_log=traffic_log,
            on_status=self._on_status,
            on_rejected=on_rejected,
            context=f" for profile {profile.name!r}",
            profile_id=profile.profile_id,
            freshness_store=freshness_store,
        )
        self._status_seq = 0
        self._expect: _Expect | None = None  # what the status must show; None while unverified
        self._lost: str | None = None  # first mismatch seen since the last verification
        self._configured = False  # configure() succeeded once: supervise from then on
        self._want_running = False
        self._outage_since: float | None = None  # when the radar was last known to be fine
        self._unreachable = False  # the last re-push failed: the radar is away
        self._stall: tuple[int, float] | None = None  # (FRAME_COUNTER, since) while RUNNING
        self._stall_since: float | None = None  # first stall of an unbroken series
        self._lock = threading.RLock()
        self._watch_stop = threading.Event()
        self._watcher: threading.Thread | None = None

    @property
    def rejected_frames(self) -> dict[str, int]:
        """Frames from the radar that failed validation, by `FrameReason` name."""
        return self._host.rejected_frames

    # ------------------------------------------------------------------ public API
    @property
    def session(self) -> bytes | None:
        """The open SecOC session (``runtime.can_host``); None without a key or session."""
        return self._host.session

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
            self._stall = self._stall_since = None
            expect, self._expect = self._expect, None
            self._host.transact("RADAR_CMD", {"CMD": cc.Command.STOP}, "STOP")
            if expect is not None:
                self._expect = _Expect(cc.RadarState.CONFIGURED, *expect.channels())
                self._lost = None

    def check(self) -> LinkEvent | None:
        """Read pending frames; re-push if the heartbeat is lost, the radar forgot or stalled.

        Returns what it noticed (None: all is well). Raises `RadarOutageError` once the radar
        has been unreachable (or stalled) for longer than the outage budget, and
        `RadarRejectedError` when it refuses the configuration it ran before.
        """
        with self._lock:
            while self._host.pump(0.0):
                pass
            foreign = self._take_foreign()
            if not self._configured:
                return foreign  # nothing pushed yet: nothing to supervise
            kind, detail = self._trouble()
            if kind is None:
                return foreign
            return self._repair(kind, detail)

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
        self._host.flush_drops()

    def __enter__(self) -> RadarLink:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ------------------------------------------------------------------ supervision
    def _repair(self, kind: LinkEventKind, detail: str) -> LinkEvent:
        """Re-push (and restart) after trouble; an unreachable radar is an outage."""
        now = time.monotonic()
        if kind == LinkEventKind.STREAM_STALLED:
            self._stall_since = self._stall_since if self._stall_since is not None else now
            stalled = now - self._stall_since
            if stalled > self.outage_budget_s:
                raise RadarOutageError(
                    f"radar stream stalled for {stalled:.1f} s, past the outage budget of "
                    f"{self.outage_budget_s:g} s: {detail}"
                )
        if self._outage_since is None:
            last = self.status.received_at if self.status is not None else None
            self._outage_since = last if kind == LinkEventKind.HEARTBEAT_LOST and last else now
        log.warning("radar link: %s: %s; re-pushing the configuration", kind.value, detail)
        # A rebooted radar restarts its own counters: do not reject its new sequence.
        self._host.validator.tracker.reset()
        in_outage = self._unreachable
        t0 = time.monotonic()
        try:
            # While the radar is away, one try per frame keeps the consume loop responsive.
            configured = self._push(tries=1 if in_outage else None)
            if self._want_running:
                self._start(configured)
        except (CanTimeoutError, RadarMismatchError) as err:
            self._unreachable = True
            down = time.monotonic() - self._outage_since
            if down > self.outage_budget_s:
                raise RadarOutageError(
                    f"radar unreachable for {down:.1f} s, past the outage budget of "
                    f"{self.outage_budget_s:g} s ({kind.value}: {detail}): {err}"
                ) from err
            event = LinkEvent(
                LinkEventKind.OUTAGE,
                f"{kind.value}: {detail}; re-push failed: {err}; retrying "
                f"({down:.1f} of {self.outage_budget_s:g} s outage budget)",
                0.0,
            )
        else:
            took = time.monotonic() - t0
            if in_outage:
                down = time.monotonic() - self._outage_since
                event = LinkEvent(
                    LinkEventKind.RECOVERED, f"re-configured after {down:.1f} s away", took
                )
            else:
                event = LinkEvent(kind, detail, took)
            if kind != LinkEventKind.STREAM_STALLED:
                self._stall_since = None
            self._outage_since, self._unreachable = None, False
        log.warning("radar link event: %s", event)
        self.events.append(event)
        return event

    def _trouble(self) -> tuple[LinkEventKind | None, str]:
        now = time.monotonic()
        last = self.status.received_at if self.status is not None else None
        if last is None or now - last > self.heartbeat_timeout_s:
            age = "never" if last is None else f"{(now - last) * 1e3:.0f} ms ago"
            detail = f"last valid RADAR_STATUS {age}"
            if self._host.unauthenticated:
                # With a key, a rebooted radar's statuses (its session gone) are not taken.
                detail += (
                    f"; {self._host.unauthenticated} unauthenticated radar frames dropped "
                    "(a radar that rebooted and lost the session, or a spoofer)"
                )
            return LinkEventKind.HEARTBEAT_LOST, detail
        if self._lost is not None:
            return LinkEventKind.CONFIG_LOST, self._lost
        if self._expect is None:
            return LinkEventKind.CONFIG_LOST, "the previous push did not complete"
        if self._stall is not None:
            value, since = self._stall
            if now - since > self.stall_timeout_s:
                return LinkEventKind.STREAM_STALLED, (
                    f"radar reports RUNNING but FRAME_COUNTER has stayed at {value} for "
                    f"{(now - since) * 1e3:.0f} ms"
                )
        return None, ""

    def _take_foreign(self) -> LinkEvent | None:
        foreign = self._host.take_foreign()
        if not foreign:
            return None
        detail = "; ".join(foreign)
        event = LinkEvent(LinkEventKind.FOREIGN_FRAME, detail, 0.0)
        log.warning("radar link event: %s", event)
        self.events.append(event)
        return event

    # ------------------------------------------------------------------ the sequence
    def _push(self, tries: int | None = None) -> _Expect:
        self._expect = None
        self._stall = None
        host = self._host
        self._open_session(tries)
        cfg = self.config
        channels = {
            "PROFILE_ID": cfg.profile_id,
            "RX_EN_MASK": cfg.rx_mask,
            "TX_EN_MASK": cfg.tx_mask,
        }
        echo = host.transact("RADAR_CFG_CHANNELS", channels, f"rx=0x{cfg.rx_mask:04X}", tries)
        for page in cc.profile_pages(self.profile):
            host.transact("RADAR_CFG_PROFILE", page, f"profile page {page['PRF_PAGE']}", tries)
        host.transact("RADAR_CMD", {"CMD": cc.Command.APPLY}, "APPLY", tries)
        expect = _Expect(cc.RadarState.CONFIGURED, cfg.rx_mask, cfg.tx_mask, echo)
        self._readback(expect, self._status_seq)
        self._expect, self._lost = expect, None
        return expect

    def _open_session(self, tries: int | None) -> None:
        """SYNC, then STOP under the new session; SYNC again (at most `RESYNCS` times) when
        the radar refuses the STOP as BAD_MAC: the SYNC's answer verified, so the key is
        right and the proposal was displaced before it was used (foreign SYNCs)."""
        for attempt in range(1 + RESYNCS):
            self._host.sync(tries)
            try:
                self._host.transact("RADAR_CMD", {"CMD": cc.Command.STOP}, "STOP", tries)
                return
            except RadarRejectedError as err:
                displaced = self.key is not None and err.reason == cc.AckReason.BAD_MAC
                if not displaced or attempt == RESYNCS:
                    raise
                log.warning("radar link: the new session was displaced (BAD_MAC): SYNC again")

    def _start(self, configured: _Expect) -> None:
        self._expect = None
        self._host.transact("RADAR_CMD", {"CMD": cc.Command.START}, "START")
        expect = _Expect(cc.RadarState.RUNNING, *configured.channels())
        self._readback(expect, self._status_seq)
        self._expect, self._lost, self._want_running = expect, None, True
        self._stall = None

    def _readback(self, expect: _Expect, after_seq: int) -> None:
        """Wait for a status newer than ``after_seq`` that shows exactly ``expect``.

        ``after_seq`` is taken once the command's ack has been read: `transact` returns on
        the ack, so every status counted by then left the radar before it acked (its frames
        come in the order it sends them; SecOC's frame-then-RADAR_RAUTH pairs rely on that
        too) and may describe the radar before the command. Its heartbeat can fall due
        between the command arriving and running. Such a status must not count: its
        CFG_COUNTER_ECHO is a 4-bit counter that a new host session restarts (SYNC 0,
        STOP 1, CHANNELS 2), so the previous configuration's status often carries this
        configuration's echo, and would pass for "acknowledged but runs other channels".
        """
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
            self._host.pump(remaining)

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
        if self._want_running and s.state == cc.RadarState.RUNNING:
            if self._stall is None or self._stall[0] != s.frame_counter:
                if self._stall is not None:
                    self._stall_since = None  # it moves: a stall series has ended
                self._stall = (s.frame_counter, s.received_at)
        else:
            self._stall = None


def add_link_arguments(parser: argparse.ArgumentParser) -> None:
    """The radar-link flags of ``deeperradar-run`` beyond the shared CAN flags."""
    parser.add_argument(
        "--outage-budget-s",
        type=float,
        default=DEFAULT_OUTAGE_BUDGET_S,
        metavar="S",
        help="how long the radar may be unreachable or stalled before the run fails "
        f"(default {DEFAULT_OUTAGE_BUDGET_S:g})",
    )


def outage_budget_from_args(namespace: argparse.Namespace) -> float:
    value = float(namespace.outage_budget_s)
    if not value >= 0:
        raise ConfigError(f"--outage-budget-s must be >= 0 seconds, got {value}")
    return value
