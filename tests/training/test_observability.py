"""Which cars no sensor could observe: a car hidden behind a truck is ignored, others not."""

from __future__ import annotations

import numpy as np

from deeperradar.training.data import CameraConfig, LidarConfig, SceneConfig, SyntheticDataset
from deeperradar.training.data.lidar import scan_lidar
from deeperradar.training.data.observability import ignore_flags, observability
from deeperradar.training.data.scenes import Scene
from deeperradar.training.data.weather import Weather

TRUCK = [12.0, 0.0, -0.75 + 1.75, 2.6, 8.0, 3.5, 0.0]  # tall enough to hide the LiDAR too
HIDDEN = [35.0, 0.0, -0.75 + 0.75, 1.8, 4.5, 1.5, 0.0]
BESIDE = [35.0, 6.0, -0.75 + 0.75, 1.8, 4.5, 1.5, 0.0]


def _scene(boxes: list[list[float]]) -> Scene:
    arr = np.array(boxes)
    return Scene(
        boxes=arr,
        velocity=np.zeros((len(arr), 2)),
        ego_speed_mps=0.0,
        road_right_y=-7.0,
        road_left_y=7.0,
        lane_width_m=3.5,
        lane_origin_y=-7.0,
        sensor_height_m=0.75,
    )


def test_a_car_behind_a_truck_is_unobservable_and_the_others_are_not() -> None:
    scene = _scene([TRUCK, HIDDEN, BESIDE])
    scan = scan_lidar(scene, LidarConfig(), Weather(), np.random.default_rng(0))
    seen = observability(scene, scan, CameraConfig())
    assert seen["radar"].tolist() == [True, False, True]
    assert seen["camera"].tolist() == [True, False, True]
    assert seen["lidar"][[0, 2]].all() and not seen["lidar"][1]
    assert ignore_flags(scene, scan, CameraConfig()).tolist() == [False, True, False]
    # Alone, the same car is seen by all three.
    alone = _scene([HIDDEN])
    scan = scan_lidar(alone, LidarConfig(), Weather(), np.random.default_rng(0))
    assert ignore_flags(alone, scan, CameraConfig()).tolist() == [False]


def test_ignore_flags_travel_with_the_sample_whatever_the_modalities() -> None:
    full = SyntheticDataset("mini", "test", seed=0, size=6)
    radar = SyntheticDataset(
        "mini", "test", seed=0, size=6, config=SceneConfig(modalities=("radar",))
    )
    flagged = 0
    for i in range(6):
        a, b = full[i], radar[i]
        assert a.ignore is not None and b.ignore is not None
        assert a.ignore.shape == (len(a.boxes),) and a.ignore.dtype == bool
        np.testing.assert_array_equal(a.ignore, b.ignore)
        flagged += int(a.ignore.sum())
    assert flagged < sum(len(full[i].boxes) for i in range(6))
