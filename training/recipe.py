"""The training recipe as pure functions of the step: learning rate, design phase, temperature.

A run of ``steps`` steps has up to three phases for its design modules (DESIGN 4.2):

1. ``warmup`` (the first ``mimo_warmup`` steps): the detector learns on masks drawn from the
   design's initial distribution (every subset of the budget about equally likely) while the
   design's parameters stay put: the fusion outputs start at zero, so the design would
   otherwise commit on a blind detector's gradient;
2. ``learn``: the design's scores and budget move; the temperature falls from ``tau_start`` to
   ``tau_end`` over this phase, and with ``MimoConfig.anneal_noise`` the scores' logistic noise
   shrinks with it (scale ``tau / tau_start``), so late samples are the deployed subset;
3. ``hard`` (the last ``hard_steps`` steps): the design is frozen and the detector trains on the
   deployed hard mask, the subset it will run on.

The detector's learning rate warms up linearly over ``lr_warmup`` steps and then follows
``lr_schedule`` (constant, or a cosine down to ``lr_final`` x ``lr``).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import torch

if TYPE_CHECKING:
    from .config import TrainConfig
    from .mimo import MimoDesign

PHASES = ("warmup", "learn", "hard")
AGREEMENT_SAMPLES = 256


def lr_scale(config: TrainConfig, step: int) -> float:
    """Multiplier of the base learning rates at ``step`` (0-based)."""
    if step < config.lr_warmup:
        return (step + 1) / config.lr_warmup
    if config.lr_schedule == "constant":
        return 1.0
    span = max(config.steps - config.lr_warmup - 1, 1)
    frac = min((step - config.lr_warmup) / span, 1.0)
    return config.lr_final + (1.0 - config.lr_final) * 0.5 * (1.0 + math.cos(math.pi * frac))


def design_phase(config: TrainConfig, step: int) -> str:
    """``warmup``, ``learn`` or ``hard`` (see the module docstring)."""
    if step < config.mimo_warmup:
        return "warmup"
    if step >= config.steps - config.hard_steps:
        return "hard"
    return "learn"


def design_temperature(config: TrainConfig, step: int) -> float:
    """Exponential fall from ``tau_start`` to ``tau_end`` over the ``learn`` phase."""
    first = config.mimo_warmup
    last = config.steps - config.hard_steps - 1
    frac = 0.0 if last <= first else min(max((step - first) / (last - first), 0.0), 1.0)
    return float(config.tau_start * (config.tau_end / config.tau_start) ** frac)


@torch.no_grad()
def sample_agreement(design: MimoDesign, n: int = AGREEMENT_SAMPLES, seed: int = 0) -> float:
    """Fraction of train-time samples whose subset (top-k of the noisy scores, k the deployed
    size) is exactly the deployed subset: 1.0 when training sees what deployment runs."""
    if design.deployed or not design.learned:
        return 1.0
    gen = torch.Generator().manual_seed(seed)
    scores = design.scores(n, gen)  # (n, N_R) at the current noise scale
    k = design.n_deploy()
    picked = torch.zeros_like(scores).scatter_(1, scores.topk(k, dim=1).indices, 1.0)
    return float((picked == design.hard_mask()[None]).all(dim=1).float().mean())


def apply_phase(
    config: TrainConfig,
    step: int,
    param_groups: list[dict[str, Any]],
    base_lr: Sequence[float],
    designs: Sequence[MimoDesign],
) -> None:
    """Set this step's learning rates (group 0 the detector, group 1 the designs: 0 outside
    the learning phase), the designs' temperature and score noise, and the hard phase."""
    scale = lr_scale(config, step)
    phase = design_phase(config, step)
    for i, group in enumerate(param_groups):
        design_frozen = i == 1 and phase != "learn"
        group["lr"] = 0.0 if design_frozen else base_lr[i] * scale
    tau = design_temperature(config, step)
    for design in designs:
        design.tau = tau
        design.noise = tau / config.tau_start if design.config.anneal_noise else 1.0
        design.deployed = phase == "hard"
