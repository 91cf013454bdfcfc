"""Reconstruction training (paper Q1): frame cache, train loop, evaluation, checkpoints.

One run trains the design module with a U-Net that maps the subsampled RA map to the
full-array map (``train``). Range-Doppler cubes and full-array targets are computed once per
dataset and cached (.npz, keyed by the profile, the frame source's fingerprint and sizes);
the subsampled input of a learned design is recomputed every step from the cached cube
through the differentiable front-end, so the task loss reaches the mask, while a heuristic
layout's inputs are computed once. The checkpoint (``checkpoint.pt``, plain dicts and
tensors: ``torch.load(..., weights_only=True)``) carries its own config and is written
atomically. ``deeperradar-recon`` (``training.cli_recon``) and the Q1 experiment call this.
"""

from __future__ import annotations

import json
import logging
import time
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np
import torch

from deeperradar.hwconfig.errors import CheckpointError
from deeperradar.hwconfig.files import atomic_path, write_atomic
from deeperradar.hwconfig.profile import Profile, load_profile

from .checkpoint import check_profile, read_payload, save_checkpoint
from .frontend import FrontendConfig, RadarFrontend
from .mimo import MimoDesign, temperature_at
from .progress import progress_for
from .recon import FrameCache, UNet, UNetConfig, build_cache, data_range, psnr, source_fingerprint
from .recon_config import ReconTrainConfig

log = logging.getLogger(__name__)


# --------------------------------------------------------------------------- data
def cache_path(cfg: ReconTrainConfig, profile: Profile, directory: Path) -> Path:
    """Cache file of this run's frames: profile, frame source (its fingerprint), seed, sizes.

    The fingerprint changes with the simulator's settings and output, so a cache built by an
    older simulator is never read back as current data.
    """
    source = f"{cfg.source}{source_fingerprint(profile, cfg.source, cfg.data_seed)}"
    key = f"{profile.name}-{profile.hash[:8]}-{source}-s{cfg.data_seed}"
    return directory / f"recon_cache_{key}-{cfg.method}-{cfg.n_train}-{cfg.n_test}.npz"


def load_or_build_cache(
    cfg: ReconTrainConfig, profile: Profile, directory: Path
) -> tuple[FrameCache, FrameCache]:
    """Train and test caches from ``directory`` (built and saved on first use)."""
    path = cache_path(cfg, profile, directory)
    if path.is_file():
        with np.load(path) as z:
            return FrameCache(z["rd_train"], z["target_train"]), FrameCache(
                z["rd_test"], z["target_test"]
            )
    t0 = time.perf_counter()
    train = build_cache(profile, "train", cfg.n_train, cfg.data_seed, cfg.source, cfg.method)
    test = build_cache(profile, "test", cfg.n_test, cfg.data_seed, cfg.source, cfg.method)
    directory.mkdir(parents=True, exist_ok=True)
    with atomic_path(path, unique=True) as tmp, open(tmp, "wb") as fh:  # np.savez adds no suffix
        np.savez(fh, rd_train=train.rd, target_train=train.target, rd_test=test.rd,
                 target_test=test.target)  # fmt: skip
    log.info("cached %d+%d frames in %.1f s -> %s", cfg.n_train, cfg.n_test,
             time.perf_counter() - t0, path)  # fmt: skip
    return train, test


def _maps(
    frontend: RadarFrontend, rd: torch.Tensor, mask: torch.Tensor, chunk: int = 16
) -> torch.Tensor:
    """Linear RA maps (F, A, N) of cached cubes under one fixed mask (R,), no gradient."""
    with torch.no_grad():
        return torch.cat(
            [frontend.ra_from_rd(rd[i : i + chunk], mask) for i in range(0, len(rd), chunk)]
        )


# --------------------------------------------------------------------------- training
def evaluate(
    unet: UNet, frontend: RadarFrontend, design: MimoDesign, cache: FrameCache, compress: Any
) -> dict[str, float]:
    """Test PSNR (dB, mean and std over frames) with the deploy-time hard mask; plus the
    PSNR of the input itself and of one train-time (relaxed) mask sample per frame."""
    rd = torch.from_numpy(cache.rd)
    target = compress(torch.from_numpy(cache.target))[:, None]  # (F, 1, A, N)
    unet.eval()
    out: dict[str, float] = {}
    with torch.no_grad():
        x_hard = compress(_maps(frontend, rd, design.hard_mask()))[:, None]
        p = psnr(unet(x_hard), target)  # (F, 1)
        out["psnr"], out["psnr_std"] = float(p.mean()), float(p.std())
        out["psnr_input"] = float(psnr(x_hard, target).mean())
        if design.learned:
            design.train()
            soft = torch.cat(
                [
                    frontend.ra_from_rd(rd[i : i + 16], design.sample(len(rd[i : i + 16])))
                    for i in range(0, len(rd), 16)
                ]
            )
            design.eval()
            out["psnr_relaxed_mask"] = float(psnr(unet(compress(soft)[:, None]), target).mean())
    unet.train()
    return out


