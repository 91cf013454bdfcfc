"""Test fixture: the emulated radar on an in-process virtual CAN bus, started and torn down.

``emulated_radar()`` is the one "start the emulator, stream, tear down" the runtime's
end-to-end tests share: a fresh virtual bus channel, a free UDP port, the emulated CAN node
(``hwconfig.emu.emulator``) and, with ``stream=True``, the ADC streamer of simulated frames
towards that port; on exit the node stops, the streamer closes and the bus shuts down, even
when the test failed. ``spies`` opens further handles on the same channel (to listen, or to
attack).
"""

from __future__ import annotations

import socket
import uuid
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import Any

import can

from deeperradar.hwconfig.emu.adc_sources import SimulatedSource
from deeperradar.hwconfig.emu.adc_stream import AdcStreamer, StreamFaults
from deeperradar.hwconfig.emu.emulator import NullStreamer, RadarEmulator
from deeperradar.hwconfig.profile import Profile, load_profile
from deeperradar.runtime.can_bus import open_bus

MINI = load_profile("mini")


def free_udp_port() -> int:
    """A UDP port nothing listens on right now (the runtime binds it next)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@dataclass
class Radar:
    """A running emulated radar: its node, its streamer, where the host reaches it."""

    emu: RadarEmulator
    streamer: AdcStreamer | NullStreamer
    channel: str  # the virtual CAN channel: RuntimeConfig(can_channel=...)
    port: int  # the UDP port it streams ADC to: RuntimeConfig(udp_port=...)
    spies: list[can.BusABC] = field(default_factory=list)


@contextmanager
def emulated_radar(
    profile: Profile = MINI,
    *,
    stream: bool = True,
    faults: StreamFaults | None = None,
    seed: int = 0,
    spies: int = 0,
    **emulator: Any,
) -> Iterator[Radar]:
    """The emulated radar on a fresh virtual channel; ``emulator``: RadarEmulator's keywords
    (``key``, ``faults``, ``heartbeat_s``)."""
    channel, port = uuid.uuid4().hex, free_udp_port()
    bus = open_bus("virtual", channel)
    extra = [open_bus("virtual", channel) for _ in range(spies)]
    streamer: AdcStreamer | NullStreamer = (
        AdcStreamer(
            profile,
            SimulatedSource(profile, seed=seed),
            ("127.0.0.1", port),
            faults=faults,
        )
        if stream
        else NullStreamer()
    )
    emu = RadarEmulator(bus, profile, streamer, **emulator)
    emu.start()
    try:
        yield Radar(emu, streamer, channel, port, extra)
    finally:
        emu.stop()
        if isinstance(streamer, AdcStreamer):
            streamer.close()
        for handle in (bus, *extra):
            handle.shutdown()
