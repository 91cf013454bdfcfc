"""How the receiver experiment treats unobservable cars off the test split: the validation
protocol is a field of its plan (the committed sweep's "miss", DontCare for new plans), the
validation frames carry their ignore flags through the frame cache, and the test flags come
from that cache, not from a second simulation."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from deeperradar.hwconfig.errors import ConfigError
from deeperradar.hwconfig.profile import load_profile
from deeperradar.training.experiments import receiver
from deeperradar.training.experiments.receiver_plan import PLANS, Plan, Run, train_config
from deeperradar.training.model import DeeperRadarModel
from deeperradar.training.selection import dataset_for, frames_for
from deeperradar.training.splits import SplitPlan

MINI = load_profile("mini")
PLAN = Plan(
    SplitPlan(n_train=8, n_val=12, n_test=4),
    width=8,
    max_steps=2,
    step_every=1,
    weight_decays=(0.0,),
    lambdas=(1e-2,),
    key_seeds=(0,),
    budget_seeds=(),
    other_seeds=(),
    stack_seeds=(),
    n_r_points=(3,),
    n_train_eval=4,
)


def test_the_committed_plan_keeps_the_protocol_it_ran_and_new_plans_count_dontcare() -> None:
    assert PLANS["receiver"].val_protocol == "miss"  # docs/results/receiver was scored so
    assert PLANS["rehearsal"].val_protocol == "miss"  # a rehearsal of that sweep
    assert PLAN.val_protocol == "dontcare" and PLANS["smoke"].val_protocol == "dontcare"
    with pytest.raises(ConfigError, match="val_protocol must be one of"):
        replace(PLAN, val_protocol="ignore")


@pytest.fixture(scope="module")
def val_frames(tmp_path_factory: pytest.TempPathFactory) -> tuple[Any, Any, Path]:
    cache = tmp_path_factory.mktemp("cache")
    cfg = train_config(Run("R+C", "budget", None, 0), PLAN, 1, 0.0, 1)
    frames_for(cfg, MINI, "val", cache)  # builds the cache
    return cfg, frames_for(cfg, MINI, "val", cache), cache  # and reads it back


def test_validation_frames_carry_their_ignore_flags_through_the_cache(
    val_frames: tuple[Any, Any, Path],
) -> None:
    cfg, val, cache = val_frames
    assert len(list(cache.glob("frames-*/meta.json"))) == 1  # the second call read the cache
    assert val.meta["ignore_flags"] is True
    ds = dataset_for(cfg, MINI, "val")
    simulated = [np.asarray(ds[i].ignore, bool).tolist() for i in range(len(ds))]
    assert [f.tolist() for f in val.ignore] == simulated
    assert sum(sum(f) for f in simulated) > 0  # some cars of these frames are unobservable


def test_validation_ap_follows_the_plan_protocol(val_frames: tuple[Any, Any, Path]) -> None:
    _, val, _ = val_frames
    flagged = int(sum(f.sum() for f in val.ignore))
    n_boxes = int(sum(len(b) for b in val.boxes))
    cfg = train_config(Run("R+C", "heuristic", 3, 0), PLAN, 1, 0.0, 1)
    model = DeeperRadarModel(MINI, cfg.model)
    dontcare = receiver._score(model, val, "dontcare")
    miss = receiver._score(model, val, "miss")
    assert flagged > 0
    assert dontcare["n_ignored"] == flagged and dontcare["n_gt"] == n_boxes - flagged
    assert miss["n_ignored"] == 0 and miss["n_gt"] == n_boxes
    # the training-frame subset keeps each frame's flags with its boxes
    sub = receiver._subset(val, 5)
    assert [f.tolist() for f in sub.ignore] == [f.tolist() for f in val.ignore[:5]]
    assert receiver._score(model, sub, "dontcare")["n_frames"] == 5


def test_test_protocol_reads_the_caches_flags(val_frames: tuple[Any, Any, Path]) -> None:
    _, frames, _ = val_frames
    assert receiver.test_protocol(frames) == "dontcare"
    assert receiver.test_protocol(replace(frames, meta={"ignore_flags": False})) == "miss"
