"""One run of the vehicle runtime, from a ``RuntimeConfig`` to a ``RunReport``.

``run(config)`` opens the ADC socket, the CAN bus and the radar link, pushes and verifies
the channel configuration, starts the radar and drives ``runtime.pipeline.consume`` until
the stop condition. Whatever ends the run (the stop condition, an error, SIGINT, SIGTERM),
one ``finally`` path stops the radar where the bus still works, closes every part, counts
what was left, and writes the records (the sinks' summaries such as ``bringup.json``, and
``--stats-json``). Errors come back in the report rather than as exceptions, so the caller
always has the stats; a run that delivered no frame is an error too.

Where the computation plugs in: ``stages()`` picks the processor and sinks from the config:
bring-up (RA maps), or with an export directory the model (``runtime.runner``: manifest,
profile hash and .onnx sha256 checked before anything is pushed) and its box sinks
(``runtime.sinks``: JSON lines, CAN object messages).
"""

from __future__ import annotations

import json
import logging
import signal
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from types import FrameType
from typing import TYPE_CHECKING, Any, Protocol

import can

from deeperradar.hwconfig.adc_auth import SessionMac
from deeperradar.hwconfig.can_options import hands_back_own_frames
from deeperradar.hwconfig.channels import ChannelConfig
from deeperradar.hwconfig.cli_common import EXIT_BAD_INPUT, EXIT_INTERRUPTED
from deeperradar.hwconfig.errors import CanError, ConfigError, DeeperRadarError, StreamError
from deeperradar.hwconfig.files import write_atomic
from deeperradar.hwconfig.profile import DEFAULT_PROFILE, Profile, profile_for
from deeperradar.hwconfig.secoc import FreshnessStore

from .bringup import BringupWriter, RaMaps
from .can_bus import TrafficLog, open_bus
from .config import RuntimeConfig
from .dsp import spectra
from .emulated import BusCloser, EmulatedRadar
from .frame_queue import FrameQueue
from .pipeline import Processor, RecordSink, Sink, StreamWatchdog, consume, drain_unconsumed
from .radar_link import LinkEvent, RadarLink
from .reassembly import AssembledFrame, Reassembler
from .runner import Export, ModelProcessor, ModelRunner, SessionConfig, load_export
from .sensor_replay import SENSOR_INDEX, SensorReplay
from .sinks import BoxesJsonl, CanObjectSink
from .stats import DropReason, LinkStats
from .trust_store import load_policy
from .udp_receiver import UdpReceiver

if TYPE_CHECKING:
    from .mcap_sink import FoxgloveSink

log = logging.getLogger(__name__)
STOPPED_BY_SIGINT = f"signal {int(signal.SIGINT)}"  # Ctrl-C: the user ended the run


@dataclass
class RunReport:
    """What a run did: its stats, the JSON summary, and the error that ended it (if any)."""

    stats: LinkStats
    summary: dict[str, Any]
    error: DeeperRadarError | None
    stopped_by: str  # "frames", "duration", "signal <n>", "error"

    @property
    def interrupted(self) -> bool:
        """Whether Ctrl-C (SIGINT) ended the run; the radar was stopped all the same."""
        return self.stopped_by == STOPPED_BY_SIGINT

    @property
    def exit_code(self) -> int:
        """130 after Ctrl-C; else 0: no error (SIGTERM, the service manager's stop, included);
        2: any error, a run that delivered no frame included."""
        if self.interrupted:
            return EXIT_INTERRUPTED
        return 0 if self.error is None else EXIT_BAD_INPUT


class _Closable(Protocol):
    def close(self) -> None: ...


def stages(
    config: RuntimeConfig, profile: Profile, channels: ChannelConfig, export: Export | None = None
) -> tuple[Processor | None, list[Sink]]:
    """The per-frame processor and the sinks this config asks for (before the radar starts,
    so a bad output path fails first; the model's session is built and warmed up here)."""
    processor: Processor | None = None
    sinks: list[Sink] = []
    if config.record is not None:
        sinks.append(RecordSink(config.record, profile, channels))
    if config.bringup_out is not None:
        processor = RaMaps(profile)
        sinks.append(BringupWriter(config.bringup_out, profile, channels.rx))
    if export is not None:
        sensors_dir = config.sensors
        if sensors_dir is None and config.emulate is not None and config.emulate.replay is not None:
            if (config.emulate.replay / SENSOR_INDEX).exists():
                sensors_dir = config.emulate.replay
        sensors = None if sensors_dir is None else SensorReplay(sensors_dir)
        runner = ModelRunner(export, SessionConfig(intra_op_threads=config.ort_threads))
        processor = ModelProcessor(runner, sensors)
        if config.boxes_out is not None:
            sinks.append(BoxesJsonl(config.boxes_out, config.min_score))
    return processor, sinks


