"""--condition on deeperradar-sim, -train and -eval: named conditions run, an unknown one is
one line and exit status 2, and the default comes from the configuration."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from deeperradar.training import cli_eval, cli_train


def _sim(*args: str) -> subprocess.CompletedProcess[str]:
    exe = shutil.which("deeperradar-sim", path=str(Path(sys.executable).parent))
    cmd = [exe] if exe else [sys.executable, "-m", "deeperradar.training.cli_sim"]
    env = {**os.environ, "MPLBACKEND": "Agg"}
    return subprocess.run([*cmd, *args], capture_output=True, text=True, timeout=120, env=env)


@pytest.mark.parametrize("name", ["fog", "rain", "night", "urban_clutter"])
def test_sim_writes_frames_under_a_condition(tmp_path: Path, name: str) -> None:
    out = tmp_path / name
    res = _sim("--n-frames", "1", "--no-png", "--condition", name, "--out", str(out))
    assert res.returncode == 0, res.stderr
    clear = tmp_path / "clear"
    assert _sim("--n-frames", "1", "--no-png", "--out", str(clear)).returncode == 0
    a, b = np.load(out / "frame_0000.npz"), np.load(clear / "frame_0000.npz")
    assert not np.array_equal(a["image"], b["image"])  # every condition shows on the camera


def test_sim_refuses_an_unknown_condition_in_one_line(tmp_path: Path) -> None:
    res = _sim("--condition", "snow", "--out", str(tmp_path))
    assert res.returncode == 2
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and "invalid choice: 'snow'" in lines[0], res.stderr
    assert lines[0].startswith("deeperradar-sim: error:")
    assert not any(tmp_path.iterdir())


def test_train_flag_sets_the_data_condition_and_defaults_to_the_config() -> None:
    parser = cli_train.build_parser()
    given = cli_train.config_from_args(parser.parse_args(["--out", "o", "--condition", "night"]))
    assert given.data.condition == "night"
    default = cli_train.config_from_args(parser.parse_args(["--out", "o"]))
    assert default.data.condition == "clear"
    assert not hasattr(parser.parse_args(["--out", "o"]), "condition")  # the config owns it


def test_train_and_eval_refuse_an_unknown_condition(capsys: pytest.CaptureFixture[str]) -> None:
    for parser, args in (
        (cli_train.build_parser(), ["--out", "o"]),
        (cli_eval.build_parser(), ["ck.pt", "--out", "m.json"]),
    ):
        with pytest.raises(SystemExit) as exit_info:
            parser.parse_args([*args, "--condition", "snow"])
        assert exit_info.value.code == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and "invalid choice: 'snow'" in err[0]
    assert (
        cli_eval.build_parser().parse_args(["ck.pt", "--out", "m", "--condition", "fog"]).condition
        == "fog"
    )
