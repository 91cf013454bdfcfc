"""On the lean install (no torch) deeperradar-train / -eval say what to install, no traceback."""

from __future__ import annotations

import subprocess
import sys

import pytest

PROBE = """
import sys
sys.modules["torch"] = None  # as on the vehicle: the [train] extra is not installed
sys.argv = ["{prog}", *{args!r}]
from deeperradar.training import cli_entry as entry
raise SystemExit(entry.{func}())
"""


@pytest.mark.parametrize(
    ("prog", "func", "args"),
    [
        ("deeperradar-train", "train", ["--help"]),  # its flags are read from torch modules
        ("deeperradar-eval", "evaluate", ["ckpt.pt", "--out", "m.json"]),  # --help needs none
    ],
)
def test_lean_install_says_what_to_install(prog: str, func: str, args: list[str]) -> None:
    code = PROBE.format(prog=prog, func=func, args=args)
    proc = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=60, check=False
    )
    assert proc.returncode == 2, proc.stderr
    assert "Traceback" not in proc.stderr
    assert proc.stderr.strip() == (
        f"{prog}: error: this needs the [train] extra (torch is not installed): "
        "pip install 'deeperradar[train]'"
    )
