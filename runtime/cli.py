"""``deeperradar-run``: configure the radar over CAN, receive its ADC stream, report.

    deeperradar-run --profile mini --rx 0,2,5,9 --can-interface virtual --emulate \\
        --duration 2 --bringup-out bringup/ --can-log can.asc

Opens the CAN bus (``runtime.can_bus``), pushes and verifies the channel configuration
(``runtime.radar_link``), starts the radar, reassembles its UDP frames and, in bring-up
mode (``--bringup-out``), writes an RA map per frame and a PNG of the latest;
``--record DIR`` keeps every delivered frame as a replay directory (``hwconfig.adc_sources``)
that ``--emulate-replay`` or ``deeperradar-radar-emu --source`` streams again. The radar link
is checked every 50 ms, so a radar that reboots is re-configured and the stream resumes.
Stats (frames, drops by reason, latency p50/p99, fps) are printed on exit.

``--emulate`` runs the emulated radar (``hwconfig.emulator`` + ``hwconfig.adc_stream``) in
this process on the same bus channel: the one-command first try.
"""

from __future__ import annotations

import argparse
import json
import logging
import signal
import sys
import threading
from collections.abc import Callable
from pathlib import Path
from types import FrameType
from typing import Any

import can

from deeperradar.hwconfig.adc_sources import (
    AdcSource,
    ReplaySource,
    ReplayWriter,
    SimulatedSource,
)
from deeperradar.hwconfig.adc_stream import AdcStreamer, StreamFaults
from deeperradar.hwconfig.channels import ChannelConfig
from deeperradar.hwconfig.emulator import EmulatorFaults, RadarEmulator
from deeperradar.hwconfig.errors import DeeperRadarError
from deeperradar.hwconfig.profile import Profile, load_profile

from .bringup import BringupWriter, consume, drain_unconsumed
from .can_bus import DEFAULT_BITRATE, TrafficLog, open_bus
from .frame_queue import FrameQueue
from .radar_link import LinkEvent, RadarLink
from .reassembly import AssembledFrame, Reassembler
from .stats import DropReason, LinkStats
from .udp_receiver import UdpReceiver

log = logging.getLogger("deeperradar.run")

DEFAULT_UDP_PORT = 4098  # the DCA1000's data port
DEFAULT_CHANNELS = {"virtual": "deeperradar", "udp_multicast": "239.74.163.2"}


def _int_list(text: str) -> list[int]:
    try:
        return [int(v) for v in text.split(",") if v.strip()]
    except ValueError as err:
        raise argparse.ArgumentTypeError(
            f"expected comma-separated integers, got {text!r}"
        ) from err


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="deeperradar-run",
        description="Configure the radar over CAN and receive its ADC stream (bring-up mode).",
    )
    p.add_argument("--profile", default="mini", help="profile name or TOML path (mini)")
    ch = p.add_mutually_exclusive_group()
    ch.add_argument("--rx", type=_int_list, help="active Rx, e.g. 0,2,5,9 (default: all)")
    ch.add_argument("--channels", type=Path, help="ChannelConfig JSON (e.g. from an export)")
    p.add_argument("--tx", type=_int_list, help="active Tx (default: all)")
    p.add_argument("--can-interface", default="virtual", help="python-can interface (virtual)")
    p.add_argument("--can-channel", help="bus channel (virtual: deeperradar)")
    p.add_argument("--can-bitrate", type=int, default=DEFAULT_BITRATE)
    p.add_argument("--can-log", type=Path, help="log all CAN traffic (.asc/.blf/.log/.csv)")
    p.add_argument("--ack-timeout", type=float, default=0.1, help="seconds per ack try")
    p.add_argument("--retries", type=int, default=3)
    p.add_argument("--udp-host", default="127.0.0.1", help="address to receive ADC on")
    p.add_argument("--udp-port", type=int, default=DEFAULT_UDP_PORT)
    p.add_argument("--queue-size", type=int, default=8)
    stop = p.add_mutually_exclusive_group()
    stop.add_argument("--frames", type=int, help="stop after N delivered frames")
    stop.add_argument("--duration", type=float, help="stop after S seconds of streaming")
    p.add_argument("--bringup-out", type=Path, help="bring-up mode: RA maps + PNG here")
    p.add_argument(
        "--record", type=Path, metavar="DIR", help="keep the delivered frames as a replay here"
    )
    p.add_argument("--stats-json", type=Path, help="write the final stats as JSON")
    emu = p.add_argument_group("in-process emulated radar")
    emu.add_argument("--emulate", action="store_true", help="run the emulated radar here")
    emu.add_argument("--emulate-replay", type=Path, help="stream this replay directory")
    emu.add_argument("--emulate-seed", type=int, default=0)
    emu.add_argument(
        "--emulate-reboot-after", type=int, metavar="N", help="radar reboots after N frames"
    )
    emu.add_argument("--emulate-drop", type=float, default=0.0, help="datagram loss probability")
    p.add_argument("-v", "--verbose", action="store_true")
    return p


