"""``deeperradar-run``: configure the radar over CAN, receive its ADC stream, report.

    deeperradar-run --profile mini --rx 0,2,5,9 --can-interface virtual --emulate \\
        --duration 2 --bringup-out bringup/ --can-log can.asc
    deeperradar-run export/ --can-interface socketcan --can-channel can0 \\
        --boxes-out boxes.jsonl --can-objects

With an export directory (``deeperradar-export``), its manifest, profile hash and .onnx
sha256 are checked before anything is pushed, its ``channels.json`` is what the radar is
told to run, and each complete frame goes through the model (``runtime.runner``) to the box
sinks (``runtime.sinks``): ``--boxes-out`` JSON lines, ``--can-objects`` CAN object messages.

Opens the CAN bus (``runtime.can_bus``), pushes and verifies the channel configuration
(``runtime.radar_link``), starts the radar, reassembles its UDP frames and, in bring-up
mode (``--bringup-out``), writes an RA map per frame and a PNG of the latest;
``--record DIR`` keeps every delivered frame as a replay directory (``hwconfig.emu.adc_sources``)
that ``--emulate-replay`` or ``deeperradar-radar-emu --source`` streams again. The radar link
is checked every 50 ms, so a radar that reboots is re-configured and the stream resumes.
Stats (frames, drops by reason, latency p50/p99, fps) are printed on exit, and written
(``--stats-json``, ``bringup.json``) on every exit: stop condition, error, SIGINT, SIGTERM.
Exit status: 0 frames delivered, 1 none delivered, 2 any other error (one line on stderr).

This module only parses flags into a frozen ``runtime.config.RuntimeConfig``; the run is
``runtime.session.run(config)`` and its consume loop ``runtime.pipeline``.

``--emulate`` runs the emulated radar (``hwconfig.emu.emulator`` + ``hwconfig.emu.adc_stream``) in
this process on the same bus channel: the one-command first try.
"""

from __future__ import annotations

import argparse
import dataclasses
import ipaddress
import logging
import os
import sys
from pathlib import Path
from typing import Any

from deeperradar.hwconfig.can_options import add_can_arguments, can_options_from_args
from deeperradar.hwconfig.cli_common import OneLineParser, add_version_flag, fail, interrupted
from deeperradar.hwconfig.errors import DeeperRadarError
from deeperradar.hwconfig.freshness_store import host_store
from deeperradar.hwconfig.secoc import KEY_ENV, scrub_key_env

from .config import EmulateConfig, RuntimeConfig
from .radar_link import add_link_arguments, outage_budget_from_args
from .session import run

PROG = "deeperradar-run"


def _radar_addr(text: str) -> tuple[str, int | None]:
    """IP or IP:PORT (the radar's source address) for --radar-addr."""
    host, sep, port = text.rpartition(":") if ":" in text else (text, "", "")
    try:
        ipaddress.ip_address(host)
        number = int(port) if sep else None
    except ValueError as err:
        raise argparse.ArgumentTypeError(f"expected IP or IP:PORT, got {text!r}") from err
    if number is not None and not 0 < number < 65536:
        raise argparse.ArgumentTypeError(f"port must be in 1..65535, got {number}")
    return host, number


def _int_list(text: str) -> list[int]:
    try:
        return [int(v) for v in text.split(",") if v.strip()]
    except ValueError as err:
        raise argparse.ArgumentTypeError(
            f"expected comma-separated integers, got {text!r}"
        ) from err


# Flags whose default the config owns (argparse.SUPPRESS: absent from the namespace unless
# given): flag dest -> config field.
_RUNTIME_FLAGS = {
    "ack_timeout": "ack_timeout_s",
    "retries": "retries",
    "udp_host": "udp_host",
    "udp_port": "udp_port",
    "queue_size": "queue_size",
    "min_score": "min_score",
    "ort_threads": "ort_threads",
    "stall_periods": "stall_periods",
    "stall_budget": "stall_budget_s",
}
_EMULATE_FLAGS = {"emulate_seed": "seed", "emulate_drop": "drop"}


def _default(name: str, text: str, config: type = RuntimeConfig) -> dict[str, Any]:
    """A flag's ``default`` and ``help``: absent unless given, the config's default shown."""
    default = {f.name: f.default for f in dataclasses.fields(config)}[name]
    return {"default": argparse.SUPPRESS, "help": f"{text} ({default})"}


