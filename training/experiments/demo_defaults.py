"""Which training the demo ships: its defaults chosen on validation, never on its test frames.

``deeperradar-demo --train`` (and the shipped model) trains R+C on ``mini`` with a learned
receiver budget. Its steps, training frames and budget weight are chosen here, among a grid
declared before any run (``GRIDS``), by a rule declared with it (``RULE``): every candidate
is trained exactly as the demo would train it (``candidate_config``; a test checks that the
demo's defaults are the chosen candidate's configuration) and scored on the validation split
(``training.splits``: its own seed space, so no frame is one of the demo's test frames),
with unobservable cars DontCare as on test. The demo's test split is read only after the
choice is written down, and then only to hash its frames (``splits.json``: the three splits
are disjoint). Resumable: a finished candidate is read back, a killed one resumes from its
checkpoint.

    OMP_NUM_THREADS=1 python -m deeperradar.training.experiments.demo_defaults

writes ``docs/results/demo_defaults/``: results.json (every candidate, the rule, the choice,
provenance), table.md, access.jsonl (every split read, in order), splits.json and per
candidate ``candidates/NAME/val.jsonl.gz``, the validation predictions its AP is the AP of.
"""

from __future__ import annotations

import json
import logging
import sys
import time
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

from deeperradar.hwconfig.cli_common import module_parser
from deeperradar.hwconfig.errors import DeeperRadarError
from deeperradar.hwconfig.profile import DEFAULT_PROFILE

from .. import splits
from .records import read_json, write_json

log = logging.getLogger(__name__)

# What the demo does not vary (demo.cli.TRAIN_DEFAULTS holds the same; a test checks).
FIXED: dict[str, Any] = {
    "profile": DEFAULT_PROFILE,
    "n_test": 60,
    "batch_size": 8,
    "width": 16,
    "seed": 0,
}


@dataclass(frozen=True)
class Candidate:
    """One demo training: steps, simulated training frames and the budget weight."""

    steps: int
    n_train: int
    lam: float

    @property
    def name(self) -> str:
        return f"steps{self.steps}-n{self.n_train}-lam{self.lam:g}"

    @property
    def cost(self) -> tuple[int, int]:
        """What the demo's user waits for: training steps, then frames to simulate."""
        return (self.steps, self.n_train)


@dataclass(frozen=True)
class Grid:
    """The candidates, the validation split's size and the tolerance of the rule."""

    candidates: tuple[Candidate, ...]
    n_val: int
    tol_ap: float = 2.0  # as the receiver experiment's "no loss" on validation
    metric: str = "apbev"  # BEV AP@0.5, the receiver experiment's metric
    n_boot: int = 500


def _grid(
    steps: tuple[int, ...], n_train: tuple[int, ...], lams: tuple[float, ...]
) -> tuple[Candidate, ...]:
    return tuple(Candidate(s, n, lam) for s in steps for n in n_train for lam in lams)


GRIDS = {
    # Sized for one core of two shared ones: 6000 steps at ~0.23 s, about 25-35 minutes.
    "demo": Grid(_grid((500, 1000), (320, 640), (0.02, 0.05)), n_val=200),
    "smoke": Grid(_grid((2, 4), (8,), (0.02,)), n_val=6, n_boot=20),
}
VAL_KEYS = ("apbev", "apbev_0_50", "apbev_50_100", "ap3d", "n_ignored")
RULE = (
    "the highest validation {metric} wins; every candidate within {tol:g} AP of it ties, and a "
    "tie goes to the cheapest (fewest steps, then fewest training frames), then to the higher "
    "validation AP"
)


