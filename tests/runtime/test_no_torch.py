"""The lean runtime imports and runs with torch made unimportable (the vehicle has none)."""

from __future__ import annotations

import subprocess
import sys
import textwrap

SCRIPT = textwrap.dedent(
    """
    import importlib, pkgutil, sys, uuid
    sys.modules["torch"] = None  # any `import torch` now raises ImportError

    import deeperradar.runtime as runtime
    for info in pkgutil.walk_packages(runtime.__path__, "deeperradar.runtime."):
        importlib.import_module(info.name)

    from deeperradar.hwconfig import load_profile
    from deeperradar.hwconfig.channels import ChannelConfig
    from deeperradar.hwconfig.emulator import NullStreamer, RadarEmulator
    from deeperradar.runtime.can_bus import open_bus
    from deeperradar.runtime.radar_link import RadarLink

    channel = uuid.uuid4().hex
    radar_bus, host_bus = open_bus("virtual", channel), open_bus("virtual", channel)
    profile = load_profile("mini")
    streamer = NullStreamer()
    emu = RadarEmulator(radar_bus, profile, streamer, heartbeat_s=0.02)
    emu.start()
    link = RadarLink(host_bus, profile, ChannelConfig.for_profile(profile, [2, 5, 11]))
    link.configure()
    link.start()
    if not (streamer.rx == (2, 5, 11) and streamer.running):
        raise SystemExit(f"radar not configured: rx={streamer.rx} running={streamer.running}")
    emu.stop()
    radar_bus.shutdown()
    host_bus.shutdown()
    assert "torch" not in {m.split(".")[0] for m, v in sys.modules.items() if v is not None}
    print("ok")
    """
)


def test_runtime_runs_without_torch() -> None:
    proc = subprocess.run(
        [sys.executable, "-c", SCRIPT], capture_output=True, text=True, timeout=120
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert proc.stdout.strip().endswith("ok")
