"""What the transmitter experiment runs: its plan, its runs and the configuration of each.

A run is one (stack, Tx design, n_T, Rx design, n_R, seed[, lambdas]). Every run trains on
frames where all 12 Tx transmitted (a soft Tx mask needs them all) and is tested on frames
where only its kept Tx transmitted, decoded as the runtime decodes them (the deploy view);
its test AP on the all-Tx frames through its hard mask (the twin view) is kept beside it, so
the train/deploy gap of Tx selection is measured, not assumed.

The runs with every Tx are the receiver experiment's (same splits, steps, weight decay and
seeds): they are read from its results, not trained again.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, replace
from typing import Any

from ..splits import SplitPlan
from .receiver_plan import RECEIVER, Run, train_config

RECEIVER_RESULTS = "docs/results/receiver"  # where the all-Tx runs come from


@dataclass(frozen=True)
class TxRun:
    """One run; ``tx_mode`` "all" (every Tx), "heuristic", "learned" or "budget"."""

    stack: str
    tx_mode: str
    n_tx: int | None
    rx_mode: str
    n_r: int | None
    seed: int
    lam: float | None = None  # the Rx budget weight (rx_mode budget)
    tx_lam: float | None = None  # the Tx budget weight (tx_mode budget)

    @property
    def name(self) -> str:
        if self.tx_mode == "all":
            return self.receiver_run().name
        nt = "b" if self.n_tx is None else str(self.n_tx)
        nr = "b" if self.n_r is None else str(self.n_r)
        lam = "" if self.lam is None else f"-lam{self.lam:g}"
        tlam = "" if self.tx_lam is None else f"-tlam{self.tx_lam:g}"
        stack = self.stack.replace("+", "")
        return f"{stack}-tx{self.tx_mode}{nt}{tlam}-rx{self.rx_mode}{nr}{lam}-s{self.seed}"

    def receiver_run(self) -> Run:
        """The receiver experiment's run with the same Rx design (every Tx)."""
        return Run(self.stack, self.rx_mode, self.n_r, self.seed, self.lam)

    def to_dict(self) -> dict[str, Any]:
        return {**asdict(self), "name": self.name}


@dataclass(frozen=True)
class TxPlan:
    """Sizes and candidates. Training length, weight decay, width and splits are the receiver
    experiment's validation choices (``RECEIVER_RESULTS/selection.json``)."""

    splits: SplitPlan
    width: int
    tx_points: tuple[int, ...]  # heuristic and learned n_T
    rx_points: tuple[int, ...]  # n_R of the heuristic Tx grid (the full array among them)
    tx_lambdas: tuple[float, ...]  # Tx budget candidates, chosen on validation
    rx_lambda: float  # the Rx budget weight of the joint budget (the receiver's first choice)
    key_seeds: tuple[int, ...]  # R+C
    other_seeds: tuple[int, ...]  # R
    pilot_seed: int = 100
    n_train_eval: int = 300
    metric: str = "apbev"
    # validation as the reused receiver runs were scored (every car counts), so the n_T*
    # read-off compares like with like; test applies DontCare
    val_protocol: str = "miss"
    tol_ap: float = 2.0
    batch_size: int = 8
    n_boot: int = 1000


TRANSMITTER = TxPlan(
    RECEIVER.splits,
    width=RECEIVER.width,
    tx_points=(3, 6),
    rx_points=(5, 16),
    tx_lambdas=(1e-2, 1e-1),
    rx_lambda=1e-2,
    # 3 seeds in the first launch; grown to 5 before any test result was looked at (the
    # receiver experiment's all-Tx runs have seeds 0-4), see docs/results/transmitter/COMMAND.md
    key_seeds=(0, 1, 2, 3, 4),
    other_seeds=(0, 1),
)
PLANS = {
    # Sized for 2 CPU cores shared with other work, about an hour (docs/transmitters.md).
    "transmitter": TRANSMITTER,
    # The plan as first launched (R+C on 3 seeds): its report is kept beside the 5-seed one.
    "transmitter-3seeds": replace(TRANSMITTER, key_seeds=(0, 1, 2)),
    "smoke": replace(
        TRANSMITTER,
        splits=SplitPlan(n_train=16, n_val=8, n_test=8),
        tx_points=(3,),
        rx_points=(5, 16),
        tx_lambdas=(1e-2, 1e-1),
        key_seeds=(0,),
        other_seeds=(),
        n_train_eval=8,
        n_boot=50,
    ),
}


def runs_of(plan: TxPlan, n_rx_full: int, tx_lam: float) -> list[TxRun]:
    """The reported runs, most important first: R+C heuristic Tx grid, learned Tx, the joint
    budget, then R; the all-Tx cells of each come from the receiver experiment."""
    out: list[TxRun] = []
    for seed in plan.key_seeds:
        for n_r in plan.rx_points:
            for n_t in plan.tx_points:
                out.append(TxRun("R+C", "heuristic", n_t, "heuristic", n_r, seed))
        for n_t in plan.tx_points:
            out.append(TxRun("R+C", "learned", n_t, "heuristic", n_rx_full, seed))
        out.append(TxRun("R+C", "budget", None, "budget", None, seed, plan.rx_lambda, tx_lam))
    for seed in plan.other_seeds:
        for n_t in plan.tx_points:
            out.append(TxRun("R", "heuristic", n_t, "heuristic", n_rx_full, seed))
    return out


def reused_runs(plan: TxPlan, n_rx_full: int) -> list[TxRun]:
    """The every-Tx cells, read from the receiver experiment."""
    out = []
    for seed in plan.key_seeds:
        out += [TxRun("R+C", "all", None, "heuristic", n_r, seed) for n_r in plan.rx_points]
    for seed in plan.other_seeds:
        out.append(TxRun("R", "all", None, "heuristic", n_rx_full, seed))
    return out


def tx_train_config(run: TxRun, plan: TxPlan, steps: int, weight_decay: float, every: int) -> Any:
    """The receiver run's TrainConfig with the Tx design added (same splits: shared caches)."""
    from ..mimo import MimoConfig

    base = replace(RECEIVER, splits=plan.splits, width=plan.width, batch_size=plan.batch_size)
    cfg = train_config(run.receiver_run(), base, steps, weight_decay, every)
    if run.tx_mode == "all":
        return cfg
    if run.tx_mode == "budget":
        tx = MimoConfig(mode="budget", lam=float(run.tx_lam or 0.0), kappa_min=1.0)
    else:
        tx = MimoConfig(mode=run.tx_mode, n_active=run.n_tx, layout=run.seed % 3, kappa_min=1.0)
    return replace(cfg, model=replace(cfg.model, mimo_tx=tx))


def plan_profile(plan: TxPlan) -> Any:
    """The radar profile every run of the plan trains on."""
    from deeperradar.hwconfig.profile import load_profile

    run = TxRun("R+C", "all", None, "budget", None, 0)
    return load_profile(tx_train_config(run, plan, 1, 0.0, 1).profile)
