"""``RuntimeConfig``: everything one ``deeperradar-run`` needs, frozen and checked on construction.

The CLI only parses flags into this (``runtime.cli.config_from_args``); ``runtime.cli.run``
takes it, so a run is a function of its config and testable without argparse. Values are
checked here (``ConfigError`` naming the field, what was expected and what came); paths are
checked against the file system by ``preflight()`` just before the radar is touched, so a
bad output path fails before anything starts.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from pathlib import Path

from deeperradar.hwconfig.can_codec import DEFAULT_BITRATE
from deeperradar.hwconfig.can_options import DEFAULT_CHANNELS
from deeperradar.hwconfig.errors import ConfigError
from deeperradar.hwconfig.secoc import SecOcKey
from deeperradar.hwconfig.udp_packets import DEFAULT_UDP_PORT


@dataclass(frozen=True)
class EmulateConfig:
    """The in-process emulated radar of ``--emulate``."""

    replay: Path | None = None  # stream this replay directory instead of the simulator
    seed: int = 0
    reboot_after_frames: int | None = None
    drop: float = 0.0  # datagram loss probability

    def __post_init__(self) -> None:
        if not 0.0 <= self.drop <= 1.0:
            raise ConfigError(f"--emulate-drop must be a probability in [0, 1], got {self.drop}")
        if self.reboot_after_frames is not None and self.reboot_after_frames < 1:
            raise ConfigError(
                f"--emulate-reboot-after must be >= 1 frame, got {self.reboot_after_frames}"
            )


@dataclass(frozen=True)
class RuntimeConfig:
    """One run of the vehicle runtime: radar link, stream, stop condition, outputs, threads."""

    profile: str | None = (
        None  # profile name or TOML path; None: the export's, else DEFAULT_PROFILE
    )
    rx: tuple[int, ...] | None = None  # None (and no channels file): the whole array
    tx: tuple[int, ...] | None = None
    channels: Path | None = None  # ChannelConfig JSON (e.g. from an export)
    can_interface: str = "virtual"
    can_channel: str | None = None  # None: the interface's default (DEFAULT_CHANNELS)
    can_bitrate: int = DEFAULT_BITRATE
    can_log: Path | None = None
    ack_timeout_s: float = 0.1
    retries: int = 3
    can_key: SecOcKey | None = None  # SecOC key of the radar; None: no authentication
    # The host's own freshness state for can_key (hwconfig.freshness_store); None: in RAM,
    # for a key that lives in this process only (--emulate without a key file).
    host_freshness: Path | None = None
    outage_budget_s: float = 5.0  # the radar may be unreachable this long before an error
    udp_host: str = "127.0.0.1"
    udp_port: int = DEFAULT_UDP_PORT
    # The radar's source (IP, port or None: any port); datagrams from elsewhere are dropped.
    # None: any source, except with emulate, where it is the emulated radar's socket.
    radar_addr: tuple[str, int | None] | None = None
    queue_size: int = 8
    frames: int | None = None  # stop after this many delivered frames
    duration_s: float | None = None  # ... or after this many seconds of streaming
    bringup_out: Path | None = None
    record: Path | None = None
    stats_json: Path | None = None
    fft_threads: int | None = None  # None: one per CPU core
    ort_threads: int = 1  # ONNX Runtime intra-op threads (the model runner's session)
    stall_periods: float = 5.0  # stream watchdog: no frame for this many frame periods
    stall_budget_s: float = 5.0  # a stall longer than this ends the run with an error
    emulate: EmulateConfig | None = None
    export: Path | None = None  # an export directory: run its model (runtime.runner)
    trust_key: Path | None = None  # one more trusted Ed25519 public key (PEM) for this run
    trust_store: Path | None = None  # None: the default store (runtime.trust_store)
    allow_unsigned: bool = False  # run an export that no trusted key signed (says so)
    radar_id: str | None = None  # this radar's id, for bundles signed for one radar
    boxes_out: Path | None = None  # boxes as JSON lines (runtime.sinks.BoxesJsonl)
    can_objects: bool = False  # boxes as CAN object messages on the radar bus
    min_score: float = 0.0  # boxes below this score are not written or sent
    sensors: Path | None = None  # camera/LiDAR sidecar; None: the --emulate-replay directory
    mcap: Path | None = None  # record the run as MCAP (runtime.mcap_sink, the [viz] extra)
    foxglove_port: int | None = None  # serve the run live over Foxglove's WebSocket protocol

    def __post_init__(self) -> None:
        if self.export is not None:
            if self.rx is not None or self.tx is not None or self.channels is not None:
                raise ConfigError(
                    "an export decides the Rx and Tx (its channels.json): drop --rx/--tx/--channels"
                )
            if self.bringup_out is not None:
                raise ConfigError(
                    "bring-up mode (--bringup-out) runs without a model: drop the export"
                )
            if self.allow_unsigned and self.trust_key is not None:
                raise ConfigError(
                    "--trust-key asks for a bundle signed by that key, --allow-unsigned for "
                    "any bundle: give one of them"
                )
        elif self.trust_key is not None or self.trust_store is not None or self.allow_unsigned:
            raise ConfigError(
                "--trust-key/--trust-store/--allow-unsigned decide whether an export may run: "
                "give the export DIR"
            )
        else:
            model_flags = [
                flag
                for flag, given in (
                    ("--boxes-out", self.boxes_out is not None),
                    ("--can-objects", self.can_objects),
                    ("--sensors", self.sensors is not None),
                )
                if given
            ]
            if model_flags:
                raise ConfigError(f"{', '.join(model_flags)} need an export directory to run")
        if not (math.isfinite(self.min_score) and 0.0 <= self.min_score <= 1.0):
            raise ConfigError(f"--min-score must be in [0, 1], got {self.min_score}")
        if self.rx is not None and self.channels is not None:
            raise ConfigError("give the Rx either as --rx or in a --channels file, not both")
        if self.frames is not None and self.duration_s is not None:
            raise ConfigError("give --frames or --duration, not both")
        if self.frames is not None and self.frames < 1:
            raise ConfigError(f"--frames must be >= 1, got {self.frames}")
        if self.duration_s is not None and not (
            math.isfinite(self.duration_s) and self.duration_s > 0
        ):
            raise ConfigError(f"--duration must be positive seconds, got {self.duration_s}")
        _positive("--ack-timeout", self.ack_timeout_s)
        _positive("--stall-periods", self.stall_periods)
        _positive("--stall-budget", self.stall_budget_s)
        if not self.outage_budget_s >= 0:
            raise ConfigError(f"--outage-budget-s must be >= 0, got {self.outage_budget_s}")
        if self.retries < 0:
            raise ConfigError(f"--retries must be >= 0, got {self.retries}")
        if self.queue_size < 1:
            raise ConfigError(f"--queue-size must be >= 1, got {self.queue_size}")
        if not 0 <= self.udp_port < 65536:
            raise ConfigError(f"--udp-port must be in 0..65535, got {self.udp_port}")
        if self.can_bitrate <= 0:
            raise ConfigError(f"--can-bitrate must be positive, got {self.can_bitrate}")
        if self.fft_threads is not None and self.fft_threads < 1:
            raise ConfigError(f"--fft-threads must be >= 1, got {self.fft_threads}")
        if self.ort_threads < 1:
            raise ConfigError(f"--ort-threads must be >= 1, got {self.ort_threads}")
        if self.foxglove_port is not None and not 0 <= self.foxglove_port < 65536:
            raise ConfigError(f"--foxglove port must be in 0..65535, got {self.foxglove_port}")

    @property
    def bus_channel(self) -> str | None:
        """The CAN channel to open: the one given, else the interface's default."""
        if self.can_channel is not None:
            return self.can_channel
        return DEFAULT_CHANNELS.get(self.can_interface)

    def preflight(self) -> None:
        """Check the output paths against the file system (before the radar is touched)."""
        if self.bringup_out is not None and self.bringup_out.exists():
            if not self.bringup_out.is_dir():
                raise ConfigError(f"--bringup-out {self.bringup_out} exists and is not a directory")
        if self.boxes_out is not None and self.boxes_out.exists():
            raise ConfigError(f"--boxes-out {self.boxes_out} exists; write the boxes to a new file")
        if self.mcap is not None and self.mcap.exists():
            raise ConfigError(f"--mcap {self.mcap} exists; record the run into a new file")
        if self.can_log is not None and self.can_log.is_dir():
            raise ConfigError(f"--can-log {self.can_log} is a directory; expected a file path")
        if self.stats_json is not None:
            path = self.stats_json
            if path.is_dir():
                raise ConfigError(f"--stats-json {path} is a directory; expected a file path")
            if not path.parent.is_dir():
                raise ConfigError(f"--stats-json {path}: directory {path.parent} does not exist")
            if not os.access(path.parent, os.W_OK):
                raise ConfigError(f"--stats-json {path}: directory {path.parent} is not writable")
            probe_writable(path.parent, f"--stats-json {path}")


def probe_writable(directory: Path, what: str) -> None:
    """Raise ConfigError unless a file can really be created in ``directory``.

    ``os.access`` says yes for root on a read-only mount and for pseudo file systems such as
    /proc; creating (and removing) a probe file is the only answer that holds.
    """
    probe = directory / f".deeperradar-probe-{os.getpid()}"
    try:
        fd = os.open(probe, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
        os.close(fd)
        probe.unlink()
    except OSError as err:
        raise ConfigError(f"{what}: cannot write in {directory}: {err.strerror or err}") from err


def _positive(flag: str, value: float) -> None:
    if not (math.isfinite(value) and value > 0):
        raise ConfigError(f"{flag} must be a positive number, got {value}")