def train(
    cfg: ReconTrainConfig, out_dir: Path, cache_dir: Path, progress: bool = True
) -> dict[str, Any]:
    """One run: returns the metrics dict (also written to ``out_dir/metrics.json``)."""
    torch.set_num_threads(cfg.threads)
    torch.manual_seed(cfg.seed)
    rng = np.random.default_rng(cfg.seed)
    profile = load_profile(cfg.profile)
    train_cache, test_cache = load_or_build_cache(cfg, profile, cache_dir)
    frontend = RadarFrontend(profile, FrontendConfig(method=cfg.method))
    dr = data_range(profile, cfg.floor_db)
    design = MimoDesign(profile.rx_az, cfg.mimo_config())
    unet = UNet(UNetConfig(base=cfg.unet_base, depth=cfg.unet_depth))
    groups = [{"params": list(unet.parameters()), "lr": cfg.lr}]
    design_params = [p for p in design.parameters() if p.requires_grad]
    if design_params:
        groups.append({"params": design_params, "lr": cfg.lr_design})
    opt = torch.optim.Adam(groups)
    rd = torch.from_numpy(train_cache.rd)  # (F, C, N, R)
    target = dr.compress(torch.from_numpy(train_cache.target))[:, None]  # (F, 1, A, N)
    fixed_x = None if design.learned else dr.compress(_maps(frontend, rd, design.hard_mask()))
    n_soft = int(round(cfg.steps * (1.0 - cfg.hard_finetune))) if design.learned else 0
    history: list[dict[str, float]] = []
    t0 = time.perf_counter()
    bar = progress_for(cfg.steps, f"{cfg.mode} n_R={cfg.n_r}", "step") if progress else None
    for step in range(cfg.steps):
        idx = torch.from_numpy(rng.choice(len(rd), cfg.batch, replace=False))
        opt.zero_grad(set_to_none=True)
        if fixed_x is not None:
            x = fixed_x[idx][:, None]
        elif step < n_soft:
            design.tau = temperature_at(step, n_soft, cfg.tau_start, cfg.tau_end)
            m = design.sample(cfg.batch)  # (B, R) relaxed mask, one per frame
            x = dr.compress(frontend.ra_from_rd(rd[idx], m))[:, None]  # (B, 1, A, N)
        else:  # hard fine-tuning: the deploy-time mask, design frozen
            if step == n_soft:
                for p in design_params:
                    p.requires_grad_(False)
            x = dr.compress(_maps(frontend, rd[idx], design.hard_mask()))[:, None]
        mse = (unet(x) - target[idx]).square().mean()
        loss = mse + design.budget_loss()
        loss.backward()
        opt.step()
        if step % 10 == 0 or step == cfg.steps - 1:
            kappa = float(design.kappa().detach())
            if bar is not None:
                bar.set_postfix(mse=f"{float(mse.detach()):.2e}", kappa=f"{kappa:.2f}")
            history.append(
                {"step": step, "mse": float(mse.detach()), "kappa": kappa, "tau": design.tau}
            )
        if bar is not None:
            bar.update(1)
    if bar is not None:
        bar.close()
    design.eval()
    metrics: dict[str, Any] = dict(evaluate(unet, frontend, design, test_cache, dr.compress))
    metrics.update(
        n_r_deploy=design.n_deploy(),
        kappa=float(design.kappa().detach()),
        selected_rx=design.selected_rx(),
        train_seconds=time.perf_counter() - t0,
        floor_db=dr.floor_db,
        ceil_db=dr.ceil_db,
        data_fingerprint=source_fingerprint(profile, cfg.source, cfg.data_seed),
        torch_threads=torch.get_num_threads(),
    )
    out_dir.mkdir(parents=True, exist_ok=True)
    save_checkpoint(  # the project's one checkpoint format (atomic, fsynced, weights-only)
        out_dir / "checkpoint.pt",
        {
            "config": asdict(cfg),
            "profile": {"name": profile.name, "hash": profile.hash},
            "model": {"unet": unet.state_dict(), "design": design.state_dict()},
            "step": cfg.steps,
            "unet_config": asdict(unet.config),
            "hard_mask": design.hard_mask(),
            "metrics": metrics,
            "history": history,
        },
    )
    # written last and atomically: its presence = run done
    write_atomic(out_dir / "metrics.json", json.dumps({"config": asdict(cfg), **metrics}, indent=2))
    return metrics


def load_checkpoint(path: Path) -> tuple[ReconTrainConfig, UNet, MimoDesign, dict[str, Any]]:
    """Rebuild a run from its checkpoint (``training.checkpoint``: a weights-only load)."""
    ckpt = read_payload(path)
    try:
        cfg = ReconTrainConfig.from_dict(ckpt["config"])
    except TypeError as err:
        raise CheckpointError(f"{path} is not a reconstruction checkpoint: {err}") from err
    profile = load_profile(cfg.profile)
    check_profile(ckpt, profile, path)
    unet = UNet(UNetConfig(**ckpt["unet_config"]))
    unet.load_state_dict(ckpt["model"]["unet"])
    design = MimoDesign(profile.rx_az, cfg.mimo_config())
    design.load_state_dict(ckpt["model"]["design"])
    return cfg, unet, design, ckpt["metrics"]
