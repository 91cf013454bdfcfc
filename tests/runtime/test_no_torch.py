"""The lean runtime imports and runs with torch made unimportable (the vehicle has none)."""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap
from pathlib import Path
from typing import Any

import pytest

SCRIPT = textwrap.dedent(
    """
    import importlib, pkgutil, sys, uuid
    sys.modules["torch"] = None  # any `import torch` now raises ImportError

    import deeperradar.runtime as runtime
    for info in pkgutil.walk_packages(runtime.__path__, "deeperradar.runtime."):
        importlib.import_module(info.name)

    from deeperradar.hwconfig import load_profile
    from deeperradar.hwconfig.channels import ChannelConfig
    from deeperradar.hwconfig.emu.emulator import NullStreamer, RadarEmulator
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


RUN_EXPORT = textwrap.dedent(
    """
    import json, sys, uuid
    from pathlib import Path
    sys.modules["torch"] = None  # the vehicle has neither torch nor the onnx package
    sys.modules["onnx"] = None

    from deeperradar.runtime.config import EmulateConfig, RuntimeConfig
    from deeperradar.runtime.session import run
    from deeperradar.runtime.sinks import read_boxes

    export, out = Path(sys.argv[1]), Path(sys.argv[2])
    report = run(RuntimeConfig(
        export=export, allow_unsigned=True, can_channel=uuid.uuid4().hex, udp_port=0, frames=3,
        boxes_out=out / "boxes.jsonl", can_objects=True, can_log=out / "can.asc",
        emulate=EmulateConfig(seed=0),
    ))
    if report.error is not None:
        raise SystemExit(f"run failed: {report.error}")
    loaded = {m.split(".")[0] for m, v in sys.modules.items() if v is not None}
    assert not loaded & {"torch", "onnx"}, loaded & {"torch", "onnx"}
    print(json.dumps({"lines": len(read_boxes(out / "boxes.jsonl")),
                      "model": report.summary["model"]}))
    """
)


def _run_export_without_torch(export: Path, out: Path) -> dict[str, Any]:
    proc = subprocess.run(
        [sys.executable, "-c", RUN_EXPORT, str(export), str(out)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    result: dict[str, Any] = json.loads(proc.stdout.strip().splitlines()[-1])
    return result


def test_runtime_runs_an_export_without_torch_or_onnx(tmp_path: Path) -> None:
    """deeperradar-run's whole path (manifest and hash checks, CAN push, UDP, ONNX Runtime,
    JSON lines, CAN objects) with torch and onnx unimportable; fixture graph."""
    from export_fixture import write_fixture_export

    from deeperradar.hwconfig import load_profile

    write_fixture_export(tmp_path / "export", load_profile("mini"), (0, 5, 9))
    result = _run_export_without_torch(tmp_path / "export", tmp_path)
    assert result["lines"] >= 3 and result["model"]["frames_inferred"] == result["lines"]


@pytest.mark.slow
def test_runtime_runs_a_real_export_without_torch_or_onnx(tmp_path: Path) -> None:
    """The same with a real export (a tiny `training.loop.train` checkpoint through the
    `deeperradar-export` CLI), run by a process where torch cannot be imported."""
    from export_fixture import make_real_export

    export = make_real_export(tmp_path, "mini", "R", n_r=3)
    result = _run_export_without_torch(export, tmp_path)
    assert result["lines"] >= 3 and result["model"]["frames_inferred"] == result["lines"]
    assert result["model"]["n_r"] == 3
