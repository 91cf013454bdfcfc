"""deeperradar-sim end to end, as a user runs it: frames and pictures land in --out."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np

from deeperradar.hwconfig import load_profile


def _run(*args: str) -> subprocess.CompletedProcess[str]:
    exe = shutil.which("deeperradar-sim", path=str(Path(sys.executable).parent))
    cmd = [exe] if exe else [sys.executable, "-m", "deeperradar.training.cli_sim"]
    env = {**os.environ, "MPLBACKEND": "Agg"}
    return subprocess.run([*cmd, *args], capture_output=True, text=True, timeout=120, env=env)


def test_cli_writes_frames_and_pictures(tmp_path: Path) -> None:
    out = tmp_path / "sim"
    res = _run(
        "--profile", "mini", "--n-frames", "2", "--seed", "1", "--split", "val", "--out", str(out)
    )
    assert res.returncode == 0, res.stderr
    mini = load_profile("mini")
    for i in range(2):
        data = np.load(out / f"frame_{i:04d}.npz")
        assert data["adc"].dtype == np.int16
        assert data["adc"].shape == (mini.n_chirp, mini.n_sample, 16, 2)
        assert data["image"].dtype == np.uint8 and data["boxes"].shape[1] == 7
        assert data["lidar_points"].shape[1] == 4 and str(data["profile"]) == "mini"
        png = out / f"frame_{i:04d}.png"
        assert png.stat().st_size > 30_000
        import matplotlib.image

        img = matplotlib.image.imread(png)  # (H, W, 4)
        assert img.shape[0] > 400 and img.shape[1] > 800 and img[..., :3].std() > 0.1
    assert "frame_0001.npz" in res.stdout


def test_cli_with_radial_labels_and_fog(tmp_path: Path, radial_labels: Path) -> None:
    labels = radial_labels
    out = tmp_path / "sim"
    res = _run(
        "--n-frames",
        "1",
        "--radial-labels",
        str(labels),
        "--fog",
        "0.5",
        "--no-png",
        "--out",
        str(out),
    )
    assert res.returncode == 0, res.stderr
    data = np.load(out / "frame_0000.npz")
    assert int(data["source_frame"]) >= 0 and not list(out.glob("*.png"))


def test_cli_reports_errors(tmp_path: Path) -> None:
    res = _run("--profile", "nope", "--out", str(tmp_path))
    assert res.returncode == 2 and "deeperradar-sim: error: unknown profile" in res.stderr
    res = _run("--fog", "2", "--out", str(tmp_path))
    assert res.returncode == 2 and "--fog" in res.stderr
