"""The training recipe: learning-rate schedule, the design module's phases and agreement."""

from __future__ import annotations

import pytest
import torch

from deeperradar.hwconfig.errors import ConfigError
from deeperradar.training.config import DataConfig, TrainConfig
from deeperradar.training.mimo import MimoConfig, MimoDesign
from deeperradar.training.recipe import (
    design_phase,
    design_temperature,
    lr_scale,
    sample_agreement,
)

DATA = DataConfig(n_train=16, n_val=4, n_test=4)


def _cfg(**kw: object) -> TrainConfig:
    return TrainConfig(data=DATA, steps=100, **kw)  # type: ignore[arg-type]


def test_lr_warms_up_then_follows_the_cosine_to_its_floor() -> None:
    c = _cfg(lr_warmup=10, lr_schedule="cosine", lr_final=0.1)
    assert lr_scale(c, 0) == pytest.approx(0.1) and lr_scale(c, 9) == pytest.approx(1.0)
    assert lr_scale(c, 10) == pytest.approx(1.0)
    assert lr_scale(c, 99) == pytest.approx(0.1)
    mid = lr_scale(c, 10 + 89 // 2)
    assert 0.5 < mid < 0.6  # half-way down the cosine: (1 + 0.1) / 2
    assert lr_scale(_cfg(), 50) == 1.0  # constant by default


def test_phases_and_the_temperature_over_the_learning_phase() -> None:
    c = _cfg(mimo_warmup=20, hard_steps=30, tau_start=1.0, tau_end=0.1)
    assert [design_phase(c, s) for s in (0, 19, 20, 69, 70, 99)] == [
        "warmup", "warmup", "learn", "learn", "hard", "hard",
    ]  # fmt: skip
    assert design_temperature(c, 0) == design_temperature(c, 20) == pytest.approx(1.0)
    assert design_temperature(c, 69) == pytest.approx(0.1)
    assert design_temperature(c, 99) == pytest.approx(0.1)


def test_bad_recipes_are_refused() -> None:
    with pytest.raises(ConfigError, match="no step"):
        _cfg(mimo_warmup=60, hard_steps=40)
    with pytest.raises(ConfigError, match="validation frames"):
        TrainConfig(data=DataConfig(n_train=16), steps=10, val_every=5)
    with pytest.raises(ConfigError, match="keep_best"):
        _cfg(keep_best=True)
    with pytest.raises(ConfigError, match="lr_schedule"):
        _cfg(lr_schedule="step")


def test_agreement_rises_as_the_noise_shrinks() -> None:
    torch.manual_seed(0)
    d = MimoDesign(list(range(16)), MimoConfig(mode="learned", n_active=3, anneal_noise=True))
    with torch.no_grad():
        d.log_alpha.copy_(torch.linspace(-1.0, 1.0, 16))  # a clear top 3: Rx 13, 14, 15
    d.noise = 1.0
    noisy = sample_agreement(d)
    d.noise = 0.05
    quiet = sample_agreement(d)
    assert noisy < 0.5 < quiet <= 1.0
    d.deployed = True  # the last phase trains on the hard mask itself
    assert sample_agreement(d) == 1.0
    assert torch.equal(d.sample(4), d.hard_mask().expand(4, -1))


def test_apply_phase_freezes_the_design_outside_learning_and_deploys_in_the_hard_phase() -> None:
    from deeperradar.training.recipe import apply_phase

    c = _cfg(mimo_warmup=20, hard_steps=30, lr_warmup=0, tau_start=1.0, tau_end=0.1)
    d = MimoDesign(list(range(16)), MimoConfig(mode="learned", n_active=3, anneal_noise=True))
    groups: list[dict[str, object]] = [{"lr": None}, {"lr": None}]
    seen = []
    for step in (0, 20, 69, 70):
        apply_phase(c, step, groups, [1e-3, 5e-2], [d])
        seen.append((groups[0]["lr"], groups[1]["lr"], d.deployed))
    assert seen == [(1e-3, 0.0, False), (1e-3, 5e-2, False), (1e-3, 5e-2, False), (1e-3, 0.0, True)]
    assert d.tau == pytest.approx(0.1) and d.noise == pytest.approx(0.1)  # annealed with tau
