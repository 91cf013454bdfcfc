"""The reconstruction run's configuration (paper Q1), importable without torch.

``deeperradar-recon`` builds its flags from these fields' defaults, so ``--help`` prints
them without loading torch; ``training.recon_loop`` trains a run of it.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from deeperradar.hwconfig.errors import ConfigError
from deeperradar.hwconfig.profile import DEFAULT_PROFILE

if TYPE_CHECKING:
    from .mimo import MimoConfig


@dataclass(frozen=True)
class ReconTrainConfig:
    """Everything one reconstruction run needs; stored in its checkpoint."""

    profile: str = DEFAULT_PROFILE
    mode: str = "budget"
    n_r: float | None = None  # fixed n_R (heuristic/learned) or initial kappa (budget)
    layout: int = 0
    lam: float = 5e-4
    steps: int = 300
    batch: int = 8
    lr: float = 2e-3
    lr_design: float = 0.05
    tau_start: float = 1.0
    tau_end: float = 0.1
    straight_through: bool = False
    hard_finetune: float = 0.2  # last fraction of steps: design frozen, U-Net on the hard mask
    seed: int = 0
    n_train: int = 128
    n_test: int = 32
    source: str = "synthetic"  # "synthetic" (training.data) or "points"
    data_seed: int = 0
    method: str = "gap"
    floor_db: float = 0.0
    unet_base: int = 8
    unet_depth: int = 2
    threads: int = 1

    def __post_init__(self) -> None:
        if self.steps < 1 or self.batch < 1 or self.n_train < 1 or self.n_test < 1:
            raise ConfigError(f"steps, batch, n_train, n_test must be >= 1: {self}")
        if not 0.0 <= self.hard_finetune < 1.0:
            raise ConfigError(f"hard_finetune must be in [0, 1), got {self.hard_finetune}")
        self.mimo_config()  # validates mode, n_r, layout, lambda

    @classmethod
    def from_dict(cls, raw: Mapping[str, Any]) -> ReconTrainConfig:
        """The configuration a checkpoint or run stored; one stored before the rename names
        n_R ``"n_rx"``."""
        values = dict(raw)
        if "n_rx" in values and "n_r" not in values:
            values["n_r"] = values.pop("n_rx")
        return cls(**values)

    def mimo_config(self) -> MimoConfig:
        from .mimo import MimoConfig  # beside torch code: only when a run is built

        return MimoConfig(
            mode=self.mode,
            n_active=self.n_r,
            layout=self.layout,
            tau=self.tau_start,
            straight_through=self.straight_through,
            lam=self.lam,
        )
