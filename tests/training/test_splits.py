"""The splits: disjoint seed spaces and frames, the seal on the test split, the access log."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest

from deeperradar.hwconfig.errors import ConfigError, DataError
from deeperradar.hwconfig.profile import load_profile
from deeperradar.training import splits
from deeperradar.training.config import DataConfig, TrainConfig


@pytest.fixture(autouse=True)
def sealed() -> Iterator[None]:
    splits.seal_test()
    splits.set_access_log(None)
    yield
    splits.seal_test()
    splits.set_access_log(None)


def tiny() -> TrainConfig:
    return TrainConfig(data=DataConfig(n_train=3, n_val=2, n_test=2), batch_size=1)


def test_a_split_plan_needs_every_split_and_names_distinct_seed_spaces() -> None:
    with pytest.raises(ConfigError, match="every split"):
        splits.SplitPlan(n_train=10, n_val=0, n_test=5)
    plan = splits.SplitPlan(10, 5, 5, data_seed=3)
    spaces = {tuple(plan.seed_space(s)) for s in splits.SPLITS}
    assert spaces == {(3, 0), (3, 1), (3, 2)}


def test_the_test_split_is_sealed_until_the_final_evaluation(tmp_path: Path) -> None:
    profile = load_profile("mini")
    for purpose in ("train", "select", "report", "final"):
        with pytest.raises(ConfigError, match="sealed"):
            splits.load_split(tiny(), profile, "test", purpose, tmp_path)
    splits.unseal_test()
    with pytest.raises(ConfigError, match="sealed"):
        splits.load_split(tiny(), profile, "test", "select", tmp_path)  # never for a choice
    with pytest.raises(ConfigError, match="final"):
        splits.load_split(tiny(), profile, "val", "final", tmp_path)
    assert len(splits.load_split(tiny(), profile, "test", "final", tmp_path)) == 2


def test_reads_are_logged_in_order(tmp_path: Path) -> None:
    log = tmp_path / "access.jsonl"
    splits.set_access_log(log)
    profile = load_profile("mini")
    splits.load_split(tiny(), profile, "val", "select", tmp_path, run="a")
    splits.unseal_test()
    splits.load_split(tiny(), profile, "test", "final", tmp_path, run="b")
    events = [(e["event"], e.get("split"), e.get("run")) for e in splits.read_access_log(log)]
    assert events == [("read", "val", "a"), ("unseal-test", None, None), ("read", "test", "b")]


def test_the_manifest_finds_a_frame_shared_by_two_splits(tmp_path: Path) -> None:
    profile = load_profile("mini")
    cfg = tiny()
    train = splits.load_split(cfg, profile, "train", "train", tmp_path)
    val = splits.load_split(cfg, profile, "val", "select", tmp_path)
    plan = splits.SplitPlan(3, 2, 2)
    m = splits.split_manifest(plan, {"train": train, "val": val})
    assert m["disjoint"] and m["train"]["n_frames"] == 3 and m["val"]["seed_space"] == [0, 1]
    with pytest.raises(DataError, match="also appears"):
        splits.split_manifest(plan, {"train": train, "val": train})


def test_a_split_plan_names_its_condition_and_its_manifest_shows_any_but_clear() -> None:
    with pytest.raises(ConfigError, match="unknown condition 'snow'"):
        splits.SplitPlan(3, 2, 2, condition="snow")
    assert splits.SplitPlan(3, 2, 2).condition == "clear"
    assert "condition" not in splits.split_manifest(splits.SplitPlan(3, 2, 2), {})
    fog = splits.split_manifest(splits.SplitPlan(3, 2, 2, condition="fog"), {})
    assert fog["condition"] == "fog"