def _channel_config(args: argparse.Namespace, profile: Profile) -> ChannelConfig:
    if args.channels is not None:
        try:
            text = args.channels.read_text()
        except OSError as err:
            raise DeeperRadarError(f"cannot read {args.channels}: {err}") from err
        config = ChannelConfig.from_json(text)
        config.check_profile(profile)
        return config
    rx = range(profile.n_rx) if args.rx is None else args.rx  # no --rx: the whole array
    return ChannelConfig.for_profile(profile, rx, args.tx)


class _Emulated:
    """The emulated radar of ``--emulate``: its own bus handle, CAN node and ADC streamer."""

    def __init__(self, args: argparse.Namespace, profile: Profile, dest: tuple[str, int]) -> None:
        source: AdcSource = (
            ReplaySource(args.emulate_replay, profile)
            if args.emulate_replay is not None
            else SimulatedSource(profile, seed=args.emulate_seed)
        )
        faults = StreamFaults(drop=args.emulate_drop, seed=args.emulate_seed)
        self.streamer = AdcStreamer(profile, source, ("127.0.0.1", dest[1]), faults=faults)
        self.bus = open_bus(args.can_interface, args.can_channel, args.can_bitrate)
        self.node = RadarEmulator(
            self.bus,
            profile,
            self.streamer,
            faults=EmulatorFaults(reboot_after_frames=args.emulate_reboot_after),
        )
        self.node.start()

    def close(self) -> None:
        self.node.stop()
        self.streamer.close()
        self.bus.shutdown()


