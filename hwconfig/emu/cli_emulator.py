"""``deeperradar-radar-emu``: the emulated radar front-end (CAN node + ADC streamer) as a process.

Example (two terminals, or the runtime in another process)::

    deeperradar-radar-emu --profile mini --can-interface udp_multicast \\
        --can-channel 239.74.163.2 --udp-dest 127.0.0.1:4098 --source sim

Configuration frames must be authenticated with the radar's key (``--key-file`` or
``$DEEPERRADAR_CAN_KEY``, the same key the runtime holds) unless ``--no-auth``. The last
accepted freshness value is kept across restarts (a real radar's NVM): by default under the
state directory (``hwconfig.freshness_store``), else in ``--freshness-file``, which must
exist (a mistyped path is refused, never a silent restart at 0).
SIGINT/SIGTERM stop it; SIGUSR1 makes it reboot to its default configuration (all Rx,
idle), which the runtime must notice and repair. A line ``radar-emu ready ...`` on stdout
tells scripts that the node is listening.
"""

from __future__ import annotations

import argparse
import logging
import math
import signal
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from types import FrameType

from ..can_options import add_can_arguments, can_options_from_args
from ..cli_common import OneLineParser, add_version_flag, fail
from ..errors import ConfigError, DeeperRadarError
from ..freshness_store import STATE_ENV, radar_store
from ..profile import DEFAULT_PROFILE, Profile, load_profile
from ..secoc import SecOcKey, scrub_key_env
from ..udp_packets import DEFAULT_UDP_PORT
from .emulator import NullStreamer, RadarEmulator, Streamer

PROG = "deeperradar-radar-emu"

log = logging.getLogger("deeperradar.radar_emu")


def _udp_dest(text: str) -> tuple[str, int]:
    host, sep, port = text.rpartition(":")
    if not sep or not host or not port.isdigit():
        raise argparse.ArgumentTypeError(f"expected HOST:PORT, got {text!r}")
    return host, int(port)


def _parser() -> argparse.ArgumentParser:
    p = OneLineParser(prog=PROG, description=__doc__.splitlines()[0])
    add_version_flag(p)
    p.add_argument(
        "--profile",
        default=DEFAULT_PROFILE,
        help=f"profile name or TOML path (default {DEFAULT_PROFILE})",
    )
    add_can_arguments(p)
    p.add_argument(
        "--freshness-file",
        type=Path,
        help="keep the SecOC freshness value in this existing file across restarts (a real "
        f"radar's NVM; default: a file per key under ${STATE_ENV} or ~/.local/state)",
    )
    p.add_argument(
        "--udp-dest",
        type=_udp_dest,
        default=("127.0.0.1", DEFAULT_UDP_PORT),
        help="ADC stream HOST:PORT",
    )
    p.add_argument("--source", default="sim", help="'sim' (simulated scene) or a replay DIR")
    p.add_argument("--seed", type=int, default=0, help="seed of the simulated scene")
    p.add_argument("--no-adc", action="store_true", help="CAN node only, stream no ADC frames")
    p.add_argument("--heartbeat-ms", type=float, default=None, help="override the DBC's cycle")
    p.add_argument("--log-level", default="INFO", choices=["DEBUG", "INFO", "WARNING", "ERROR"])
    return p


def _streamer(
    args: argparse.Namespace, profile: Profile
) -> tuple[Streamer, Callable[[], None] | None]:
    """The streamer to drive and, for a real one, how to close it."""
    if args.no_adc:
        return NullStreamer(), None
    # Imported here so that a CAN-only emulator does not pay for the simulator.
    from .adc_stream import AdcStreamer, ReplaySource, SimulatedSource

    if args.source == "sim":
        source: SimulatedSource | ReplaySource = SimulatedSource(profile, seed=args.seed)
    else:
        directory = Path(args.source)
        if not directory.is_dir():
            raise ConfigError(
                f"--source must be 'sim' or an existing directory, got {args.source!r}"
            )
        source = ReplaySource(directory, profile)
    streamer = AdcStreamer(profile, source, dest=args.udp_dest)
    return streamer, streamer.close


def _freshness_file(given: Path | None, key: SecOcKey | None) -> Path | None:
    """The freshness file to keep: the one given (it must exist), else the default per key."""
    if key is None:
        if given is not None:
            raise ConfigError("--freshness-file needs authentication: drop --no-auth or the file")
        return None
    if given is None:
        return radar_store(key).path
    if not given.is_file():
        raise ConfigError(
            f"--freshness-file {given} does not exist or is not a file: check the path "
            "(a new radar key starts from a file holding 0: echo 0 > FILE)"
        )
    return given


def main(argv: Sequence[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    logging.basicConfig(
        level=args.log_level, format="%(asctime)s %(levelname)s %(name)s: %(message)s"
    )
    try:
        if args.heartbeat_ms is not None and not (
            math.isfinite(args.heartbeat_ms) and args.heartbeat_ms > 0
        ):
            raise ConfigError(f"--heartbeat-ms must be positive, got {args.heartbeat_ms}")
        profile = load_profile(args.profile)
        can_options = can_options_from_args(args)
        scrub_key_env()  # read: the key leaves this process's environment
        freshness_file = _freshness_file(args.freshness_file, can_options.key)
        streamer, close_streamer = _streamer(args, profile)
        bus = can_options.open()
    except DeeperRadarError as err:
        return fail(PROG, err)
    heartbeat_s = None if args.heartbeat_ms is None else args.heartbeat_ms / 1e3
    try:
        emu = RadarEmulator(
            bus,
            profile,
            streamer,
            heartbeat_s=heartbeat_s,
            key=can_options.key,
            freshness_file=freshness_file,
        )
    except DeeperRadarError as err:  # a bad heartbeat period or freshness file
        fail(PROG, err)
        if close_streamer is not None:
            close_streamer()
        bus.shutdown()
        return 2

    def _stop(signum: int, frame: FrameType | None) -> None:
        log.info("signal %d: stopping", signum)
        emu.stop()

    def _reboot(signum: int, frame: FrameType | None) -> None:
        emu.request_reboot()  # acted on between frames, not inside a handler

    signal.signal(signal.SIGINT, _stop)
    signal.signal(signal.SIGTERM, _stop)
    signal.signal(signal.SIGUSR1, _reboot)
    print(
        f"radar-emu ready profile={profile.name} "
        f"can={args.can_interface}:{can_options.bus_channel} "
        f"auth={'off' if can_options.key is None else can_options.key.fingerprint} "
        f"adc={'off' if args.no_adc else '{}:{}'.format(*args.udp_dest)}",
        flush=True,
    )
    try:
        emu.run()
    finally:
        emu.stop()
        if close_streamer is not None:
            close_streamer()
        bus.shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