def _viz_sink(
    config: RuntimeConfig,
    profile: Profile,
    channels: ChannelConfig,
    stats: LinkStats,
    model: ModelProcessor | None,
) -> FoxgloveSink | None:
    """``--mcap`` / ``--foxglove``: foxglove-sdk is imported only when one is asked for."""
    if config.mcap is None and config.foxglove_port is None:
        return None
    try:
        from .mcap_sink import FoxgloveSink
    except ImportError as err:
        raise ConfigError(
            f"--mcap/--foxglove need the [viz] extra (pip install 'deeperradar[viz]'): {err}"
        ) from err
    sensors = None if model is None else model.sensors
    return FoxgloveSink(
        profile, mcap=config.mcap, live_port=config.foxglove_port, sensors=sensors, stats=stats,
        min_score=config.min_score, metadata=_recording_metadata(profile, channels, model),
    )  # fmt: skip


def _recording_metadata(
    profile: Profile, channels: ChannelConfig, model: ModelProcessor | None
) -> dict[str, str]:
    """What a recording was made of: the profile, the Rx, the export (MCAP metadata)."""
    meta = {"profile": profile.name, "profile_hash": profile.hash, "rx": str(list(channels.rx))}
    if model is not None:
        m = model.runner.manifest
        meta.update(stack=m.stack, precision=m.precision, export_sha256=m.onnx.sha256)
    return meta


@dataclass
class _Session:
    """What one run has opened so far: the tear-down stops and closes it in reverse."""

    config: RuntimeConfig
    stopped_by: str
    stats: LinkStats = field(default_factory=LinkStats)
    stop_event: threading.Event = field(default_factory=threading.Event)
    parts: list[tuple[str, _Closable, bool]] = field(default_factory=list)  # (what, part, fatal)
    sinks: list[Sink] = field(default_factory=list)
    profile: Profile | None = None
    channels: ChannelConfig | None = None
    link: RadarLink | None = None
    model: ModelProcessor | None = None
    started: bool = False  # the radar may be streaming: stop it on the way out
    queue: FrameQueue[AssembledFrame] = field(init=False)

    def __post_init__(self) -> None:
        self.queue = FrameQueue(
            self.config.queue_size,
            on_drop=lambda _f: self.stats.record_drop(DropReason.QUEUE_OVERFLOW),
        )

    def summary(self, error: DeeperRadarError | None) -> dict[str, Any]:
        return _summary(self.stats, self.channels, self.link, error, self.stopped_by, self.model)


def run(
    config: RuntimeConfig,
    announce: Callable[[str], None] | None = None,
    warn: Callable[[str], None] | None = None,
    *,
    profile: Profile | None = None,
) -> RunReport:
    """The whole run (module doc); ``announce`` gets the one-line "configured ..." message,
    ``warn`` what must be said before the run (an unsigned export; default: the log).
    ``profile``: the radar's profile when the caller has loaded it (else loaded here, from
    ``config.profile`` or the export's manifest)."""
    stop_condition = "frames" if config.frames else "duration" if config.duration_s else "end"
    session = _Session(config, stop_condition)
    error: DeeperRadarError | None = None

    def on_signal(signum: int, _frame: FrameType | None) -> None:
        log.info("signal %d: stopping", signum)
        session.stopped_by = f"signal {signum}"
        session.stop_event.set()

    with _signals_to(on_signal):
        try:
            _stream(session, announce, warn or log.warning, profile)
        except DeeperRadarError as err:
            error, session.stopped_by = err, "error"
        except KeyboardInterrupt:  # SIGINT outside the main thread's handler
            session.stopped_by = "signal 2"
        finally:
            error = _tear_down(session, error)
    return RunReport(session.stats, session.summary(error), error, session.stopped_by)


def _what_runs(
    config: RuntimeConfig, warn: Callable[[str], None], loaded: Profile | None = None
) -> tuple[Profile, ChannelConfig, Export | None]:
    """The profile (``loaded``, when handed down), the channels and the export (checked
    before anything is pushed)."""
    if config.export is not None:
        trust = load_policy(
            config.trust_store,
            () if config.trust_key is None else (config.trust_key,),
            config.allow_unsigned,
            config.radar_id,
        )
        named: Profile | str | None = config.profile
        if loaded is not None:
            named = loaded if config.profile is None else profile_for(config.profile, loaded)
        profile, export = load_export(config.export, named, trust=trust)
        if export.note is not None:
            warn(export.note)
        return profile, export.channels, export
    profile = profile_for(config.profile or DEFAULT_PROFILE, loaded)
    return profile, _channel_config(config, profile), None


