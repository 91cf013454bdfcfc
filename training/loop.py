"""The training loop of the design module + fusion detector (one run, one process or DDP).

``train(config, out_dir)`` runs ``config.steps`` Adam steps on cached frames (which frames, and
which batch each step reads, is ``training.selection``),
logs metrics as JSON lines, checkpoints atomically every ``checkpoint_every`` steps and at the
end, and evaluates the deploy-time model (the hard mask) on the test split. With ``resume`` it
continues exactly where the last checkpoint left off: weights, optimizer, RNG and data order
(the order of a step is a pure function of the seed and the step), so a killed run resumed
ends with the same weights as one never interrupted.

Loss: ``(focal + reg_weight * L1) / n_centres + lambda * kappa``; ``n_centres`` counts the box
centres of the *global* batch, so a DDP run matches one process on the same global batch.
"""

from __future__ import annotations

import json
import logging
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import Tensor, nn

from deeperradar.hwconfig.errors import CheckpointError, ConfigError
from deeperradar.hwconfig.profile import load_profile

from .checkpoint import check_profile, read_payload, save_checkpoint
from .config import TrainConfig
from .detector.losses import focal_sum, l1_sum, total_loss
from .dist import (
    DistContext,
    all_reduce_sum,
    barrier,
    init_distributed,
    resolve_device,
    shutdown,
)
from .mimo import MimoDesign, temperature_at
from .model import DeeperRadarModel
from .predict import evaluate_model
from .progress import Progress, progress_for
from .provenance import provenance
from .selection import batch_order, check_stack_data, frames_for, to_tensors

log = logging.getLogger(__name__)

CHECKPOINT = "checkpoint.pt"
METRICS = "metrics.jsonl"


# --------------------------------------------------------------------------- the step
class TrainStep(nn.Module):
    """The whole differentiable step as one module, so DDP can wrap it."""

    def __init__(self, model: DeeperRadarModel) -> None:
        super().__init__()
        self.model = model

    def forward(
        self, rd: Tensor | None, image: Tensor | None, lidar: Tensor | None
    ) -> tuple[Tensor, Tensor, Tensor]:
        feats = [x for x in (rd, image, lidar) if x is not None]
        b = feats[0].shape[0]
        radar = self.model.frontend is not None
        mask = self.model.mimo(1).expand(b, -1) if radar else None
        tx_mask = self.model.tx_mask(b) if radar else None
        heat, reg = self.model(rd, image, lidar, mask, tx_mask)
        return heat, reg, self.model.budget_loss()


def mimo_summary(model: DeeperRadarModel) -> dict[str, Any]:
    """The Rx design's state (mode, kappa, kept Rx, scores), with the Tx design's under "tx"
    when the model has one."""
    out = _design_summary(model.mimo, "n_rx", "rx")
    if model.mimo_tx is not None:
        out["tx"] = _design_summary(model.mimo_tx, "n_tx", "tx")
    return out


def _design_summary(m: MimoDesign, n_key: str, list_key: str) -> dict[str, Any]:
    return {
        "mode": m.config.mode,
        "kappa": float(m.kappa().detach()),
        n_key: m.n_deploy() if m.learned else len(m.selected_rx()),
        list_key: m.selected_rx(),
        "log_alpha": [round(float(v), 4) for v in m.log_alpha.detach()],
    }


def _designs(model: DeeperRadarModel) -> list[MimoDesign]:
    return [d for d in (model.mimo, model.mimo_tx) if d is not None]


# --------------------------------------------------------------------------- training
@dataclass
class RunResult:
    checkpoint: Path
    metrics: dict[str, Any]


def _truncate_metrics(path: Path, step: int) -> None:
    if not path.exists():
        return
    keep = [
        ln for ln in path.read_text().splitlines() if ln and json.loads(ln).get("step", 0) <= step
    ]
    path.write_text("".join(ln + "\n" for ln in keep))


def train(
    config: TrainConfig,
    out_dir: str | Path,
    cache_dir: str | Path | None = None,
    resume: bool = False,
    progress: bool = False,
    workers: int = 1,
    evaluate_at_end: bool = True,
    on_step: Callable[[int], None] | None = None,
) -> RunResult:
    """Train one run into ``out_dir`` (checkpoint.pt, metrics.jsonl, metrics.json)."""
    ctx = init_distributed(config.device)
    try:
        return _train(
            config,
            Path(out_dir),
            cache_dir,
            resume,
            progress,
            workers,
            evaluate_at_end,
            on_step,
            ctx,
        )
    finally:
        shutdown(ctx)


