"""The training run's frozen configuration (data, model, optimisation), JSON round-trippable."""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, field, replace
from typing import TYPE_CHECKING, Any

from deeperradar.hwconfig.errors import ConfigError
from deeperradar.hwconfig.profile import DEFAULT_PROFILE

from .choices import CONDITIONS, DATA_CONDITIONS, DATA_SOURCES, DEVICES

if TYPE_CHECKING:  # the model's config lives beside torch code: imported when a run is built
    from .model import ModelConfig

__all__ = [
    "CONDITIONS",
    "DATA_CONDITIONS",
    "DATA_SOURCES",
    "DEVICES",
    "LR_SCHEDULES",
    "DataConfig",
    "TrainConfig",
]

LR_SCHEDULES = ("constant", "cosine")


def _default_model() -> ModelConfig:
    from .model import ModelConfig

    return ModelConfig()


@dataclass(frozen=True)
class DataConfig:
    """Where frames come from and how many: the synthetic simulator or RADIal recordings.

    ``radial_layouts`` draws synthetic scene layouts from the real RADIal labels.
    ``radial_root`` / ``radial_labels`` point at a real RADIal download for ``source="radial"``.
    ``condition`` names the simulated weather, road and light of every split
    (``training.data.conditions``; ``clear`` is the simulator as it was before conditions),
    or ``mixed``: frame i under the i-th named condition in turn (``training.data.mixed``).
    """

    source: str = "synthetic"
    n_train: int = 800
    n_val: int = 0
    n_test: int = 200
    data_seed: int = 0
    radial_layouts: bool = False
    radial_root: str | None = None
    radial_labels: str | None = None
    condition: str = "clear"

    def __post_init__(self) -> None:
        if self.condition not in DATA_CONDITIONS:
            raise ConfigError(
                f"unknown condition {self.condition!r}; known: {', '.join(DATA_CONDITIONS)}"
            )
        if self.source != "synthetic" and self.condition != "clear":
            raise ConfigError(
                f"condition {self.condition!r} needs the simulator: {self.source} recordings "
                "were made in the weather they were made in"
            )
        if self.source not in DATA_SOURCES:
            raise ConfigError(f"data source must be one of {DATA_SOURCES}, got {self.source!r}")
        if self.n_train < 1 or self.n_test < 0 or self.n_val < 0:
            raise ConfigError(
                f"need n_train >= 1 and n_val, n_test >= 0, got {self.n_train}, "
                f"{self.n_val}, {self.n_test}"
            )
        if self.source == "radial" and not (self.radial_root and self.radial_labels):
            raise ConfigError(
                "data source 'radial' needs radial_root (the RADIal download) and "
                "radial_labels (its 3D label CSV)"
            )


@dataclass(frozen=True)
class TrainConfig:
    """One training run. ``lr`` trains the detector, ``lr_mimo`` the design module;
    the temperature of the relaxed top-K falls from ``tau_start`` to ``tau_end``."""

    profile: str = DEFAULT_PROFILE
    model: ModelConfig = field(default_factory=_default_model)
    data: DataConfig = field(default_factory=DataConfig)
    steps: int = 1500
    batch_size: int = 8
    lr: float = 2e-3
    lr_mimo: float = 5e-2
    weight_decay: float = 0.0
    reg_weight: float = 1.0
    tau_start: float = 1.0
    tau_end: float = 0.1
    seed: int = 0
    device: str = "cpu"
    checkpoint_every: int = 250
    log_every: int = 25
    grad_clip: float = 10.0
    # the recipe (training.recipe): learning-rate warm-up and schedule, validation and the
    # design module's phases
    lr_warmup: int = 0
    lr_schedule: str = "constant"
    lr_final: float = 0.05
    val_every: int = 0
    keep_best: bool = False
    mimo_warmup: int = 0
    hard_steps: int = 0

    def __post_init__(self) -> None:
        if self.device not in DEVICES:
            raise ConfigError(f"device must be one of {DEVICES}, got {self.device!r}")
        if self.steps < 1 or self.batch_size < 1:
            raise ConfigError(
                f"steps and batch_size must be >= 1, got {self.steps}, {self.batch_size}"
            )
        for name in ("lr", "lr_mimo", "tau_start", "tau_end", "grad_clip"):
            v = getattr(self, name)
            if not (v > 0 and math.isfinite(v)):
                raise ConfigError(f"TrainConfig.{name} must be a positive number, got {v}")
        if self.checkpoint_every < 1 or self.log_every < 1:
            raise ConfigError("checkpoint_every and log_every must be >= 1")
        if self.lr_schedule not in LR_SCHEDULES:
            raise ConfigError(
                f"lr_schedule must be one of {LR_SCHEDULES}, got {self.lr_schedule!r}"
            )
        if not 0.0 <= self.lr_final <= 1.0:
            raise ConfigError(f"lr_final must lie in [0, 1], got {self.lr_final}")
        for name in ("lr_warmup", "val_every", "mimo_warmup", "hard_steps"):
            if getattr(self, name) < 0:
                raise ConfigError(f"TrainConfig.{name} must be >= 0, got {getattr(self, name)}")
        if self.mimo_warmup + self.hard_steps >= self.steps and (
            self.mimo_warmup or self.hard_steps
        ):
            raise ConfigError(
                f"mimo_warmup {self.mimo_warmup} + hard_steps {self.hard_steps} leave no step of "
                f"the {self.steps} for the design to learn in"
            )
        if self.val_every and self.data.n_val < 1:
            raise ConfigError("val_every needs validation frames (data.n_val >= 1)")
        if self.keep_best and not self.val_every:
            raise ConfigError("keep_best needs val_every > 0 (validation picks the best step)")
        if self.batch_size > self.data.n_train:
            raise ConfigError(
                f"batch_size {self.batch_size} exceeds the {self.data.n_train} training frames"
            )

    @property
    def stack(self) -> str:
        return self.model.detector.stack

    def with_(self, **changes: Any) -> TrainConfig:
        return replace(self, **changes)

    def to_json(self) -> str:
        """The config as JSON; a clear condition and an absent velocity head are left out, so
        a run's JSON (and the resume check on it) is the one it had before they existed."""
        raw = asdict(self)
        if raw["data"]["condition"] == "clear":
            del raw["data"]["condition"]
        if not raw["model"]["detector"]["velocity"]:  # as before the velocity head, likewise
            del raw["model"]["detector"]["velocity"]
        return json.dumps(raw, sort_keys=True)

    @classmethod
    def from_json(cls, text: str) -> TrainConfig:
        from .model import ModelConfig

        try:
            raw = json.loads(text)
            model = ModelConfig.from_dict(raw.pop("model"))
            data = DataConfig(**raw.pop("data"))
            return cls(model=model, data=data, **raw)
        except (json.JSONDecodeError, KeyError, TypeError, AttributeError) as err:
            raise ConfigError(f"not a training config: {err}") from err