def _stream(
    session: _Session,
    announce: Callable[[str], None] | None,
    warn: Callable[[str], None],
    loaded: Profile | None = None,
) -> None:
    """Open every part in order, configure and start the radar, consume until the stop."""
    config = session.config
    config.preflight()
    profile, channels, export = _what_runs(config, warn, loaded)
    session.profile, session.channels = profile, channels
    if config.fft_threads is not None:
        spectra.set_fft_workers(config.fft_threads)
    receiver = UdpReceiver(
        Reassembler(profile, None, stats=session.stats),
        session.queue,
        session.stats,
        config.udp_port,
        config.udp_host,
        radar=config.radar_addr,
    )
    session.parts.append(("ADC receiver", receiver, False))
    processor, session.sinks = stages(config, profile, channels, export)
    if isinstance(processor, ModelProcessor):
        session.model = processor
    viz = _viz_sink(config, profile, channels, session.stats, session.model)
    if viz is not None:
        session.sinks.append(viz)
    receiver.start()
    if config.emulate is not None:
        emulated = EmulatedRadar(config, config.emulate, profile, receiver.address)
        session.parts.append(("emulated radar", emulated, False))
        if config.radar_addr is None:  # the radar is the emulator's socket, nothing else
            receiver.radar = emulated.streamer.source_address
    bus, traffic = _open_bus(session, viz)
    if export is not None and config.can_objects:
        session.sinks.append(CanObjectSink(bus, config.min_score, traffic))
    link = session.link = _radar_link(session, profile, channels, bus, traffic)
    if config.can_key is not None:  # SecOC on: every ADC frame must carry its MAC
        receiver.set_mac_key(SessionMac(config.can_key, lambda: link.session))
    took = link.configure()
    receiver.set_expected(channels.rx, channels.tx)
    session.started = True
    link.start()
    session.stats.record_event(f"configured in {took * 1e3:.1f} ms")
    if announce is not None:
        for line in _announcements(session, profile, channels, took, receiver.address, viz):
            announce(line)
    consume(
        session.queue,
        session.stats,
        processor,
        session.sinks,
        check=lambda: _describe(link.check()),
        max_frames=config.frames,
        duration_s=config.duration_s,
        stop=session.stop_event.is_set,
        watchdog=StreamWatchdog(
            profile.frame_period_s, config.stall_periods, config.stall_budget_s
        ),
    )


def _open_bus(session: _Session, viz: FoxgloveSink | None) -> tuple[can.BusABC, TrafficLog | None]:
    """The CAN bus and the traffic log (``--can-log``, and the recording's CAN topic)."""
    config = session.config
    bus = open_bus(config.can_interface, config.bus_channel, config.can_bitrate)
    session.parts.append(("CAN bus", BusCloser(bus), False))
    # udp_multicast hands us our own frames back: the log keeps each one once.
    own_echo = hands_back_own_frames(config.can_interface)
    traffic = None
    if config.can_log is not None:
        traffic = TrafficLog(config.can_log, own_echo=own_echo)
        session.parts.append(("CAN log", traffic, True))
    if viz is not None:  # every CAN frame into the recording too
        traffic = viz.can_tap(traffic, own_echo)
    return bus, traffic


def _radar_link(
    session: _Session,
    profile: Profile,
    channels: ChannelConfig,
    bus: can.BusABC,
    traffic: TrafficLog | None,
) -> RadarLink:
    config = session.config
    freshness = None if config.host_freshness is None else FreshnessStore(config.host_freshness)
    link = RadarLink(
        bus,
        profile,
        channels,
        config.ack_timeout_s,
        config.retries,
        traffic_log=traffic,
        key=config.can_key,
        outage_budget_s=config.outage_budget_s,
        on_rejected=session.stats.record_can_rejected,
        freshness_store=freshness,
    )
    if freshness is not None and freshness.loss is not None:
        session.stats.record_event(f"freshness loss: {freshness.loss}")  # read by the link
    session.parts.append(("radar link", link, False))
    return link


