"""The CAN flags and the bus opener that the emulated radar and the runtime share.

Like python-can's own CLI (``add_bus_arguments`` / ``create_bus_from_namespace``), one set
of flags: ``--can-interface``, ``--can-channel``, ``--can-bitrate``, and for authenticated
configuration ``--key-file PATH`` (else ``$DEEPERRADAR_CAN_KEY``) or ``--no-auth``. They
parse into a frozen `CanOptions`; `open_bus` is the one place that opens a python-can bus
(``runtime.can_bus`` uses it too), turning python-can's and the OS's errors into `CanError`.

Authentication is on by default: a host or radar started without a key and without
``--no-auth`` is a `ConfigError` that says how to provide one. A process that runs both ends
(``deeperradar-run --emulate``) may instead use a random key of its own (``ephemeral``).
"""

from __future__ import annotations

import argparse
import logging
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import can

from . import secoc
from .can_codec import DEFAULT_BITRATE
from .errors import CanError, ConfigError

log = logging.getLogger(__name__)

DEFAULT_INTERFACE = "virtual"
# A channel per software interface, so that two processes meet without naming one.
DEFAULT_CHANNELS = {"virtual": "deeperradar", "udp_multicast": "239.74.163.2"}
# Interfaces whose python-can backend has no bit rate to set (software buses).
_NO_BITRATE = {"virtual", "udp_multicast"}
# Interfaces that hand a node its own frames back (multicast loopback).
_OWN_ECHO = {"udp_multicast"}


@dataclass(frozen=True)
class CanOptions:
    """Which bus to open, and the SecOC key (None: a radar without authentication)."""

    interface: str = DEFAULT_INTERFACE
    channel: str | None = None  # None: the interface's default (DEFAULT_CHANNELS)
    bitrate: int = DEFAULT_BITRATE
    key: secoc.SecOcKey | None = None

    def __post_init__(self) -> None:
        if not isinstance(self.bitrate, int) or self.bitrate <= 0:
            raise ConfigError(f"--can-bitrate must be a positive integer, got {self.bitrate!r}")

    @property
    def bus_channel(self) -> str | None:
        return self.channel if self.channel is not None else DEFAULT_CHANNELS.get(self.interface)

    @property
    def own_echo(self) -> bool:
        """The bus hands this node its own frames back (log them once, not twice)."""
        return hands_back_own_frames(self.interface)

    def open(self) -> can.BusABC:
        return open_bus(self.interface, self.bus_channel, self.bitrate)


def hands_back_own_frames(interface: str) -> bool:
    """Whether python-can's ``interface`` delivers a node's sent frames to itself too."""
    return interface in _OWN_ECHO


def add_can_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the shared CAN and authentication flags to ``parser``."""
    g = parser.add_argument_group("CAN bus")
    g.add_argument(
        "--can-interface",
        default=DEFAULT_INTERFACE,
        help=f"python-can interface (default {DEFAULT_INTERFACE}; socketcan on a vehicle)",
    )
    g.add_argument(
        "--can-channel",
        help="bus channel (default: "
        + ", ".join(f"{k} {v}" for k, v in DEFAULT_CHANNELS.items())
        + ")",
    )
    g.add_argument(
        "--can-bitrate",
        type=int,
        default=DEFAULT_BITRATE,
        help=f"bit/s on hardware buses (default {DEFAULT_BITRATE})",
    )
    a = g.add_mutually_exclusive_group()
    a.add_argument(
        "--key-file",
        type=Path,
        help=f"SecOC key (32 hex digits, or 16 binary bytes; mode 600); default ${secoc.KEY_ENV}",
    )
    a.add_argument(
        "--no-auth",
        action="store_true",
        help="radar without authentication: configuration frames carry no MAC",
    )


def can_options_from_args(namespace: argparse.Namespace, *, ephemeral: bool = False) -> CanOptions:
    """`CanOptions` from the flags of `add_can_arguments`.

    ``ephemeral``: without a key file or $DEEPERRADAR_CAN_KEY, use a random key (only for a
    process that runs both the host and the radar).
    """
    if namespace.no_auth:
        key = None
    else:
        key = secoc.load_key(namespace.key_file)
        if key is None and ephemeral:
            key = secoc.SecOcKey.generate()
            log.info("SecOC: a random key for this process only (%s)", key.fingerprint)
        if key is None:
            raise ConfigError(
                f"no SecOC key: give --key-file PATH or set ${secoc.KEY_ENV} (the radar's "
                "key), or --no-auth for a radar without authentication"
            )
    return CanOptions(
        interface=namespace.can_interface,
        channel=namespace.can_channel,
        bitrate=namespace.can_bitrate,
        key=key,
    )


def open_bus(
    interface: str, channel: str | int | None, bitrate: int = DEFAULT_BITRATE, **kwargs: Any
) -> can.BusABC:
    """Open a python-can bus; extra keyword arguments go to the interface unchanged."""
    if interface not in can.VALID_INTERFACES:
        raise CanError(
            f"unknown CAN interface {interface!r}; python-can knows {sorted(can.VALID_INTERFACES)}"
        )
    if not isinstance(bitrate, int) or bitrate <= 0:
        raise CanError(f"CAN bit rate must be a positive integer, got {bitrate!r}")
    if interface not in _NO_BITRATE:
        kwargs["bitrate"] = bitrate
    try:
        bus = can.Bus(interface=interface, channel=channel, **kwargs)
    except (can.CanError, OSError, ImportError, ValueError, TypeError) as err:
        raise CanError(
            f"cannot open CAN bus interface={interface!r} channel={channel!r} "
            f"bitrate={bitrate}: {err}"
        ) from err
    log.info("opened CAN bus %s", bus.channel_info)
    return bus