def _train(
    config: TrainConfig,
    out: Path,
    cache_dir: str | Path | None,
    resume: bool,
    progress: bool,
    workers: int,
    evaluate_at_end: bool,
    on_step: Callable[[int], None] | None,
    ctx: DistContext,
) -> RunResult:
    device = resolve_device(config.device, ctx)
    if config.batch_size % ctx.world:
        raise ConfigError(
            f"batch_size {config.batch_size} must be divisible by the {ctx.world} processes"
        )
    profile = load_profile(config.profile)
    cache = Path(cache_dir) if cache_dir is not None else out / "cache"
    out.mkdir(parents=True, exist_ok=True)
    ckpt_path = out / CHECKPOINT
    start_step = 0
    payload = None
    if resume and ckpt_path.exists():
        payload = read_payload(ckpt_path)  # a corrupt file raises; nothing is overwritten
        check_profile(payload, profile, ckpt_path)
        if payload["config"] != config.to_json():
            raise CheckpointError(
                f"{ckpt_path} was written by a different configuration; resume with the same "
                "flags, or train into another --out"
            )
        start_step = int(payload["step"])
    elif not resume and ckpt_path.exists():
        raise ConfigError(
            f"{out} already holds a run: pass --resume to continue it, or another --out"
        )

    # One rank simulates the frame cache; the others wait and read it.
    if ctx.enabled and not ctx.is_main:
        barrier(ctx)
    train_frames = frames_for(config, profile, "train", cache, workers)
    if ctx.enabled and ctx.is_main:
        barrier(ctx)
    check_stack_data(config, train_frames)
    torch.manual_seed(config.seed)
    model = DeeperRadarModel(profile, config.model).to(device)
    if model.frontend is None:  # no radar: the design modules have nothing to learn from
        for design in _designs(model):
            for p in design.parameters():
                p.requires_grad_(False)
    step_module: nn.Module = TrainStep(model)
    if ctx.enabled:
        step_module = nn.parallel.DistributedDataParallel(step_module)
    design_ids = {id(p) for d in _designs(model) for p in d.parameters()}
    det_params = [p for p in model.parameters() if id(p) not in design_ids and p.requires_grad]
    mimo_params = [p for d in _designs(model) for p in d.parameters() if p.requires_grad]
    groups: list[dict[str, Any]] = [{"params": det_params, "lr": config.lr}]
    if mimo_params:
        groups.append({"params": mimo_params, "lr": config.lr_mimo})
    opt = torch.optim.Adam(groups, weight_decay=config.weight_decay)
    if payload is not None:
        model.load_state_dict(payload["model"])
        opt.load_state_dict(payload["optimizer"])
        torch.set_rng_state(payload["rng"])
        log.info("resumed %s at step %d", ckpt_path, start_step)
    metrics_path = out / METRICS
    if ctx.is_main:
        _truncate_metrics(metrics_path, start_step)

    def save(step: int, metrics: dict[str, Any]) -> None:
        if not ctx.is_main:
            return
        save_checkpoint(
            ckpt_path,
            {
                "config": config.to_json(),
                "profile": {"name": profile.name, "hash": profile.hash},
                "model": model.state_dict(),
                "optimizer": opt.state_dict(),
                "rng": torch.get_rng_state(),
                "step": step,
                "metrics": json.dumps(metrics),
                "mimo": json.dumps(mimo_summary(model)),
            },
        )

    bar: Progress | None = None
    if progress and ctx.is_main:
        bar = progress_for(config.steps, f"train {config.stack}", "step", initial=start_step)
    t0, frames_seen = time.perf_counter(), 0
    for step in range(start_step, config.steps):
        model.train()
        for design in _designs(model):
            design.tau = temperature_at(step, config.steps, config.tau_start, config.tau_end)
        idx = batch_order(config.seed, step, config.batch_size, len(train_frames))
        n_pos = float(train_frames.regmask[np.sort(idx)].sum())  # centres in the global batch
        b = to_tensors(train_frames, idx[ctx.rank :: ctx.world], model, device)
        heat, reg, budget = step_module(b["rd"], b["image"], b["lidar"])
        assert b["heat"] is not None and b["reg"] is not None and b["regmask"] is not None
        terms = {"focal": focal_sum(heat, b["heat"]), "l1": l1_sum(reg, b["reg"], b["regmask"])}
        # DDP averages gradients over ranks: scale the local share so the sum is the global loss.
        task = total_loss(terms, n_pos, config.reg_weight) * ctx.world
        in_budget = any(d.config.mode == "budget" for d in _designs(model))
        loss = task + (budget if in_budget else 0.0 * budget)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        nn.utils.clip_grad_norm_(model.parameters(), config.grad_clip)
        opt.step()
        frames_seen += config.batch_size
        done = step + 1
        if done % config.log_every == 0 or done == config.steps:
            # Each rank's share of the global loss, its focal and L1 sums: summed over ranks.
            vals = all_reduce_sum(
                torch.stack(
                    [task.detach() / ctx.world, terms["focal"].detach(), terms["l1"].detach()]
                ),
                ctx,
            )
            if ctx.is_main:
                rec = {
                    "step": done,
                    "loss": float(vals[0]),
                    "kappa": float(model.mimo.kappa().detach()),
                    "n_rx": mimo_summary(model)["n_rx"],
                    **(
                        {}
                        if model.mimo_tx is None
                        else {"n_tx": float(model.mimo_tx.kappa().detach())}
                    ),
                    "tau": model.mimo.tau,
                    "frames_per_s": frames_seen / max(time.perf_counter() - t0, 1e-9),
                    "elapsed_s": time.perf_counter() - t0,
                }
                with open(metrics_path, "a") as fh:
                    fh.write(json.dumps(rec) + "\n")
        if done % config.checkpoint_every == 0 and done != config.steps:
            save(done, {})
        if bar is not None:
            bar.update(1)
            bar.set_postfix(
                loss=f"{float(task.detach()) / ctx.world:.3f}",
                n_rx=f"{float(model.mimo.kappa().detach()):.2f}",
            )
        if on_step is not None:
            on_step(done)
    if bar is not None:
        bar.close()
    train_time = time.perf_counter() - t0
    metrics: dict[str, Any] = {
        "stack": config.stack,
        "steps": config.steps,
        "train_frames_per_s": frames_seen / max(train_time, 1e-9),
        "world": ctx.world,
        "mimo": mimo_summary(model),
        "provenance": provenance(),  # the code, libraries, CPU and threads this run used
    }
    if evaluate_at_end and ctx.is_main and config.data.n_test > 0:
        test = frames_for(config, profile, "test", cache, workers)
        ev, _ = evaluate_model(model, test, device=str(device))
        metrics["test"] = ev
    save(config.steps, metrics)
    if ctx.is_main:
        (out / "metrics.json").write_text(json.dumps(metrics, indent=1))
    return RunResult(ckpt_path, metrics)