def _announcements(
    session: _Session,
    profile: Profile,
    channels: ChannelConfig,
    took: float,
    address: tuple[str, int],
    viz: FoxgloveSink | None,
) -> list[str]:
    """The lines a user is told once the radar runs: what was configured, the model, the view."""
    config, model = session.config, session.model
    host, port = address
    key = config.can_key
    auth = "no authentication" if key is None else f"SecOC key {key.fingerprint}"
    lines = [
        f"configured {profile.name}: rx={list(channels.rx)} "
        f"tx_mask=0x{channels.tx_mask:03X} verified in {took * 1e3:.1f} ms on "
        f"{config.can_interface}:{config.bus_channel}; receiving on udp {host}:{port}; {auth}"
    ]
    if model is not None:
        m = model.runner.manifest
        lines.append(
            f"model {m.stack} n_r={m.n_r} n_tx={len(m.active_tx)} {m.precision} "
            f"({m.onnx.file}, sha256 {m.onnx.sha256[:12]}) warmed up in "
            f"{model.runner.warmup_s * 1e3:.1f} ms"
        )
    if viz is not None and viz.live_port is not None:
        lines.append(f"foxglove: live on ws://127.0.0.1:{viz.live_port}")
    return lines


def _tear_down(session: _Session, error: DeeperRadarError | None) -> DeeperRadarError | None:
    """Stop the radar, close every part in reverse, count what was left, write the records;
    the run's error (the first one, or one found here)."""
    if session.started and session.link is not None:
        stopped = _stop_radar(session.link, session.stats, error)
        if stopped is error and session.profile is not None:  # STOP acknowledged
            # The radar sends the frame in flight after STOP: give its datagrams a frame
            # period to arrive, so it is accounted for, not lost at close.
            time.sleep(min(1.0, session.profile.frame_period_s))
        error = stopped
    for what, part, fatal in reversed(session.parts):
        try:
            part.close()
        except (DeeperRadarError, can.CanError, OSError, ValueError) as err:
            log.warning("while closing the %s: %s", what, err)
            if fatal and error is None:
                error = DeeperRadarError(f"{what}: {err}")
    drain_unconsumed(session.queue, session.stats)
    if error is None and session.stats.delivered == 0 and session.stopped_by != STOPPED_BY_SIGINT:
        error = StreamError("no frame was delivered")
    summary = session.summary(error)
    for sink in session.sinks:
        try:
            sink.close(summary)
        except DeeperRadarError as err:
            log.error("%s", err)
            error = error or err
    if session.config.stats_json is not None:
        try:
            _write_json(session.config.stats_json, session.summary(error))
        except DeeperRadarError as err:
            error = error or err
    return error


def _stop_radar(
    link: RadarLink, stats: LinkStats, error: DeeperRadarError | None
) -> DeeperRadarError | None:
    """STOP the radar; a radar that may still be streaming is an error of its own."""
    try:
        link.stop()
    except (DeeperRadarError, can.CanError, OSError) as err:
        log.warning("could not stop the radar: %s", err)
        stats.record_event(f"could not stop the radar: {err}")
        return error or CanError(f"could not stop the radar: {err}")
    stats.record_event("radar stopped")
    return error


def _summary(
    stats: LinkStats,
    channels: ChannelConfig | None,
    link: RadarLink | None,
    error: DeeperRadarError | None,
    stopped_by: str,
    model: ModelProcessor | None = None,
) -> dict[str, Any]:
    out = stats.as_dict()
    if model is not None:
        out["model"] = model.summary()
    out["config"] = None if channels is None else channels.to_dict()
    out["link_events"] = (
        [] if link is None else [f"{e.kind.value}: {e.detail}" for e in link.events]
    )
    out["stopped_by"] = stopped_by
    out["error"] = None if error is None else str(error)
    return out


def _write_json(path: Path, doc: dict[str, Any]) -> None:
    try:
        write_atomic(path, json.dumps(doc, indent=1) + "\n")
    except OSError as err:
        raise ConfigError(f"cannot write {path}: {err}") from err


def _channel_config(config: RuntimeConfig, profile: Profile) -> ChannelConfig:
    if config.channels is not None:
        try:
            text = config.channels.read_text(encoding="utf-8")
        except (OSError, UnicodeDecodeError) as err:
            raise ConfigError(f"cannot read --channels {config.channels}: {err}") from err
        channels = ChannelConfig.from_json(text)
        channels.check_profile(profile)
        return channels
    rx = range(profile.n_rx) if config.rx is None else config.rx  # no --rx: the whole array
    return ChannelConfig.for_profile(profile, rx, config.tx)


@contextmanager
def _signals_to(handler: Callable[[int, FrameType | None], None]) -> Iterator[None]:
    """SIGINT and SIGTERM call ``handler`` inside the block (main thread only)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    old = {s: signal.signal(s, handler) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for s, h in old.items():
            signal.signal(s, h)


def _describe(event: LinkEvent | None) -> str | None:
    return None if event is None else str(event)  # "kind: detail[; re-pushed in N ms]"
