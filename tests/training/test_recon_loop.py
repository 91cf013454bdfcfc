"""The reconstruction loop's edges: the frame cache key, checkpoint loading, CLI errors."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import pytest
import torch

from deeperradar.hwconfig import load_profile
from deeperradar.hwconfig.errors import CheckpointError
from deeperradar.training import cli_recon, recon, recon_loop
from deeperradar.training.data import SceneConfig

PROFILE = load_profile("mini")


def test_cache_key_follows_the_simulator(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    cfg = recon_loop.ReconTrainConfig(mode="learned", n_r=4, source="synthetic")
    key = recon_loop.cache_path(cfg, PROFILE, tmp_path)
    assert key == recon_loop.cache_path(cfg, PROFILE, tmp_path)  # deterministic
    assert key != recon_loop.cache_path(replace(cfg, data_seed=1), PROFILE, tmp_path)
    assert key != recon_loop.cache_path(replace(cfg, source="points"), PROFILE, tmp_path)
    # other simulator settings (here: twice the thermal noise) never reuse the old cache
    noisier = SceneConfig(modalities=("radar",), noise_level=2.0)
    monkeypatch.setattr(recon, "_radar_only_scenes", lambda: noisier)
    assert key != recon_loop.cache_path(cfg, PROFILE, tmp_path)


def test_cli_trains_checkpoint_reloads_and_bad_files_are_clear_errors(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "run"
    argv = ["--mode", "learned", "--n-r", "3", "--steps", "2", "--batch", "2", "--n-train",
            "2", "--n-test", "2", "--source", "points", "--unet-base", "4", "--out", str(out),
            "--quiet"]  # fmt: skip
    assert cli_recon.main(argv) == 0
    ckpt_path = out / "checkpoint.pt"
    cfg, _, design, metrics = recon_loop.load_checkpoint(ckpt_path)
    assert cfg.n_r == 3 and len(design.selected_rx()) == 3 == metrics["n_r_deploy"]
    assert not list(out.glob(".*.part"))  # the atomic write left no temp file behind
    truncated = tmp_path / "truncated.pt"
    truncated.write_bytes(ckpt_path.read_bytes()[:200])
    with pytest.raises(CheckpointError, match="not a readable"):
        recon_loop.load_checkpoint(truncated)
    other = torch.load(ckpt_path, weights_only=True)
    other["profile"]["hash"] = "0" * 64
    torch.save(other, tmp_path / "other.pt")
    with pytest.raises(CheckpointError, match="hash"):
        recon_loop.load_checkpoint(tmp_path / "other.pt")
    other["version"] = 99
    torch.save(other, tmp_path / "v99.pt")
    with pytest.raises(CheckpointError, match="version"):
        recon_loop.load_checkpoint(tmp_path / "v99.pt")


def test_cli_unknown_profile_is_one_line_error(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    argv = ["--profile", "no-such-profile", "--mode", "learned", "--n-r", "3", "--out",
            str(tmp_path), "--quiet"]  # fmt: skip
    assert cli_recon.main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("deeperradar-recon: error:") and "no-such-profile" in err
    assert "\n" not in err


def test_a_config_stored_before_the_rename_reads_with_n_r() -> None:
    """Checkpoints and runs stored before n_R was renamed name it "n_rx"."""
    old = recon_loop.ReconTrainConfig.from_dict({"mode": "learned", "n_rx": 4, "steps": 3})
    assert old == recon_loop.ReconTrainConfig(mode="learned", n_r=4, steps=3)
    new = {"mode": "learned", "n_r": 5}
    assert recon_loop.ReconTrainConfig.from_dict(new).n_r == 5
