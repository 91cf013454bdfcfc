"""What the receiver experiment runs: its plans, its runs and the configuration of each.

A run is one (stack, design mode, n_R, seed[, lambda]) trained for the steps and weight decay
that validation chose (``receiver.py``). Heuristic layouts are the uniform ones of the pool
(index ``seed % 3``); the full array is the heuristic layout of every receiver.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

from deeperradar.hwconfig.errors import ConfigError

from ..splits import SplitPlan

PAPER_LAMBDA = 5e-4
VAL_PROTOCOLS = ("dontcare", "miss")


@dataclass(frozen=True)
class Run:
    stack: str
    mode: str  # heuristic | learned | budget | none (no radar)
    n_r: int | None
    seed: int
    lam: float | None = None  # the budget weight (budget mode only)

    @property
    def name(self) -> str:
        n = "b" if self.n_r is None else str(self.n_r)
        lam = "" if self.lam is None else f"-lam{self.lam:g}"
        return f"{self.stack.replace('+', '')}-{self.mode}-{n}{lam}-s{self.seed}"

    def to_dict(self) -> dict[str, Any]:
        return {**asdict(self), "name": self.name}


@dataclass(frozen=True)
class Plan:
    """The experiment's sizes and the candidates validation chooses among.

    ``max_steps`` caps training (what the cores allow); the pilot scores validation every
    ``step_every`` steps for each of ``weight_decays``. ``metric`` is the AP every choice and
    comparison is made on; ``tol_ap`` is the validation tolerance of "no loss" (steps, lambda
    and n_R* read-offs) and the equivalence margin on test. ``val_protocol`` is how the
    validation and training-frame APs treat cars no sensor could observe: ``"dontcare"`` as
    on test (the frames' ignore flags), or ``"miss"`` (every car counts), what the committed
    ``receiver`` sweep ran.
    """

    splits: SplitPlan
    width: int
    max_steps: int
    step_every: int
    weight_decays: tuple[float, ...]
    lambdas: tuple[float, ...]
    key_seeds: tuple[int, ...]  # R+C at n_R 3, 5 and the full array
    budget_seeds: tuple[int, ...]  # the R+C learned budgets
    other_seeds: tuple[int, ...]  # R, and n_R 7
    stack_seeds: tuple[int, ...]  # the other stacks at their budget
    n_r_points: tuple[int, ...] = (3, 5, 7)
    pilot_seed: int = 100  # never a reported seed
    n_train_eval: int = 300  # training frames scored for the train AP
    metric: str = "apbev"  # BEV AP@0.5: what range and azimuth decide (see docs/experiments.md)
    tol_ap: float = 2.0
    batch_size: int = 8
    n_boot: int = 1000
    val_protocol: str = "dontcare"

    def __post_init__(self) -> None:
        if self.val_protocol not in VAL_PROTOCOLS:
            raise ConfigError(
                f"val_protocol must be one of {VAL_PROTOCOLS}, got {self.val_protocol!r}"
            )


RECEIVER = Plan(
    SplitPlan(n_train=1200, n_val=400, n_test=600),
    width=8,
    max_steps=400,
    step_every=80,
    weight_decays=(0.0, 1e-4),
    lambdas=(1e-2, 3e-2, 1e-1),
    key_seeds=(0, 1, 2, 3, 4),
    budget_seeds=(0, 1, 2, 3, 4),
    other_seeds=(0, 1, 2),
    stack_seeds=(0,),
    val_protocol="miss",  # what the committed sweep ran (docs/results/receiver)
)
PLANS = {
    # Sized for 2 CPU cores shared with other work, about an hour (docs/experiments.md).
    "receiver": RECEIVER,
    # The key comparison (R+C, learned vs heuristic n_R 3, and the full array) at the demo's
    # detector size and the training length its validation sweep chose (width 16, up to 1000
    # steps; docs/results/demo_defaults): does the answer hold for a better-trained detector?
    # 3 seeds, about 40 minutes on 2 cores. Validation with DontCare, as on test.
    "receiver-long": replace(
        RECEIVER,
        width=16,
        max_steps=1000,
        step_every=250,
        weight_decays=(1e-4,),
        lambdas=(5e-2,),
        key_seeds=(0, 1, 2),
        budget_seeds=(),
        other_seeds=(),
        stack_seeds=(),
        n_r_points=(3,),
        val_protocol="dontcare",
    ),
    # The same with fewer seeds: a rehearsal of the whole pipeline.
    "rehearsal": replace(
        RECEIVER, key_seeds=(0, 1), budget_seeds=(0,), other_seeds=(0,), stack_seeds=()
    ),
    "smoke": Plan(
        SplitPlan(n_train=16, n_val=8, n_test=8),
        width=8,
        max_steps=4,
        step_every=2,
        weight_decays=(0.0, 1e-4),
        lambdas=(1e-2, 1e-1),
        key_seeds=(0, 1),
        budget_seeds=(0,),
        other_seeds=(0,),
        stack_seeds=(0,),
        n_r_points=(3,),
        n_train_eval=8,
        n_boot=50,
    ),
}


def key_runs(plan: Plan, n_full: int) -> list[Run]:
    """Priority (a): R+C learned vs heuristic at the two smallest n_R, and the full array."""
    runs = []
    for seed in plan.key_seeds:
        for n in plan.n_r_points[:2]:
            runs += [Run("R+C", "heuristic", n, seed), Run("R+C", "learned", n, seed)]
        runs.append(Run("R+C", "heuristic", n_full, seed))
    return runs


def budget_runs(plan: Plan, lambdas: tuple[float, ...]) -> list[Run]:
    """Priority (b): the R+C learned budget at the validation-chosen weights."""
    return [Run("R+C", "budget", None, s, lam) for s in plan.budget_seeds for lam in lambdas]


def other_runs(plan: Plan, n_full: int, lam: float) -> list[Run]:
    """Priorities (c) and (d): R at the same points, R+C at the remaining n_R, and every
    stack at its budget (``lam``, the first chosen weight)."""
    runs = []
    for seed in plan.other_seeds:
        for n in plan.n_r_points[:2]:
            runs += [Run("R", "heuristic", n, seed), Run("R", "learned", n, seed)]
        runs.append(Run("R", "heuristic", n_full, seed))
    for seed in plan.other_seeds:
        for n in plan.n_r_points[2:]:
            for stack in ("R+C", "R"):
                runs += [Run(stack, "heuristic", n, seed), Run(stack, "learned", n, seed)]
    for seed in plan.stack_seeds:
        runs += [Run(s, "budget", None, seed, lam) for s in ("R", "R+L", "R+C+L")]
        runs += [Run(s, "none", None, seed) for s in ("C", "L")]
    return runs


def plan_record(plan: Any) -> dict[str, Any]:
    """A receiver or transmitter plan as its selection records it: every field, the splits'
    condition only where it is not clear (the record of the plans made before conditions)."""
    rec = asdict(plan)
    if rec["splits"].get("condition") == "clear":
        del rec["splits"]["condition"]
    return rec


def add_condition_flag(ap: Any) -> None:
    """The experiments' ``--condition``: every split simulated under it (default clear)."""
    from ..choices import DATA_CONDITIONS

    ap.add_argument(
        "--condition",
        default="clear",
        choices=DATA_CONDITIONS,
        help="simulate every split under it (default clear)",
    )


def under_condition(plan: Any, condition: str) -> Any:
    """``plan`` (a receiver or transmitter plan) with every split simulated under
    ``condition`` (``training.data.conditions``)."""
    return replace(plan, splits=replace(plan.splits, condition=condition))


def condition_path(path: str, condition: str) -> Path:
    """An experiment's default folder for a condition: ``path`` in clear, ``path_<condition>``
    otherwise (the clear results keep their place)."""
    return Path(path if condition == "clear" else f"{path}_{condition}")


def train_config(run: Run, plan: Plan, steps: int, weight_decay: float, every: int) -> Any:
    """The TrainConfig of a run (every split's size is in it, so all runs share the caches)."""
    from ..config import DataConfig, TrainConfig
    from ..detector import DetectorConfig
    from ..mimo import MimoConfig
    from ..model import ModelConfig

    if run.mode in ("heuristic", "learned"):
        mimo = MimoConfig(mode=run.mode, n_active=run.n_r, layout=run.seed % 3)
    else:
        mimo = MimoConfig(mode="budget", lam=PAPER_LAMBDA if run.lam is None else run.lam)
    s = plan.splits
    model = ModelConfig(detector=DetectorConfig(stack=run.stack, width=plan.width), mimo=mimo)
    data = DataConfig(
        n_train=s.n_train,
        n_val=s.n_val,
        n_test=s.n_test,
        data_seed=s.data_seed,
        condition=s.condition,
    )
    return TrainConfig(
        model=model,
        data=data,
        steps=steps,
        seed=run.seed,
        batch_size=plan.batch_size,
        weight_decay=weight_decay,
        checkpoint_every=every,
        log_every=max(1, min(50, steps)),
    )


def plan_profile(plan: Plan) -> Any:
    """The radar profile every run of the plan trains on."""
    from deeperradar.hwconfig.profile import load_profile

    return load_profile(train_config(Run("R+C", "budget", None, 0), plan, 1, 0.0, 1).profile)
