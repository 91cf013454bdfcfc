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
from dataclasses import dataclass
from pathlib import Path
from types import FrameType
from typing import TYPE_CHECKING, Any, Protocol

import can

from deeperradar.hwconfig.adc_auth import SessionMac
from deeperradar.hwconfig.can_options import hands_back_own_frames
from deeperradar.hwconfig.channels import ChannelConfig
from deeperradar.hwconfig.cli_common import EXIT_BAD_INPUT, EXIT_INTERRUPTED
from deeperradar.hwconfig.emu.adc_sources import AdcSource, ReplaySource, SimulatedSource
from deeperradar.hwconfig.emu.adc_stream import AdcStreamer, StreamFaults
from deeperradar.hwconfig.emu.emulator import EmulatorFaults, RadarEmulator
from deeperradar.hwconfig.errors import CanError, ConfigError, DeeperRadarError, StreamError
from deeperradar.hwconfig.files import write_atomic
from deeperradar.hwconfig.freshness_store import radar_store
from deeperradar.hwconfig.profile import DEFAULT_PROFILE, Profile, load_profile
from deeperradar.hwconfig.secoc import FreshnessStore

from .bringup import BringupWriter, RaMaps
from .can_bus import TrafficLog, open_bus
from .config import EmulateConfig, RuntimeConfig
from .dsp import spectra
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


def run(
    config: RuntimeConfig,
    announce: Callable[[str], None] | None = None,
    warn: Callable[[str], None] | None = None,
) -> RunReport:
    """The whole run (module doc); ``announce`` gets the one-line "configured ..." message,
    ``warn`` what must be said before the run (an unsigned export; default: the log)."""
    stats = LinkStats()
    stop_event = threading.Event()
    stopped_by = ["frames" if config.frames else "duration" if config.duration_s else "end"]
    error: DeeperRadarError | None = None
    channels: ChannelConfig | None = None
    link: RadarLink | None = None
    started = False
    parts: list[tuple[str, _Closable, bool]] = []  # (what, part, its close error is fatal)
    sinks: list[Sink] = []
    model: ModelProcessor | None = None
    queue: FrameQueue[AssembledFrame] = FrameQueue(
        config.queue_size, on_drop=lambda _f: stats.record_drop(DropReason.QUEUE_OVERFLOW)
    )

    def on_signal(signum: int, _frame: FrameType | None) -> None:
        log.info("signal %d: stopping", signum)
        stopped_by[0] = f"signal {signum}"
        stop_event.set()

    with _signals_to(on_signal):
        try:
            config.preflight()
            export: Export | None = None
            if config.export is not None:  # checked before anything is pushed to the radar
                trust = load_policy(
                    config.trust_store,
                    () if config.trust_key is None else (config.trust_key,),
                    config.allow_unsigned,
                    config.radar_id,
                )
                profile, export = load_export(config.export, config.profile, trust=trust)
                if export.note is not None:
                    (warn or log.warning)(export.note)
                channels = export.channels
            else:
                profile = load_profile(config.profile or DEFAULT_PROFILE)
                channels = _channel_config(config, profile)
            if config.fft_threads is not None:
                spectra.set_fft_workers(config.fft_threads)
            receiver = UdpReceiver(
                Reassembler(profile, None, stats=stats),
                queue,
                stats,
                config.udp_port,
                config.udp_host,
                radar=config.radar_addr,
            )
            parts.append(("ADC receiver", receiver, False))
            processor, sinks = stages(config, profile, channels, export)
            if isinstance(processor, ModelProcessor):
                model = processor
            viz = _viz_sink(config, profile, channels, stats, model)
            if viz is not None:
                sinks.append(viz)
            receiver.start()
            if config.emulate is not None:
                emulated = _Emulated(config, config.emulate, profile, receiver.address)
                parts.append(("emulated radar", emulated, False))
                if config.radar_addr is None:  # the radar is the emulator's socket, nothing else
                    receiver.radar = emulated.streamer.source_address
            bus = open_bus(config.can_interface, config.bus_channel, config.can_bitrate)
            parts.append(("CAN bus", _BusCloser(bus), False))
            # udp_multicast hands us our own frames back: the log keeps each one once.
            own_echo = hands_back_own_frames(config.can_interface)
            traffic = (
                TrafficLog(config.can_log, own_echo=own_echo)
                if config.can_log is not None
                else None
            )
            if traffic is not None:
                parts.append(("CAN log", traffic, True))
            if viz is not None:  # every CAN frame into the recording too
                traffic = viz.can_tap(traffic, own_echo)
            if export is not None and config.can_objects:
                sinks.append(CanObjectSink(bus, config.min_score, traffic))
            freshness = (
                None if config.host_freshness is None else FreshnessStore(config.host_freshness)
            )
            link = RadarLink(
                bus,
                profile,
                channels,
                config.ack_timeout_s,
                config.retries,
                traffic_log=traffic,
                key=config.can_key,
                outage_budget_s=config.outage_budget_s,
                on_rejected=stats.record_can_rejected,
                freshness_store=freshness,
            )
            if freshness is not None and freshness.loss is not None:
                stats.record_event(f"freshness loss: {freshness.loss}")  # read by the link
            parts.append(("radar link", link, False))
            if config.can_key is not None:  # SecOC on: every ADC frame must carry its MAC
                receiver.set_mac_key(SessionMac(config.can_key, _session_of(link)))
            took = link.configure()
            receiver.set_expected(channels.rx, channels.tx)
            started = True  # from here on the radar may be streaming: stop it on the way out
            link.start()
            stats.record_event(f"configured in {took * 1e3:.1f} ms")
            if announce is not None:
                host, port = receiver.address
                announce(
                    f"configured {profile.name}: rx={list(channels.rx)} "
                    f"tx_mask=0x{channels.tx_mask:03X} verified in {took * 1e3:.1f} ms on "
                    f"{config.can_interface}:{config.bus_channel}; receiving on udp {host}:{port}; "
                    + (
                        "no authentication"
                        if config.can_key is None
                        else f"SecOC key {config.can_key.fingerprint}"
                    )
                )
                if model is not None:
                    m = model.runner.manifest
                    announce(
                        f"model {m.stack} n_rx={m.n_rx} n_tx={len(m.active_tx)} {m.precision} "
                        f"({m.onnx.file}, "
                        f"sha256 {m.onnx.sha256[:12]}) warmed up in "
                        f"{model.runner.warmup_s * 1e3:.1f} ms"
                    )
                if viz is not None and viz.live_port is not None:
                    announce(f"foxglove: live on ws://127.0.0.1:{viz.live_port}")
            live = link
            consume(
                queue,
                stats,
                processor,
                sinks,
                check=lambda: _describe(live.check()),
                max_frames=config.frames,
                duration_s=config.duration_s,
                stop=stop_event.is_set,
                watchdog=StreamWatchdog(
                    profile.frame_period_s, config.stall_periods, config.stall_budget_s
                ),
            )
        except DeeperRadarError as err:
            error, stopped_by[0] = err, "error"
        except KeyboardInterrupt:  # SIGINT outside the main thread's handler
            stopped_by[0] = "signal 2"
        finally:
            if started and link is not None:
                stopped = _stop_radar(link, stats, error)
                if stopped is error:  # STOP acknowledged (started: the profile is known)
                    # The radar sends the frame in flight after STOP: give its datagrams a
                    # frame period to arrive, so it is accounted for, not lost at close.
                    time.sleep(min(1.0, profile.frame_period_s))
                error = stopped
            for what, part, fatal in reversed(parts):
                try:
                    part.close()
                except (DeeperRadarError, can.CanError, OSError, ValueError) as err:
                    log.warning("while closing the %s: %s", what, err)
                    if fatal and error is None:
                        error = DeeperRadarError(f"{what}: {err}")
            drain_unconsumed(queue, stats)
            if error is None and stats.delivered == 0 and stopped_by[0] != STOPPED_BY_SIGINT:
                error = StreamError("no frame was delivered")
            summary = _summary(stats, channels, link, error, stopped_by[0], model)
            for sink in sinks:
                try:
                    sink.close(summary)
                except DeeperRadarError as err:
                    log.error("%s", err)
                    error = error or err
            if config.stats_json is not None:
                try:
                    final = _summary(stats, channels, link, error, stopped_by[0], model)
                    _write_json(config.stats_json, final)
                except DeeperRadarError as err:
                    error = error or err
    summary = _summary(stats, channels, link, error, stopped_by[0], model)
    return RunReport(stats, summary, error, stopped_by[0])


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