def _given(args: argparse.Namespace, flags: dict[str, str]) -> dict[str, Any]:
    """The config fields of the flags the user gave (the others keep the config's default)."""
    return {field: getattr(args, dest) for dest, field in flags.items() if hasattr(args, dest)}


def build_parser() -> argparse.ArgumentParser:
    p = OneLineParser(
        prog=PROG,
        description="Configure the radar over CAN, receive its ADC stream and run an export "
        "on it (or, without one, bring-up mode).",
    )
    p.add_argument(
        "export", nargs="?", type=Path, metavar="DIR", help="export directory (deeperradar-export)"
    )
    p.add_argument("--profile", help="profile name or TOML path (default: the export's, else mini)")
    ch = p.add_mutually_exclusive_group()
    ch.add_argument("--rx", type=_int_list, help="active Rx, e.g. 0,2,5,9 (default: all)")
    ch.add_argument("--channels", type=Path, help="ChannelConfig JSON (e.g. from an export)")
    p.add_argument("--tx", type=_int_list, help="active Tx (default: all)")
    add_can_arguments(p)  # --can-interface/-channel/-bitrate, --key-file | --no-auth
    add_link_arguments(p)  # --outage-budget-s
    p.add_argument("--can-log", type=Path, help="log all CAN traffic (.asc/.blf/.log/.csv)")
    p.add_argument("--ack-timeout", type=float, **_default("ack_timeout_s", "seconds per ack try"))
    p.add_argument("--retries", type=int, **_default("retries", "tries per configuration step"))
    p.add_argument("--udp-host", **_default("udp_host", "address to receive ADC on"))
    p.add_argument("--udp-port", type=int, **_default("udp_port", "UDP port of the ADC stream"))
    p.add_argument(
        "--radar-addr",
        type=_radar_addr,
        metavar="IP[:PORT]",
        help="accept ADC datagrams only from this source (default: any; --emulate: its own)",
    )
    p.add_argument("--queue-size", type=int, **_default("queue_size", "frames waiting at most"))
    stop = p.add_mutually_exclusive_group()
    stop.add_argument("--frames", type=int, help="stop after N delivered frames")
    stop.add_argument("--duration", type=float, help="stop after S seconds of streaming")
    p.add_argument("--bringup-out", type=Path, help="bring-up mode: RA maps + PNG here")
    p.add_argument(
        "--record", type=Path, metavar="DIR", help="keep the delivered frames as a replay here"
    )
    p.add_argument("--stats-json", type=Path, help="write the final stats as JSON")
    model = p.add_argument_group("with an export")
    model.add_argument(
        "--trust-store",
        type=Path,
        metavar="PATH",
        help="trusted signing keys: a PEM file or a directory of *.pub (default: "
        "$DEEPERRADAR_TRUST_STORE, else ~/.config/deeperradar/trusted-keys)",
    )
    model.add_argument(
        "--trust-key",
        type=Path,
        metavar="PUB",
        help="trust this Ed25519 public key (PEM) too, for this run",
    )
    model.add_argument(
        "--allow-unsigned",
        action="store_true",
        help="run an export that no trusted key signed (said on stderr); refused otherwise",
    )
    model.add_argument(
        "--radar-id", help="this radar's id, for bundles signed for one radar (target.radar)"
    )
    model.add_argument("--boxes-out", type=Path, metavar="FILE", help="boxes as JSON lines here")
    model.add_argument(
        "--can-objects", action="store_true", help="send the boxes as CAN object messages"
    )
    model.add_argument(
        "--min-score", type=float, **_default("min_score", "write/send boxes scoring at least")
    )
    model.add_argument(
        "--sensors",
        type=Path,
        metavar="DIR",
        help="replay directory with the camera/LiDAR sidecar (default: --emulate-replay's)",
    )
    viz = p.add_argument_group("looking at a run (the [viz] extra: foxglove-sdk)")
    viz.add_argument("--mcap", type=Path, metavar="FILE", help="record the run as MCAP here")
    viz.add_argument(
        "--foxglove",
        type=int,
        nargs="?",
        const=8765,
        metavar="PORT",
        help="serve the run live to Foxglove over WebSocket (port 8765)",
    )
    p.add_argument("--fft-threads", type=int, help="threads for the FFTs (default: all cores)")
    p.add_argument("--ort-threads", type=int, **_default("ort_threads", "ONNX Runtime threads"))
    p.add_argument(
        "--stall-periods",
        type=float,
        **_default("stall_periods", "stream watchdog: no frame for this many frame periods"),
    )
    p.add_argument(
        "--stall-budget",
        type=float,
        metavar="S",
        **_default("stall_budget_s", "a stall longer than S seconds ends the run with an error"),
    )
    emu = p.add_argument_group("in-process emulated radar")
    emu.add_argument("--emulate", action="store_true", help="run the emulated radar here")
    emu.add_argument("--emulate-replay", type=Path, help="stream this replay directory")
    emu.add_argument(
        "--emulate-seed", type=int, **_default("seed", "simulator seed", EmulateConfig)
    )
    emu.add_argument(
        "--emulate-reboot-after", type=int, metavar="N", help="radar reboots after N frames"
    )
    emu.add_argument(
        "--emulate-drop", type=float, **_default("drop", "datagram loss probability", EmulateConfig)
    )
    p.add_argument("-v", "--verbose", action="store_true")
    return add_version_flag(p)