def run(args: argparse.Namespace) -> tuple[LinkStats, dict[str, Any]]:
    """The whole run; returns its stats and the JSON summary (DeeperRadarError on link faults)."""
    profile = load_profile(args.profile)
    config = _channel_config(args, profile)
    if args.can_channel is None:
        args.can_channel = DEFAULT_CHANNELS.get(args.can_interface)
    stats = LinkStats()
    queue: FrameQueue[AssembledFrame] = FrameQueue(
        args.queue_size, on_drop=lambda _f: stats.record_drop(DropReason.QUEUE_OVERFLOW)
    )
    stop_event = threading.Event()

    def on_signal(signum: int, _frame: FrameType | None) -> None:
        log.info("signal %d: stopping", signum)
        stop_event.set()

    signal.signal(signal.SIGTERM, on_signal)
    receiver = UdpReceiver(
        Reassembler(profile, None, stats=stats), queue, stats, args.udp_port, args.udp_host
    )
    cleanup: list[Any] = [receiver]
    writer: BringupWriter | None = None
    link: RadarLink | None = None
    recorder: _Recorder | None = None
    try:
        if args.record is not None:  # before the radar starts: a bad directory fails first
            recorder = _Recorder(args.record, profile, config)
            cleanup.append(recorder)
        receiver.start()
        if args.emulate:
            cleanup.append(_Emulated(args, profile, receiver.address))
        bus = open_bus(args.can_interface, args.can_channel, args.can_bitrate)
        cleanup.append(_BusCloser(bus))
        traffic = TrafficLog(args.can_log) if args.can_log is not None else None
        if traffic is not None:
            cleanup.append(traffic)
        link = live = RadarLink(
            bus, profile, config, args.ack_timeout, args.retries, traffic_log=traffic
        )
        cleanup.append(live)
        took = live.configure()
        receiver.set_expected_rx(config.rx)
        live.start()
        print(
            f"configured {profile.name}: rx={list(config.rx)} tx_mask=0x{config.tx_mask:03X} "
            f"verified in {took * 1e3:.1f} ms on {args.can_interface}:{args.can_channel}; "
            f"receiving on udp {receiver.address[0]}:{receiver.address[1]}",
            flush=True,
        )
        if args.bringup_out is not None:
            writer = BringupWriter(args.bringup_out, profile, config.rx)
        processors: list[Callable[[AssembledFrame], object]] = []
        if writer is not None:
            processors.append(writer.write)
        if recorder is not None:
            processors.append(recorder.write)
        stats.record_event(f"configured in {took * 1e3:.1f} ms")
        try:
            consume(
                queue,
                stats,
                _chain(processors),
                check=lambda: _describe(live.check()),
                max_frames=args.frames,
                duration_s=args.duration,
                stop=stop_event.is_set,
            )
        except KeyboardInterrupt:
            log.info("interrupted: stopping")
        live.stop()
    finally:
        for item in reversed(cleanup):
            try:
                item.close()
            except (DeeperRadarError, can.CanError, OSError) as err:
                log.warning("while shutting down %s: %s", type(item).__name__, err)
        drain_unconsumed(queue, stats)
    result = stats.as_dict()
    result["config"] = config.to_dict()
    result["link_events"] = (
        [] if link is None else [f"{e.kind.value}: {e.detail}" for e in link.events]
    )
    if writer is not None:
        writer.close(stats, {"link_events": result["link_events"]})
    return stats, result


def _chain(
    processors: list[Callable[[AssembledFrame], object]],
) -> Callable[[AssembledFrame], object] | None:
    if not processors:
        return None

    def each(frame: AssembledFrame) -> None:
        for process in processors:
            process(frame)

    return each


def _describe(event: LinkEvent | None) -> str | None:
    if event is None:
        return None
    return f"{event.kind.value}: {event.detail}; re-pushed in {event.repush_s * 1e3:.1f} ms"


class _Recorder:
    """``--record``: delivered frames into a replay directory, radar time relative to the first."""

    def __init__(self, directory: Path, profile: Profile, config: ChannelConfig) -> None:
        self.writer = ReplayWriter(directory, profile, config.rx, config.tx)
        self._t0_ns: int | None = None

    def write(self, frame: AssembledFrame) -> None:
        stamp_ns = frame.header.timestamp_ns
        if self._t0_ns is None:
            self._t0_ns = stamp_ns
        self.writer.append(frame.adc_bytes, (stamp_ns - self._t0_ns) / 1e9)

    def close(self) -> None:
        self.writer.close()


class _BusCloser:
    def __init__(self, bus: can.BusABC) -> None:
        self.bus = bus

    def close(self) -> None:
        self.bus.shutdown()


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(
        level=logging.INFO if args.verbose else logging.WARNING,
        format="%(asctime)s %(levelname)s %(name)s: %(message)s",
    )
    try:
        stats, result = run(args)
    except DeeperRadarError as err:
        print(f"deeperradar-run: error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130
    print("== deeperradar-run stats")
    print(stats.table())
    if args.stats_json is not None:
        args.stats_json.write_text(json.dumps(result, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