def candidate_config(c: Candidate) -> Any:
    """The TrainConfig ``deeperradar-demo --train`` runs for candidate ``c`` (its cli)."""
    from ..config import DataConfig, TrainConfig
    from ..data.camera import CameraConfig
    from ..detector import DetectorConfig
    from ..mimo import MimoConfig
    from ..model import ModelConfig

    camera = CameraConfig()
    model = ModelConfig(
        detector=DetectorConfig(
            stack="R+C", width=FIXED["width"], image_size=(camera.height, camera.width)
        ),
        mimo=MimoConfig(mode="budget", lam=c.lam),
        camera=camera,
    )
    return TrainConfig(
        profile=FIXED["profile"],
        model=model,
        data=DataConfig(n_train=c.n_train, n_test=FIXED["n_test"]),
        steps=c.steps,
        batch_size=FIXED["batch_size"],
        seed=FIXED["seed"],
        checkpoint_every=max(1, c.steps // 4),
    )


def split_config(grid: Grid) -> Any:
    """One configuration whose splits every candidate shares: validation ``n_val`` frames,
    training the largest ``n_train`` (frame i of a split is the same frame at any size)."""
    big = max(grid.candidates, key=lambda c: c.n_train)
    cfg = candidate_config(big)
    return replace(cfg, data=replace(cfg.data, n_val=grid.n_val))


class Dirs:
    def __init__(self, out: Path, work: Path, cache: Path) -> None:
        self.out, self.work, self.cache = out, work, cache
        self.access_log = out / "access.jsonl"

    def record(self, c: Candidate) -> Path:
        return self.out / "candidates" / c.name / "run.json"

    def dump(self, c: Candidate) -> Path:
        return self.out / "candidates" / c.name / "val.jsonl.gz"


def run_candidate(c: Candidate, grid: Grid, dirs: Dirs) -> dict[str, Any]:
    """Train one candidate as the demo would (or read it back) and score it on validation."""
    from ..checkpoint import load_checkpoint
    from ..eval.bootstrap import bootstrap_ap
    from ..loop import train
    from ..predict import predict
    from ..provenance import provenance
    from ..train_step import mimo_summary
    from .dumps import score_frames, write_dump

    done = read_json(dirs.record(c))
    if done is not None:
        return dict(done)
    from deeperradar.hwconfig.profile import load_profile

    cfg = candidate_config(c)
    profile = load_profile(cfg.profile)
    splits.record_event("read", split="train", purpose="train", run=c.name)
    t0 = time.perf_counter()
    result = train(cfg, dirs.work / c.name, dirs.cache, resume=True, evaluate_at_end=False)
    took = time.perf_counter() - t0
    model = load_checkpoint(result.checkpoint).model
    val = splits.load_split(split_config(grid), profile, "val", "select", dirs.cache, run=c.name)
    frames, metrics = score_frames(predict(model, val), val.boxes, val.ignore)
    dirs.dump(c).parent.mkdir(parents=True, exist_ok=True)
    write_dump(dirs.dump(c), frames)
    boot = bootstrap_ap(
        [f.pred for f in frames], [f.gt for f in frames], n_resamples=grid.n_boot,
        ignore=list(val.ignore),
    )  # fmt: skip
    rec = {
        "candidate": {**asdict(c), "name": c.name},
        "config": json.loads(cfg.to_json()),
        "mimo": mimo_summary(model),
        "val": metrics,
        "val_protocol": "dontcare",
        "val_bootstrap": {k: boot[k] for k in (grid.metric, "ap3d")},
        "train_wall_s": took,  # this call's training (0 when read back from a checkpoint)
        "train_metrics": result.metrics,
        "provenance": provenance(),
    }
    write_json(dirs.record(c), rec)
    return rec


def choose(records: list[dict[str, Any]], tol: float, metric: str) -> dict[str, Any]:
    """The candidate ``RULE`` picks among the scored ``records``."""
    best = max(r["val"][metric] for r in records)
    ties = [r for r in records if r["val"][metric] >= best - tol]

    def key(r: dict[str, Any]) -> tuple[int, int, float]:
        c = r["candidate"]
        return (c["steps"], c["n_train"], -r["val"][metric])

    pick = min(ties, key=key)
    return {
        "candidate": pick["candidate"],
        "val": pick["val"][metric],
        "best_val": best,
        "ties": sorted(r["candidate"]["name"] for r in ties),
        "rule": RULE.format(metric=metric, tol=tol),
    }


def _manifest(grid: Grid, dirs: Dirs) -> dict[str, Any]:
    """The splits' manifest: read after the choice is written (it hashes the test frames)."""
    from deeperradar.hwconfig.profile import load_profile

    from ..provenance import provenance

    splits.unseal_test()
    cfg = split_config(grid)
    # each split from a cache that exists: training from the largest candidate's own
    own = candidate_config(max(grid.candidates, key=lambda c: c.n_train))
    profile = load_profile(cfg.profile)
    frames = {
        s: splits.load_split(
            own if s == "train" else cfg, profile, s, "final" if s == "test" else "report",
            dirs.cache, run="manifest",
        )
        for s in splits.SPLITS
    }  # fmt: skip
    plan = splits.SplitPlan(cfg.data.n_train, cfg.data.n_val, cfg.data.n_test, cfg.data.data_seed)
    return {**splits.split_manifest(plan, frames), "provenance": provenance()}


def table(grid: Grid, records: list[dict[str, Any]], choice: dict[str, Any]) -> str:
    """The markdown table of every candidate's validation AP."""
    m = grid.metric
    lines = [
        f"# The demo's training, chosen on validation ({grid.n_val} frames, DontCare)",
        "",
        f"Rule (declared before the runs): {choice['rule']}.",
        "",
        f"| candidate | steps | n_train | lambda | n_R | val {m} [95 % frames] | val ap3d | "
        "train s |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in records:
        c, b = r["candidate"], r["val_bootstrap"][m]
        ci = "-" if b["ci95"] is None else f"[{b['ci95'][0]:.1f}, {b['ci95'][1]:.1f}]"
        mark = " **chosen**" if c["name"] == choice["candidate"]["name"] else ""
        lines.append(
            f"| {c['name']}{mark} | {c['steps']} | {c['n_train']} | {c['lam']:g} | "
            f"{r['mimo']['n_r']} | {r['val'][m]:.1f} {ci} | {r['val']['ap3d']:.1f} | "
            f"{r['train_wall_s']:.0f} |"
        )
    lines += ["", f"Within {grid.tol_ap:g} AP of the best: {', '.join(choice['ties'])}.", ""]
    return "\n".join(lines)


def run(grid_name: str, dirs: Dirs) -> dict[str, Any]:
    """Every candidate (resumable), the choice, then the splits' manifest; the results."""
    import torch

    from ..provenance import provenance

    grid = GRIDS[grid_name]
    torch.set_num_threads(1)
    dirs.out.mkdir(parents=True, exist_ok=True)
    splits.set_access_log(dirs.access_log)
    records = [run_candidate(c, grid, dirs) for c in grid.candidates]
    choice = choose(records, grid.tol_ap, grid.metric)
    results: dict[str, Any] = {
        "grid": grid_name,
        "plan": asdict(grid),
        "fixed": FIXED,
        "choice": choice,
        "candidates": [
            {
                **{k: r[k] for k in ("candidate", "mimo", "val_protocol", "val_bootstrap")},
                "val": {k: r["val"].get(k) for k in VAL_KEYS},
                "dump": f"candidates/{r['candidate']['name']}/val.jsonl.gz",
            }
            for r in records
        ],
        "provenance": provenance(),
    }
    write_json(dirs.out / "results.json", results)
    splits.record_event("chose", what="demo defaults")
    if read_json(dirs.out / "splits.json") is None:
        write_json(dirs.out / "splits.json", _manifest(grid, dirs))
    (dirs.out / "table.md").write_text(table(grid, records, choice))
    return results


def main(argv: list[str] | None = None) -> int:
    ap = module_parser(
        "deeperradar.training.experiments.demo_defaults",
        "the demo's training defaults, chosen on validation",
    )
    ap.add_argument("--grid", default="demo", choices=sorted(GRIDS))
    ap.add_argument("--out", type=Path, default=Path("docs/results/demo_defaults"))
    ap.add_argument("--work", type=Path, default=Path("runs/demo_defaults"), help="checkpoints")
    ap.add_argument("--cache-dir", type=Path, default=Path("runs/demo_defaults/cache"))
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s: %(message)s")
    try:
        res = run(args.grid, Dirs(args.out, args.work, args.cache_dir))
    except (DeeperRadarError, OSError, ValueError) as err:
        log.error("demo_defaults: error: %s", err)
        return 2
    log.info("chosen: %s (%s)", res["choice"]["candidate"]["name"], res["choice"]["rule"])
    return 0


if __name__ == "__main__":
    sys.exit(main())
