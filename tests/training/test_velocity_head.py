"""The velocity head: its targets decode back to the velocity, it is off by default (old
checkpoints and configs unchanged), and its frame cache keeps the velocity labels."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from deeperradar.hwconfig import load_profile
from deeperradar.hwconfig.errors import DataError
from deeperradar.training.config import TrainConfig
from deeperradar.training.data import SyntheticDataset
from deeperradar.training.detector import DetectorConfig, FusionDetector
from deeperradar.training.detector.decode import VELOCITY_BOX_COLUMNS, decode_boxes
from deeperradar.training.detector.grid import PolarGrid
from deeperradar.training.detector.targets import encode_targets, encode_velocity_targets
from deeperradar.training.frames import build_frames, load_frames
from deeperradar.training.model import DeeperRadarModel, ModelConfig

MINI = load_profile("mini")
GRID = PolarGrid.for_profile(MINI, 2)


def _decode(heat: np.ndarray, reg: np.ndarray, top_k: int) -> np.ndarray:
    return decode_boxes(
        torch.from_numpy(heat)[None, None],
        torch.from_numpy(reg)[None],
        torch.tensor(GRID.sin_centres, dtype=torch.float32),
        torch.tensor(GRID.range_centres, dtype=torch.float32),
        GRID.sin_step,
        GRID.range_step,
        top_k,
    )[0].numpy()


def test_velocity_targets_decode_back_to_the_velocity() -> None:
    boxes = np.array(
        [[30.0, 6.0, -0.3, 1.8, 4.5, 1.5, 0.4], [60.0, -12.0, -0.2, 1.9, 4.8, 1.6, -2.9]]
    )
    velocity = np.array([[9.0, 3.5], [-7.0, 1.0]])
    heat, reg, mask = encode_targets(boxes, GRID)
    vreg = encode_velocity_targets(boxes, velocity, GRID)
    assert vreg.shape == (2, *GRID.shape) and np.all(vreg[:, mask == 0] == 0.0)
    logits = np.where(heat == 1.0, 10.0, -10.0).astype(np.float32)
    out = _decode(logits, np.concatenate([reg, vreg]), top_k=2)  # (2, 10)
    assert out.shape == (2, len(VELOCITY_BOX_COLUMNS))
    order = np.argsort(out[:, 1])  # the near car first
    # float32 targets and decoding: |v| <= 10 m/s to a few float32 ulps, rotated twice
    np.testing.assert_allclose(out[order, 8:], velocity, atol=1e-5)
    np.testing.assert_allclose(out[order, 1:3], boxes[:, :2], atol=1e-4)
    # without the two channels the same targets decode to the 8 columns of old
    np.testing.assert_array_equal(_decode(logits, reg, top_k=2), out[:, :8])


def test_velocity_targets_need_one_velocity_per_box() -> None:
    with pytest.raises(DataError, match="velocities"):
        encode_velocity_targets(np.zeros((2, 7)) + 1.0, np.zeros((1, 2)), GRID)


def test_the_velocity_head_is_off_by_default_and_leaves_the_weights_alone() -> None:
    plain = FusionDetector(MINI, DetectorConfig(stack="R"))
    with_v = FusionDetector(MINI, DetectorConfig(stack="R", velocity=True))
    old_keys = set(plain.state_dict())
    assert not any(k.startswith("head.vel") for k in old_keys)
    assert old_keys < set(with_v.state_dict())
    radar = torch.rand(1, MINI.n_angle, MINI.n_range)
    assert plain.decode(*plain(radar, None, None)).shape[-1] == 8
    assert with_v.decode(*with_v(radar, None, None)).shape[-1] == 10


def test_configs_without_velocity_keep_their_json() -> None:
    plain = TrainConfig()
    assert "velocity" not in json.loads(plain.to_json())["model"]["detector"]
    assert TrainConfig.from_json(plain.to_json()) == plain
    model = ModelConfig(detector=DetectorConfig(velocity=True))
    on = TrainConfig(model=model)
    assert json.loads(on.to_json())["model"]["detector"]["velocity"] is True
    assert TrainConfig.from_json(on.to_json()) == on


def test_the_shipped_checkpoint_loads_without_velocity() -> None:
    from deeperradar.training.checkpoint import load_checkpoint

    path = Path(__file__).parents[2] / "demo" / "shipped_model" / "checkpoint.pt"
    ck = load_checkpoint(path)
    assert not ck.model.config.detector.velocity
    assert isinstance(ck.model, DeeperRadarModel) and ck.model.detector.head.vel is None


def test_the_cache_keeps_velocity_labels_under_its_own_key(tmp_path: Path) -> None:
    ds = SyntheticDataset(MINI, "test", seed=0, size=3)
    desc = {"what": "velocity cache test"}
    plain = build_frames(ds, MINI, GRID, desc, tmp_path)
    with_v = build_frames(ds, MINI, GRID, desc, tmp_path, velocity=True)
    assert plain.meta["key"] != with_v.meta["key"] and "velocity" not in plain.meta
    assert plain.vreg is None and plain.velocity is None
    back = load_frames(tmp_path / f"frames-{with_v.meta['key']}")
    assert back.vreg is not None and back.velocity is not None and back.radial is not None
    assert back.ego_speed is not None
    for i in range(3):
        s = ds[i]
        np.testing.assert_array_equal(back.velocity[i], s.ground_velocity)
        np.testing.assert_array_equal(back.radial[i], s.velocity)
        assert back.ego_speed[i] == np.float32(s.ego_speed_mps)
        want = encode_velocity_targets(s.boxes, s.ground_velocity, GRID)
        np.testing.assert_array_equal(back.vreg[i], want)
    np.testing.assert_array_equal(back.reg, plain.reg)  # the box targets are the same


def test_data_without_velocity_labels_is_refused(tmp_path: Path) -> None:
    class NoVelocity:
        def __init__(self) -> None:
            self.s = SyntheticDataset(MINI, "test", seed=0, size=1)[0]

        def __len__(self) -> int:
            return 1

        def __getitem__(self, i: int) -> object:
            s = self.s
            return type("S", (), {"adc": s.adc, "image": s.image, "lidar_grid": s.lidar_grid,
                                  "boxes": s.boxes, "ignore": s.ignore})()  # fmt: skip

    with pytest.raises(DataError, match="velocity labels"):
        build_frames(NoVelocity(), MINI, GRID, {}, tmp_path, velocity=True)