def config_from_args(args: argparse.Namespace) -> RuntimeConfig:
    """The frozen run config the flags describe (``ConfigError`` when they disagree)."""
    emulate = None
    if args.emulate or args.emulate_replay is not None:
        emulate = EmulateConfig(
            replay=args.emulate_replay,
            reboot_after_frames=args.emulate_reboot_after,
            **_given(args, _EMULATE_FLAGS),
        )
    # --emulate runs both ends here: without a provisioned key they share a random one.
    provisioned = args.key_file is not None or bool(os.environ.get(KEY_ENV, "").strip())
    can = can_options_from_args(args, ephemeral=emulate is not None)
    host_freshness = host_store(can.key).path if can.key is not None and provisioned else None
    return RuntimeConfig(
        profile=args.profile,
        rx=None if args.rx is None else tuple(args.rx),
        tx=None if args.tx is None else tuple(args.tx),
        channels=args.channels,
        can_interface=can.interface,
        can_channel=can.channel,
        can_bitrate=can.bitrate,
        can_key=can.key,
        host_freshness=host_freshness,
        outage_budget_s=outage_budget_from_args(args),
        can_log=args.can_log,
        radar_addr=args.radar_addr,
        frames=args.frames,
        duration_s=args.duration,
        bringup_out=args.bringup_out,
        record=args.record,
        stats_json=args.stats_json,
        fft_threads=args.fft_threads,
        emulate=emulate,
        export=args.export,
        trust_key=args.trust_key,
        trust_store=args.trust_store,
        allow_unsigned=args.allow_unsigned,
        radar_id=args.radar_id,
        boxes_out=args.boxes_out,
        can_objects=args.can_objects,
        sensors=args.sensors,
        mcap=args.mcap,
        foxglove_port=args.foxglove,
        **_given(args, _RUNTIME_FLAGS),
    )


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(
        level=logging.INFO if args.verbose else logging.WARNING,
        format="%(asctime)s %(levelname)s %(name)s: %(message)s",
    )
    try:
        config = config_from_args(args)
    except DeeperRadarError as err:
        return fail(PROG, err)
    finally:
        scrub_key_env()  # read (or refused): the key leaves this process's environment
    report = run(
        config,
        announce=lambda line: print(line, flush=True),
        warn=lambda line: print(f"{PROG}: warning: {line}", file=sys.stderr, flush=True),
    )
    if report.stats.accounted or report.error is None:
        print("== deeperradar-run stats")
        print(report.stats.table())
        model = report.summary.get("model")
        if model is not None and model["frames_inferred"]:
            refused = sum(model["frames_refused"].values())
            print(
                f"model               {model['frames_inferred']} frames inferred, {refused} "
                f"refused; ONNX Runtime p50 {model['infer_p50_ms']:.2f} ms, "
                f"p99 {model['infer_p99_ms']:.2f} ms"
            )
    if report.error is not None:
        fail(PROG, report.error)
    if report.interrupted:
        interrupted(PROG, f"stopped after {report.stats.delivered} frames")
    return report.exit_code


if __name__ == "__main__":
    sys.exit(main())
