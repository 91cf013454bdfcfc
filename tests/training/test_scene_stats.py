"""Layout statistics: known answers on hand-made boxes, and the varied scenes against the
highway ones (numpy only, a few hundred scenes)."""

from __future__ import annotations

import numpy as np
import pytest

from deeperradar.training.data.road_scenes import KINDS, varied_scene
from deeperradar.training.data.scene_stats import (
    box_statistics,
    heading_deviation_deg,
    simulated_boxes,
)
from deeperradar.training.data.scenes import LayoutConfig

FOV = np.radians(24.9)


def test_box_statistics_known_answers() -> None:
    boxes = np.array(
        [
            [10.0, 0.1, 0.0, 1.8, 4.5, 1.5, 0.0],  # on the grid, ahead
            [30.0, 3.5 + 0.7, 1.0, 1.8, 4.5, 1.5, np.pi],  # 0.7 m off, oncoming (0 deg off)
            [60.0, -1.75, -1.0, 1.8, 4.5, 1.5, np.radians(20.0)],  # mid-lane, 20 deg off
            [80.0, -7.0, 0.0, 1.8, 4.5, 1.5, np.radians(-95.0)],  # on the grid, crossing
        ]
    )
    s = box_statistics(boxes)
    assert s["n_cars"] == 4
    assert s["near_grid"] == pytest.approx(0.5)
    assert s["heading_off_10deg"] == pytest.approx(0.5)
    assert s["z_std_m"] == pytest.approx(np.std([0.0, 1.0, -1.0, 0.0]))
    assert s["within_50m"] == pytest.approx(0.5)
    assert sum(s["range_hist"]) == pytest.approx(1.0)
    np.testing.assert_allclose(
        heading_deviation_deg([0.0, np.pi, -np.pi / 2, 3.0]),
        [0, 0, 90, np.degrees(np.pi - 3.0)],
        atol=1e-9,
    )
    with pytest.raises(ValueError):
        box_statistics(np.zeros((0, 7)))


def test_varied_scenes_lose_the_lateral_grid_and_the_fixed_heading() -> None:
    varied = box_statistics(simulated_boxes(LayoutConfig(), 150, FOV, 103.0))
    highway = box_statistics(simulated_boxes(LayoutConfig(kind="highway"), 150, FOV, 103.0))
    # The earlier generator puts nearly every car on the 3.5 m grid, heading along +x,
    # standing on one flat ground; RADIal: 45 % near the grid, 10 % > 10 deg, z std 0.56 m
    # in the radar's view.
    assert highway["near_grid"] > 0.9 and highway["heading_off_10deg"] < 0.01
    assert highway["z_std_m"] < 0.2
    assert 0.3 < varied["near_grid"] < 0.6
    assert 0.05 < varied["heading_off_10deg"] < 0.2
    assert 0.35 < varied["z_std_m"] < 0.9 and abs(varied["z_h_corr"]) < 0.5
    assert 0.4 < varied["within_50m"] < 0.65


def test_every_kind_of_road_is_drawn_and_deterministic() -> None:
    cfg = LayoutConfig(n_cars=(3, 6))
    seen = set()
    for seed in range(30):
        a = varied_scene(np.random.default_rng(seed), cfg, FOV, 103.0)
        b = varied_scene(np.random.default_rng(seed), cfg, FOV, 103.0)
        np.testing.assert_array_equal(a.boxes, b.boxes)
        seen.add((a.has_rails, a.road_curvature_per_m != 0, a.parking_width_m))
        assert len(a.boxes) >= 1
        assert a.lane_width_m >= 2.75 and a.lane_width_m <= 3.75
    assert len(seen) > 3 and len(KINDS) == 3
    only_urban = LayoutConfig(scene_mix=(0.0, 0.0, 1.0), n_cars=(6, 6))
    yaw = np.concatenate(
        [
            varied_scene(np.random.default_rng(s), only_urban, FOV, 103.0).boxes[:, 6]
            for s in range(20)
        ]
    )
    assert np.mean(heading_deviation_deg(yaw) > 45.0) > 0.05  # crossing and turning cars


def test_layout_config_rejects_a_bad_kind_or_mix() -> None:
    from deeperradar.hwconfig.errors import ConfigError

    with pytest.raises(ConfigError, match="kind"):
        LayoutConfig(kind="motorway")
    with pytest.raises(ConfigError, match="scene_mix"):
        LayoutConfig(scene_mix=(0.0, 0.0, 0.0))
