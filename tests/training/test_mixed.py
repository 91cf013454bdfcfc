"""A mixed split: frame i is the i-th named condition's frame i, cached under its own key."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from deeperradar.hwconfig.errors import ConfigError
from deeperradar.hwconfig.profile import load_profile
from deeperradar.training import choices, cli_train
from deeperradar.training.config import DataConfig, TrainConfig
from deeperradar.training.data import SceneConfig, SyntheticDataset
from deeperradar.training.data.conditions import CONDITION_NAMES, condition
from deeperradar.training.data.mixed import MIX, MIXED_NAME, MixedConditions
from deeperradar.training.eval.rescore import DumpDataset, regenerate_labels
from deeperradar.training.selection import dataset_for, frames_for


def _sim(cond: str, size: int) -> SyntheticDataset:
    scene = SceneConfig(condition=condition(cond))
    return SyntheticDataset("mini", "test", seed=0, size=size, config=scene)


def test_frame_i_is_the_frame_of_the_i_th_condition() -> None:
    mix = MixedConditions(lambda c: SyntheticDataset("mini", "test", seed=0, size=6,
                                                     config=SceneConfig(condition=c)))  # fmt: skip
    assert MIX == CONDITION_NAMES and MIXED_NAME in choices.DATA_CONDITIONS
    assert [mix.condition_of(i) for i in range(6)] == [*CONDITION_NAMES, "clear"]
    assert mix.condition_of(-1) == "clear"  # the last frame, index 5
    for i in (1, 3):  # fog, night: the same scene as clear, another picture
        want = _sim(MIX[i], 6)[i]
        got, clear = mix[i], _sim("clear", 6)[i]
        assert np.array_equal(got.image, want.image) and np.array_equal(got.adc, want.adc)
        assert np.array_equal(got.boxes, clear.boxes)
        assert not np.array_equal(got.image, clear.image)
        boxes, _ = mix.labels(i)
        assert np.array_equal(boxes, want.boxes)


def test_a_mixed_config_is_checked_parsed_and_cached_under_its_own_key(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="unknown condition 'windy'"):
        DataConfig(condition="windy")
    parser = cli_train.build_parser()
    cfg = cli_train.config_from_args(parser.parse_args(["--out", "o", "--condition", "mixed"]))
    assert cfg.data.condition == "mixed"
    profile = load_profile("mini")
    data = DataConfig(n_train=2, n_val=1, n_test=2, condition="mixed")
    mixed = TrainConfig(data=data, batch_size=1)
    assert isinstance(dataset_for(mixed, profile, "test"), MixedConditions)
    fs = frames_for(mixed, profile, "test", tmp_path)
    clear = frames_for(TrainConfig(data=DataConfig(n_train=2, n_val=1, n_test=2), batch_size=1),
                       profile, "test", tmp_path)  # fmt: skip
    assert fs.meta["key"] != clear.meta["key"]
    assert fs.meta["condition"].startswith("mixed: Condition(name='clear'")
    assert np.array_equal(fs.rd[0], clear.rd[0])  # frame 0 of a mix is clear
    assert not np.array_equal(fs.image[1], clear.image[1])  # frame 1 is fog


def test_a_dump_of_mixed_frames_regenerates_their_labels() -> None:
    spec = DumpDataset(profile="mini", split="test", seed=0, condition="mixed")
    assert spec.to_json()["condition"] == "mixed"
    ((boxes, _),) = regenerate_labels(spec, [3])
    assert np.array_equal(boxes, _sim("night", 4)[3].boxes)
