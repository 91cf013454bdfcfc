"""The demo's streaming stage: the emulated radar as its own process, the runtime on an export.

The radar (``deeperradar-radar-emu --source REPLAY``) runs as its own process, in its own
process group (``hwconfig.emu.process``), so a terminal's Ctrl-C reaches only the demo, whose
runtime then stops the radar over CAN. CAN between the two processes goes over python-can's
``udp_multicast`` interface on a group of its own per run (the frames stay on this host's link
with a hop limit of 1), every configuration frame authenticated by SecOC with a key made for
this run; the ADC comes over UDP on loopback.
"""

from __future__ import annotations

import contextlib
import os
import secrets
import socket
import subprocess
from collections.abc import Callable, Iterator
from pathlib import Path

from deeperradar.hwconfig.emu.process import emulator_process
from deeperradar.hwconfig.errors import ConfigError
from deeperradar.hwconfig.profile import Profile
from deeperradar.hwconfig.secoc import KEY_ENV, SecOcKey
from deeperradar.hwconfig.udp_packets import DEFAULT_UDP_PORT
from deeperradar.runtime.config import RuntimeConfig
from deeperradar.runtime.session import RunReport, run

MCAST_PREFIX = "239.74.164."  # administratively scoped: a group of its own per demo run


def check_udp_port(port: int, host: str = "127.0.0.1") -> None:
    """ConfigError when another process already receives on ``host:port``."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        try:
            s.bind((host, port))
        except OSError as err:
            raise ConfigError(
                f"UDP port {port} is busy ({err.strerror}): another radar stream is received "
                "there; pick a free one with --udp-port"
            ) from err


@contextlib.contextmanager
def emulated_radar(
    profile: str, replay: Path, group: str, port: int, key_hex: str
) -> Iterator[subprocess.Popen[str]]:
    """``deeperradar-radar-emu`` as its own process, listening when entered, stopped after."""
    args = [
        "--profile", profile, "--can-interface", "udp_multicast", "--can-channel", group,
        "--udp-dest", f"127.0.0.1:{port}", "--source", str(replay), "--log-level", "ERROR",
    ]  # fmt: skip
    with emulator_process(args, env={**os.environ, KEY_ENV: key_hex}) as emu:
        yield emu


def stream_export(
    profile: str,
    export: Path,
    replay: Path,
    stream: Path,
    frames: int,
    udp_port: int = DEFAULT_UDP_PORT,
    min_score: float = 0.0,
    announce: Callable[[str], None] | None = None,
    *,
    trust_key: Path | None,
    loaded: Profile | None = None,
) -> tuple[RunReport, list[str]]:
    """Stream ``frames`` frames of ``replay`` from the emulated radar process through the
    runtime running ``export`` (what ``deeperradar-run`` does), outputs into ``stream``;
    returns the run's report and the lines it announced (each also to ``announce`` as it
    happens: "configured" when the radar is configured, not after the stream). ``trust_key``:
    the public key ``export`` is signed with; None runs it unsigned (``--allow-unsigned``).
    ``profile`` is what the radar process is told (a name or TOML path); ``loaded``: that
    profile as this process has loaded it, which the runtime then uses as it is."""
    raw = secrets.token_bytes(16)  # this run's SecOC key, shared with the radar process
    group = f"{MCAST_PREFIX}{secrets.randbelow(200) + 20}"
    check_udp_port(udp_port)
    lines: list[str] = []

    def said(line: str) -> None:
        lines.append(line)
        if announce is not None:
            announce(line)

    runtime = RuntimeConfig(
        export=export,
        trust_key=trust_key,
        allow_unsigned=trust_key is None,
        can_interface="udp_multicast",
        can_channel=group,
        can_key=SecOcKey(raw),
        udp_port=udp_port,
        frames=frames,
        boxes_out=stream / "boxes.jsonl",
        min_score=min_score,
        sensors=replay,
        stats_json=stream / "stats.json",
        can_log=stream / "can.asc",
        mcap=stream / "run.mcap" if _has_foxglove() else None,
    )
    with emulated_radar(profile, replay, group, udp_port, raw.hex()):
        report = run(runtime, announce=said, profile=loaded)
    return report, lines


def _has_foxglove() -> bool:
    import importlib.util

    return importlib.util.find_spec("foxglove") is not None