def _session_of(link: RadarLink) -> Callable[[], bytes | None]:
    return lambda: link.session


class _Emulated:
    """The emulated radar of ``--emulate``: its own bus handle, CAN node and ADC streamer."""

    def __init__(
        self, config: RuntimeConfig, emu: EmulateConfig, profile: Profile, dest: tuple[str, int]
    ) -> None:
        source: AdcSource = (
            ReplaySource(emu.replay, profile)
            if emu.replay is not None
            else SimulatedSource(profile, seed=emu.seed)
        )
        faults = StreamFaults(drop=emu.drop, seed=emu.seed)
        self.streamer = AdcStreamer(profile, source, ("127.0.0.1", dest[1]), faults=faults)
        self.bus = open_bus(config.can_interface, config.bus_channel, config.can_bitrate)
        self.node = RadarEmulator(
            self.bus,
            profile,
            self.streamer,
            faults=EmulatorFaults(reboot_after_frames=emu.reboot_after_frames),
            key=config.can_key,
            # A provisioned key: the radar keeps its freshness across runs like the host.
            freshness_file=(
                radar_store(config.can_key).path
                if config.can_key is not None and config.host_freshness is not None
                else None
            ),
        )
        self.node.start()

    def close(self) -> None:
        self.node.stop()
        self.streamer.close()
        self.bus.shutdown()


class _BusCloser:
    def __init__(self, bus: can.BusABC) -> None:
        self.bus = bus

    def close(self) -> None:
        self.bus.shutdown()
