"""Training: exact resume after a kill, 2-process gloo DDP = one process, safe checkpoints."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch

from deeperradar.hwconfig import load_profile
from deeperradar.hwconfig.errors import CheckpointError, ConfigError
from deeperradar.training.checkpoint import load_checkpoint, previous_path, read_payload
from deeperradar.training.cli_train import main as train_main
from deeperradar.training.config import DataConfig, TrainConfig
from deeperradar.training.detector import DetectorConfig
from deeperradar.training.frames import FrameSet
from deeperradar.training.loop import train
from deeperradar.training.mimo import MimoConfig
from deeperradar.training.model import ModelConfig
from deeperradar.training.selection import check_stack_data

TINY = ["--n-train", "8", "--n-test", "4", "--width", "8", "--batch-size", "2", "--quiet"]


def _env() -> dict[str, str]:
    env = dict(os.environ, OMP_NUM_THREADS="1", MKL_NUM_THREADS="1")
    return env


def _cli(args: list[str]) -> list[str]:
    return [sys.executable, "-m", "deeperradar.training.cli_train", *args]


def _weights(path: Path) -> dict[str, torch.Tensor]:
    return read_payload(path)["model"]


def _same(a: dict[str, torch.Tensor], b: dict[str, torch.Tensor], atol: float = 0.0) -> None:
    assert a.keys() == b.keys()
    for k in a:
        if atol == 0.0:
            assert torch.equal(a[k], b[k]), k
        else:
            torch.testing.assert_close(a[k], b[k], atol=atol, rtol=atol, msg=k)


@pytest.fixture(scope="module")
def cache(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tmp_path_factory.mktemp("frames")


def test_killed_run_resumes_to_the_same_weights(tmp_path: Path, cache: Path) -> None:
    common = [
        *TINY,
        "--stack",
        "R",
        "--mode",
        "budget",
        "--steps",
        "160",
        "--checkpoint-every",
        "5",
        "--log-every",
        "5",
        "--cache-dir",
        str(cache),
    ]
    whole = tmp_path / "whole"
    subprocess.run(_cli([*common, "--out", str(whole)]), check=True, env=_env(), timeout=300)

    cut = tmp_path / "cut"
    proc = subprocess.Popen(_cli([*common, "--out", str(cut)]), env=_env())
    ckpt = cut / "checkpoint.pt"
    deadline = time.monotonic() + 120
    while not ckpt.exists() and time.monotonic() < deadline and proc.poll() is None:
        time.sleep(0.01)
    time.sleep(0.05)
    proc.send_signal(signal.SIGKILL)
    proc.wait(timeout=30)
    assert proc.returncode == -signal.SIGKILL, "the run ended before it could be killed"
    step_at_kill = read_payload(ckpt)["step"]
    assert 0 < step_at_kill < 160
    subprocess.run(
        _cli([*common, "--out", str(cut), "--resume"]), check=True, env=_env(), timeout=300
    )
    _same(_weights(whole / "checkpoint.pt"), _weights(ckpt))
    steps = [json.loads(ln)["step"] for ln in (cut / "metrics.jsonl").read_text().splitlines()]
    assert steps == list(range(5, 161, 5))  # the resumed log has no gap and no repeat


def test_two_gloo_processes_match_one_process(tmp_path: Path, cache: Path) -> None:
    common = [
        *TINY,
        "--stack",
        "R+C",
        "--mode",
        "learned",
        "--n-r",
        "7",
        "--steps",
        "4",
        "--batch-size",
        "4",
        "--log-every",
        "1",
        "--cache-dir",
        str(cache),
    ]
    one = tmp_path / "one"
    subprocess.run(_cli([*common, "--out", str(one)]), check=True, env=_env(), timeout=300)
    two = tmp_path / "two"
    torchrun = [
        sys.executable,
        "-m",
        "torch.distributed.run",
        "--standalone",
        "--nproc-per-node",
        "2",
        "-m",
        "deeperradar.training.cli_train",
    ]
    subprocess.run([*torchrun, *common, "--out", str(two)], check=True, env=_env(), timeout=300)
    a, b = _weights(one / "checkpoint.pt"), _weights(two / "checkpoint.pt")
    # Float tolerance: summation order differs between one and two processes, and Adam turns
    # a gradient component near zero into a step of up to lr (2e-3) either way; 1e-4 is 5 % of
    # one such step. The losses check the global normalisation that Adam's scale invariance
    # would hide from the weights.
    _same(a, b, atol=1e-4)
    loss = [
        [json.loads(ln)["loss"] for ln in (d / "metrics.jsonl").read_text().splitlines()]
        for d in (one, two)
    ]
    assert len(loss[0]) == 4
    torch.testing.assert_close(torch.tensor(loss[0]), torch.tensor(loss[1]), rtol=1e-4, atol=0)
    assert not torch.equal(a["mimo.log_alpha"], torch.zeros(16))  # the design module learned
    metrics = json.loads((two / "metrics.json").read_text())
    assert metrics["world"] == 2


def _tiny_config() -> TrainConfig:
    return TrainConfig(
        model=ModelConfig(
            detector=DetectorConfig(stack="R", width=8), mimo=MimoConfig(mode="budget")
        ),
        data=DataConfig(n_train=8, n_test=0),
        steps=2,
        batch_size=2,
    )


def test_checkpoint_errors_are_clear_and_lose_nothing(tmp_path: Path, cache: Path) -> None:
    cfg = _tiny_config()
    run = tmp_path / "run"
    train(cfg, run, cache)
    ckpt = run / "checkpoint.pt"
    good = ckpt.read_bytes()
    loaded = load_checkpoint(ckpt)
    assert loaded.step == 2 and loaded.config == cfg
    with pytest.raises(CheckpointError, match="trained for profile 'mini'"):
        load_checkpoint(ckpt, profile="radial")
    mini = load_profile("mini")  # a profile handed down as the object is used as it is
    assert load_checkpoint(ckpt, profile=mini).profile is mini
    with pytest.raises(CheckpointError, match="trained for profile 'mini'"):
        load_checkpoint(ckpt, profile=load_profile("radial"))
    # A longer run over the same directory resumes; truncating its checkpoint is refused.
    longer = cfg.with_(steps=4)
    with pytest.raises(ConfigError, match="already holds a run"):
        train(longer, run, cache)
    ckpt.write_bytes(good[: len(good) // 2])
    with pytest.raises(CheckpointError, match="not a readable checkpoint"):
        train(cfg, run, cache, resume=True)
    assert len(ckpt.read_bytes()) == len(good) // 2  # nothing overwritten
    not_ckpt = tmp_path / "notes.pt"
    not_ckpt.write_text("hello")
    with pytest.raises(CheckpointError):
        load_checkpoint(not_ckpt)
    with pytest.raises(CheckpointError, match="does not exist"):
        load_checkpoint(tmp_path / "missing.pt")


def test_saving_keeps_the_previous_checkpoint(tmp_path: Path, cache: Path) -> None:
    cfg = _tiny_config().with_(steps=4, checkpoint_every=2)
    train(cfg, tmp_path / "r", cache, evaluate_at_end=False)
    ckpt = tmp_path / "r" / "checkpoint.pt"
    assert read_payload(ckpt)["step"] == 4
    assert read_payload(previous_path(ckpt))["step"] == 2


def test_a_stack_the_data_lacks_is_refused() -> None:
    import numpy as np

    empty = np.zeros(0)
    frames = FrameSet(empty, empty, empty, empty, empty, empty, [], {"modalities": ["radar"]})
    cfg = _tiny_config()
    check_stack_data(cfg, frames)
    rc = cfg.with_(model=ModelConfig(detector=DetectorConfig(stack="R+C", width=8)))
    with pytest.raises(ConfigError, match=r"needs \['camera'\]"):
        check_stack_data(rc, frames)


def test_cli_bad_input_is_one_line_and_nonzero(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert train_main([*TINY, "--device", "tpu", "--out", str(tmp_path / "a")]) == 2
    assert "device must be one of" in capsys.readouterr().err
    assert train_main([*TINY, "--mode", "heuristic", "--out", str(tmp_path / "b")]) == 2
    assert "needs --n-r" in capsys.readouterr().err
    if not torch.cuda.is_available():
        assert train_main([*TINY, "--device", "cuda", "--out", str(tmp_path / "c")]) == 2
        assert "no CUDA device" in capsys.readouterr().err


def test_the_recipe_validates_keeps_the_best_and_ends_on_the_hard_mask(
    tmp_path: Path, cache: Path
) -> None:
    """Validation AP in metrics.jsonl, best.pt a whole checkpoint of the best step, and the
    design's three phases with the agreement between its samples and the deployed subset."""
    out = tmp_path / "run"
    args = [*TINY, "--n-val", "4", "--steps", "12", "--log-every", "2", "--val-every", "4"]
    args += ["--keep-best", "--mode", "learned", "--n-r", "3", "--mimo-warmup", "4"]
    args += ["--hard-steps", "4", "--anneal-noise", "--lr-warmup", "2", "--lr-schedule", "cosine"]
    assert train_main([*args, "--out", str(out), "--cache-dir", str(cache)]) == 0
    recs = [json.loads(ln) for ln in (out / "metrics.jsonl").read_text().splitlines()]
    vals = [r for r in recs if "val" in r]
    steps = [r for r in recs if "loss" in r]
    assert [r["step"] for r in vals] == [4, 8, 12] and all("apbev" in r["val"] for r in vals)
    assert [r["phase"] for r in steps] == ["warmup"] * 2 + ["learn"] * 2 + ["hard"] * 2
    assert all(0.0 <= r["agree"] <= 1.0 for r in steps) and steps[-1]["agree"] == 1.0
    metrics = json.loads((out / "metrics.json").read_text())
    best = metrics["best_val"]
    assert best["apbev"] == max(r["val"]["apbev"] for r in vals)
    assert metrics["weights"] == "best validation step"
    assert read_payload(out / "best.pt")["step"] == best["step"]
