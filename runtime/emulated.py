"""The in-process emulated radar of ``deeperradar-run --emulate``, and a bus as a closable part.

``EmulatedRadar`` opens its own bus handle on the run's CAN channel, the emulated CAN node
(``hwconfig.emu.emulator``) and its ADC streamer (simulated frames, or a replay directory)
towards the run's ADC socket; ``close`` stops all three.
"""

from __future__ import annotations

import can

from deeperradar.hwconfig.emu.adc_sources import AdcSource, ReplaySource, SimulatedSource
from deeperradar.hwconfig.emu.adc_stream import AdcStreamer, StreamFaults
from deeperradar.hwconfig.emu.emulator import EmulatorFaults, RadarEmulator
from deeperradar.hwconfig.freshness_store import radar_store
from deeperradar.hwconfig.profile import Profile

from .can_bus import open_bus
from .config import EmulateConfig, RuntimeConfig


class EmulatedRadar:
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


class BusCloser:
    """A CAN bus as a part the run closes (``shutdown``)."""

    def __init__(self, bus: can.BusABC) -> None:
        self.bus = bus

    def close(self) -> None:
        self.bus.shutdown()
