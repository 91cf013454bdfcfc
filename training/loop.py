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
from deeperradar.hwconfig.profile import Profile, profile_for

from . import splits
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
from .frames import FrameSet
from .model import DeeperRadarModel
from .predict import evaluate_model
from .progress import Progress, progress_for
from .provenance import provenance
from .ra_cache import RaMapCache, fixed_masks
from .recipe import apply_phase, design_phase, sample_agreement
from .selection import batch_order, check_stack_data, to_tensors
from .train_step import TrainStep, designs, mimo_summary

log = logging.getLogger(__name__)

CHECKPOINT = "checkpoint.pt"
ACCESS_LOG = "access.jsonl"  # the run's split reads (training.splits)
BEST = "best.pt"  # the weights of the best validation step (``val_every``)
METRICS = "metrics.jsonl"
VAL_KEYS = ("apbev", "ap3d", "apbev_0_50", "apbev_50_100", "ap3d_0_50", "ap3d_50_100")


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
    ra_cache: bool = True,
    profile: Profile | None = None,
) -> RunResult:
    """Train one run into ``out_dir`` (checkpoint.pt, metrics.jsonl, metrics.json).

    ``ra_cache``: while the masks are fixed, read each frame's RA map from a cache computed
    once (``training.ra_cache``) instead of running the front-end at every step.
    ``profile``: ``config.profile`` when the caller has loaded it already (else loaded here)."""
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
            ra_cache,
            profile,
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
    ra_cache: bool,
    profile: Profile | None = None,
) -> RunResult:
    """The run's stages: open the run directory, build, loop the steps, finish."""
    device = resolve_device(config.device, ctx)
    if config.batch_size % ctx.world:
        raise ConfigError(
            f"batch_size {config.batch_size} must be divisible by the {ctx.world} processes"
        )
    profile = profile_for(config.profile, profile)
    cache = Path(cache_dir) if cache_dir is not None else out / "cache"
    payload = _open_run(config, profile, out, resume)
    start_step = 0 if payload is None else int(payload["step"])
    own_log = splits.access_log() is None and ctx.is_main
    if own_log:  # a plain run logs its own split reads (an experiment has its own log)
        splits.set_access_log(out / ACCESS_LOG)
    try:
        train_frames = _split_frames(config, profile, "train", cache, workers, ctx, out.name)
        check_stack_data(config, train_frames)
        val_frames = None
        if config.val_every and ctx.is_main:
            val_frames = splits.load_split(config, profile, "val", "select", cache, out.name)
    finally:
        if own_log:
            splits.set_access_log(None)
    run = _build(config, profile, device, ctx, payload)
    if ra_cache:
        run.ra_cache = RaMapCache(train_frames)
    if ctx.is_main:
        _truncate_metrics(out / METRICS, start_step)
    bar: Progress | None = None
    if progress and ctx.is_main:
        bar = progress_for(config.steps, f"train {config.stack}", "step", initial=start_step)
    t0 = time.perf_counter()
    for step in range(start_step, config.steps):
        task, terms = _step(run, config, train_frames, step, device, ctx)
        done = step + 1
        if done % config.log_every == 0 or done == config.steps:
            _log_step(run, config, out, done, task, terms, ctx, (step + 1 - start_step), t0)
        if config.val_every and (done % config.val_every == 0 or done == config.steps):
            if val_frames is not None:  # the main rank scores; the others wait for it
                _validate(run, config, out, done, val_frames, device)
            if ctx.enabled:
                barrier(ctx)
        if done % config.checkpoint_every == 0 and done != config.steps:
            _save(run, config, out, done, {}, ctx)
        if bar is not None:
            bar.update(1)
            bar.set_postfix(
                loss=f"{float(task.detach()) / ctx.world:.3f}",
                n_r=f"{float(run.model.mimo.kappa().detach()):.2f}",
            )
        if on_step is not None:
            on_step(done)
    if bar is not None:
        bar.close()
    frames_seen = (config.steps - start_step) * config.batch_size
    return _finish(run, config, profile, out, cache, workers, evaluate_at_end, ctx, frames_seen, t0)


# --------------------------------------------------------------------------- the stages
@dataclass
class _Run:
    """What the stages share: the model, its step module, the optimizer and the best so far."""

    model: DeeperRadarModel
    step_module: nn.Module
    opt: torch.optim.Optimizer
    base_lr: list[float]
    best: dict[str, Any]
    ra_cache: RaMapCache | None = None  # the fixed masks' RA maps (``training.ra_cache``)


