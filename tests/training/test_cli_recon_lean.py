"""The lean install ships ``deeperradar-recon`` without torch: it must say what to install."""

from __future__ import annotations

import subprocess
import sys

PROBE = """
import sys
sys.modules["torch"] = None  # as on the vehicle: the [train] extra is not installed
from deeperradar.training.cli_recon import main
raise SystemExit(main(["--steps", "1"]))
"""


def test_recon_without_torch_says_what_to_install() -> None:
    proc = subprocess.run(
        [sys.executable, "-c", PROBE], capture_output=True, text=True, timeout=60, check=False
    )
    assert proc.returncode == 2, proc.stderr
    assert "Traceback" not in proc.stderr
    assert proc.stderr.strip() == (
        "deeperradar-recon: error: this needs the [train] extra (torch is not installed): "
        "pip install 'deeperradar[train]'"
    )
