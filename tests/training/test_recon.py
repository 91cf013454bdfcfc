"""U-Net shapes, PSNR known answers, the fixed data range and the recon CLI end to end."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
import torch

from deeperradar.hwconfig import load_profile
from deeperradar.hwconfig.errors import ConfigError
from deeperradar.runtime.dsp import log_compress as np_log_compress
from deeperradar.training import cli_recon, recon_loop
from deeperradar.training.recon import UNet, UNetConfig, data_range, psnr


@pytest.mark.parametrize("depth", [1, 2, 3])
def test_unet_keeps_the_map_shape(depth: int) -> None:
    p = load_profile("mini")
    net = UNet(UNetConfig(base=4, depth=depth))
    x = torch.rand(2, 1, p.n_angle, p.n_range)
    assert net(x).shape == x.shape
    with pytest.raises(ConfigError):
        net(torch.rand(2, 1, 63, 128))


def test_residual_unet_starts_as_the_identity() -> None:
    net = UNet(UNetConfig(base=4))
    x = torch.rand(1, 1, 16, 32)
    assert torch.equal(net(x), x)


def test_psnr_known_answers() -> None:
    target = torch.zeros(3, 8, 8)
    pred = torch.full((3, 8, 8), 0.1)  # MSE 0.01 on a data range of 1 -> 20 dB
    assert torch.allclose(psnr(pred, target), torch.full((3,), 20.0))
    assert torch.allclose(psnr(pred * 10, target, data_range=10.0), torch.full((3,), 20.0))
    pred2 = target.clone()
    pred2[:, 0, 0] = 1.0  # MSE 1/64 -> 10 log10(64)
    assert torch.allclose(psnr(pred2, target), torch.full((3,), 10 * math.log10(64)))
    assert torch.isinf(psnr(target, target)).all()
    with pytest.raises(ConfigError):
        psnr(torch.zeros(2, 2), torch.zeros(3, 3))


def test_data_range_is_fixed_and_matches_runtime_log_compress() -> None:
    p = load_profile("mini")
    dr = data_range(p, floor_db=0.0)
    assert dr.ceil_db == pytest.approx(20 * math.log10(p.full_scale * p.n_virtual))
    assert dr.dynamic_range_db == pytest.approx(dr.ceil_db)
    ra = np.abs(np.random.default_rng(0).normal(0, 1e4, (p.n_angle, p.n_range))).astype(np.float32)
    ours = dr.compress(torch.from_numpy(ra)).numpy()
    np.testing.assert_allclose(ours, np_log_compress(ra, p, floor_db=0.0), atol=1e-5)
    # a map's own statistics do not move the scale: scaling the map by 10 shifts 20 dB
    shifted = dr.compress(torch.from_numpy(ra * 10)).numpy()
    inside = (ours > 0.01) & (ours < 0.8)
    np.testing.assert_allclose((shifted - ours)[inside], 20.0 / dr.dynamic_range_db, atol=1e-4)
    with pytest.raises(ConfigError):
        data_range(p, floor_db=500.0)


@pytest.mark.parametrize("mode,n_r", [("learned", "4"), ("heuristic", "5"), ("budget", "7.5")])
def test_cli_runs_end_to_end_and_checkpoint_reloads(
    tmp_path: Path, mode: str, n_r: str, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / mode
    argv = ["--mode", mode, "--n-r", n_r, "--steps", "4", "--batch", "2", "--n-train", "4",
            "--n-test", "2", "--source", "points", "--unet-base", "4", "--out", str(out),
            "--cache-dir", str(tmp_path), "--quiet", "--layout", "3"]  # fmt: skip
    assert cli_recon.main(argv) == 0
    metrics = json.loads((out / "metrics.json").read_text())
    assert np.isfinite(metrics["psnr"])
    ckpt = torch.load(out / "checkpoint.pt", weights_only=True)
    assert ckpt["config"]["mode"] == mode
    cfg, unet, design, saved = recon_loop.load_checkpoint(out / "checkpoint.pt")
    assert cfg.mode == mode and saved["psnr"] == metrics["psnr"]
    assert torch.equal(design.hard_mask(), ckpt["hard_mask"])
    assert len(design.selected_rx()) == metrics["n_r_deploy"]
    if mode != "budget":
        assert metrics["n_r_deploy"] == int(float(n_r))
    assert sorted(tmp_path.glob("recon_cache_*.npz"))  # the cache is shared between runs


def test_cli_rejects_bad_config(capsys: pytest.CaptureFixture[str]) -> None:
    assert cli_recon.main(["--mode", "learned"]) == 2  # no --n-r
    err = capsys.readouterr().err
    assert err.startswith("deeperradar-recon: error: ") and "n_active" in err