def _open_run(
    config: TrainConfig, profile: Profile, out: Path, resume: bool
) -> dict[str, Any] | None:
    """The checkpoint to resume from (None: a fresh run); refuses to overwrite a run."""
    out.mkdir(parents=True, exist_ok=True)
    ckpt_path = out / CHECKPOINT
    if resume and ckpt_path.exists():
        payload = read_payload(ckpt_path)  # a corrupt file raises; nothing is overwritten
        check_profile(payload, profile, ckpt_path)
        if payload["config"] != config.to_json():
            raise CheckpointError(
                f"{ckpt_path} was written by a different configuration; resume with the same "
                "flags, or train into another --out"
            )
        log.info("resuming %s at step %d", ckpt_path, int(payload["step"]))
        return payload
    if not resume and ckpt_path.exists():
        raise ConfigError(
            f"{out} already holds a run: pass --resume to continue it, or another --out"
        )
    return None


def _split_frames(
    config: TrainConfig,
    profile: Profile,
    split: str,
    cache: Path,
    workers: int,
    ctx: DistContext,
    run: str,
) -> FrameSet:
    """A split's cached frames; one rank simulates the cache, the others wait and read it."""
    if ctx.enabled and not ctx.is_main:
        barrier(ctx)
    purpose = "train" if split == "train" else "select"
    frames = splits.load_split(config, profile, split, purpose, cache, run, workers)
    if ctx.enabled and ctx.is_main:
        barrier(ctx)
    return frames


def _build(
    config: TrainConfig,
    profile: Profile,
    device: torch.device,
    ctx: DistContext,
    payload: dict[str, Any] | None,
) -> _Run:
    """Model, step module (DDP-wrapped when distributed) and Adam with two learning rates."""
    torch.manual_seed(config.seed)
    model = DeeperRadarModel(profile, config.model).to(device)
    if model.frontend is None:  # no radar: the design modules have nothing to learn from
        for design in designs(model):
            for p in design.parameters():
                p.requires_grad_(False)
    step_module: nn.Module = TrainStep(model)
    if ctx.enabled:
        step_module = nn.parallel.DistributedDataParallel(step_module)
    design_ids = {id(p) for d in designs(model) for p in d.parameters()}
    det_params = [p for p in model.parameters() if id(p) not in design_ids and p.requires_grad]
    mimo_params = [p for d in designs(model) for p in d.parameters() if p.requires_grad]
    groups: list[dict[str, Any]] = [{"params": det_params, "lr": config.lr}]
    if mimo_params:
        groups.append({"params": mimo_params, "lr": config.lr_mimo})
    opt = torch.optim.Adam(groups, weight_decay=config.weight_decay)
    best: dict[str, Any] = {"step": None, "apbev": -1.0}
    if payload is not None:
        model.load_state_dict(payload["model"])
        opt.load_state_dict(payload["optimizer"])
        torch.set_rng_state(payload["rng"])
        best = json.loads(payload.get("best", json.dumps(best)))
    return _Run(model, step_module, opt, [g["lr"] for g in groups], best)


def _step(
    run: _Run,
    config: TrainConfig,
    frames: FrameSet,
    step: int,
    device: torch.device,
    ctx: DistContext,
) -> tuple[Tensor, dict[str, Tensor]]:
    """One Adam step on the step's global batch; returns the task loss and its terms."""
    model = run.model
    model.train()
    apply_phase(config, step, run.opt.param_groups, run.base_lr, designs(run.model))
    idx = batch_order(config.seed, step, config.batch_size, len(frames))
    n_pos = float(frames.regmask[np.sort(idx)].sum())  # centres in the global batch
    local = idx[ctx.rank :: ctx.world]
    ra = None if run.ra_cache is None else run.ra_cache.lookup(model, local, device)
    b = to_tensors(frames, local, model, device, with_rd=ra is None)
    heat, reg, budget = run.step_module(b["rd"], b["image"], b["lidar"], ra)
    if b["heat"] is None or b["reg"] is None or b["regmask"] is None:
        raise ConfigError("training frames carry no heat-map or box targets")
    n_box = b["reg"].shape[1]  # 8: the velocity head's channels follow
    terms = {"focal": focal_sum(heat, b["heat"])}
    terms["l1"] = l1_sum(reg[:, :n_box], b["reg"], b["regmask"])
    if model.config.detector.velocity:
        if b["vreg"] is None:
            raise ConfigError("the velocity head needs frames with velocity labels")
        terms["l1_vel"] = l1_sum(reg[:, n_box:], b["vreg"], b["regmask"])
    # DDP averages gradients over ranks: scale the local share so the sum is the global loss.
    task = total_loss(terms, n_pos, config.reg_weight) * ctx.world
    in_budget = any(d.config.mode == "budget" for d in designs(model))
    loss = task + (budget if in_budget else 0.0 * budget)
    run.opt.zero_grad(set_to_none=True)
    loss.backward()
    nn.utils.clip_grad_norm_(model.parameters(), config.grad_clip)
    run.opt.step()
    return task, terms


