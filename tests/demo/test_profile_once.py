"""The profile is loaded once along ``deeperradar-demo``'s path and handed down as the object:
training, export (the checkpoint), the runtime (the export) take it instead of loading it."""

from __future__ import annotations

import contextlib
import io
import json
import socket
import sys
from pathlib import Path

import pytest

from deeperradar.demo import cli as cli_demo
from deeperradar.hwconfig import profile as profile_mod


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        port: int = s.getsockname()[1]
        return port


def test_the_demo_loads_its_profile_once(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """A reduced demo in this process (train, export, replay, stream; the emulated radar is a
    process of its own, which loads its own): one load of its one profile."""
    real = profile_mod.load_profile
    calls: list[str] = []

    def counting(name_or_path: str | Path) -> profile_mod.Profile:
        calls.append(str(name_or_path))
        return real(name_or_path)

    import deeperradar.demo.stages  # noqa: F401  # every layer of the path is imported
    import deeperradar.export.exporter  # noqa: F401
    import deeperradar.training.loop  # noqa: F401

    for name, mod in list(sys.modules.items()):  # every module that holds the loader
        if name.startswith("deeperradar") and getattr(mod, "load_profile", None) is real:
            monkeypatch.setattr(mod, "load_profile", counting)
    run = tmp_path / "demo"
    args = ["--out", str(run), "--steps", "2", "--n-train", "4", "--n-test", "4"]
    args += ["--batch-size", "2", "--width", "8", "--replay-frames", "2", "--frames", "2"]
    args += ["--udp-port", str(_free_udp_port()), "--quiet"]
    with contextlib.redirect_stdout(io.StringIO()):
        assert cli_demo.main(args) == 0
    summary = json.loads((run / "stream-1" / "summary.json").read_text())
    assert summary["error"] is None and summary["frames_streamed"] >= 2
    assert calls == ["mini"]