def _log_step(
    run: _Run,
    config: TrainConfig,
    out: Path,
    done: int,
    task: Tensor,
    terms: dict[str, Tensor],
    ctx: DistContext,
    steps_here: int,
    t0: float,
) -> None:
    """One metrics.jsonl record: the global loss, the design's state and its agreement."""
    # Each rank's share of the global loss, its focal and L1 sums: summed over ranks.
    parts = [task.detach() / ctx.world, terms["focal"].detach(), terms["l1"].detach()]
    if "l1_vel" in terms:
        parts.append(terms["l1_vel"].detach())
    vals = all_reduce_sum(torch.stack(parts), ctx)
    if not ctx.is_main:
        return
    model = run.model
    elapsed = time.perf_counter() - t0
    rec: dict[str, Any] = {
        "step": done,
        "loss": float(vals[0]),
        "kappa": float(model.mimo.kappa().detach()),
        "n_r": mimo_summary(model)["n_r"],
        "tau": model.mimo.tau,
        "lr": run.opt.param_groups[0]["lr"],
        "phase": design_phase(config, done - 1),
        "frames_per_s": steps_here * config.batch_size / max(elapsed, 1e-9),
        "elapsed_s": elapsed,
        "ra_cached": run.ra_cache is not None and fixed_masks(model) is not None,
    }
    if len(vals) > 3:  # the velocity head's L1 sum over the global batch
        rec["l1_vel"] = float(vals[3])
    if model.mimo.learned:
        rec["agree"] = sample_agreement(model.mimo)
    if model.mimo_tx is not None:
        rec["n_tx"] = float(model.mimo_tx.kappa().detach())
        if model.mimo_tx.learned:
            rec["agree_tx"] = sample_agreement(model.mimo_tx)
    with open(out / METRICS, "a") as fh:
        fh.write(json.dumps(rec) + "\n")


def _validate(
    run: _Run,
    config: TrainConfig,
    out: Path,
    done: int,
    frames: FrameSet,
    device: torch.device,
) -> None:
    """Validation AP at this step (logged); the best weights so far kept in best.pt."""
    ev, _ = evaluate_model(run.model, frames, device=str(device))
    rec = {"step": done, "val": {k: ev[k] for k in VAL_KEYS if k in ev}}
    with open(out / METRICS, "a") as fh:
        fh.write(json.dumps(rec) + "\n")
    if ev["apbev"] > run.best["apbev"]:
        run.best = {"step": done, "apbev": float(ev["apbev"]), "ap3d": float(ev["ap3d"])}
        # a whole checkpoint: deeperradar-eval and deeperradar-export take it as it is
        save_checkpoint(out / BEST, _payload(run, config, done, {"val": rec["val"]}))


def _payload(run: _Run, config: TrainConfig, step: int, metrics: dict[str, Any]) -> dict[str, Any]:
    """A checkpoint: config, profile, weights, optimizer, RNG, step, metrics and the design."""
    profile = run.model.profile
    return {
        "config": config.to_json(),
        "profile": {"name": profile.name, "hash": profile.hash},
        "model": run.model.state_dict(),
        "optimizer": run.opt.state_dict(),
        "rng": torch.get_rng_state(),
        "step": step,
        "metrics": json.dumps(metrics),
        "mimo": json.dumps(mimo_summary(run.model)),
        "best": json.dumps(run.best),
    }


def _save(
    run: _Run, config: TrainConfig, out: Path, step: int, metrics: dict[str, Any], ctx: DistContext
) -> None:
    if ctx.is_main:
        save_checkpoint(out / CHECKPOINT, _payload(run, config, step, metrics))


def _finish(
    run: _Run,
    config: TrainConfig,
    profile: Profile,
    out: Path,
    cache: Path,
    workers: int,
    evaluate_at_end: bool,
    ctx: DistContext,
    frames_seen: int,
    t0: float,
) -> RunResult:
    """Restore the best validation weights (``keep_best``), score test, write the checkpoint."""
    train_time = time.perf_counter() - t0
    if config.keep_best and ctx.is_main and run.best["step"] is not None:
        run.model.load_state_dict(read_payload(out / BEST)["model"])
    model = run.model
    metrics: dict[str, Any] = {
        "stack": config.stack,
        "steps": config.steps,
        "train_frames_per_s": frames_seen / max(train_time, 1e-9),
        "world": ctx.world,
        "mimo": mimo_summary(model),
        "provenance": provenance(),  # the code, libraries, CPU and threads this run used
    }
    if config.val_every:
        metrics["best_val"] = run.best
        metrics["weights"] = "best validation step" if config.keep_best else "last step"
    if evaluate_at_end and ctx.is_main and config.data.n_test > 0:
        test = splits.read_test_outside_experiment(
            config, profile, cache, out.name, out / ACCESS_LOG, "end of a training run", workers
        )
        ev, _ = evaluate_model(model, test, device=str(run_device(model)))
        metrics["test"] = ev
    _save(run, config, out, config.steps, metrics, ctx)
    if ctx.is_main:
        (out / "metrics.json").write_text(json.dumps(metrics, indent=1))
    return RunResult(out / CHECKPOINT, metrics)


def run_device(model: nn.Module) -> torch.device:
    return next(model.parameters()).device
