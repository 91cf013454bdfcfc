"""Scene layouts: random cars inside the view, RADIal-label scenes, frame splits."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from deeperradar.training.data.boxes import box_corners
from deeperradar.training.data.layouts import random_scene
from deeperradar.training.data.scenes import (
    BUILDING,
    POLE,
    RADIAL_LABELS_ENV,
    RAIL,
    LayoutConfig,
    boxes_in_radar_view,
    find_radial_labels,
    frames_of_split,
    scene_from_boxes,
    split_of_frame,
)


@pytest.mark.parametrize("kind", ["highway", "varied"])
def test_random_scene_keeps_cars_in_view_and_apart(kind: str) -> None:
    cfg = LayoutConfig(n_cars=(4, 6), n_parked=(0, 2), kind=kind)
    fov = np.radians(24.0)
    for seed in range(8):
        sc = random_scene(np.random.default_rng(seed), cfg, fov, max_range_m=103.0)
        lat = sc.lateral(sc.boxes[:, 0], sc.boxes[:, 1])
        parked = np.all(sc.velocity == 0.0, axis=1) & (lat < sc.road_right_y)
        n_moving = len(sc.boxes) - parked.sum()
        assert (4 if kind == "highway" else 1) <= n_moving <= 6 and parked.sum() <= 2
        assert sc.velocity.shape == (len(sc.boxes), 2)
        assert parked.sum() == 0 or sc.parking_width_m > 0
        corners = box_corners(sc.boxes)  # (M, 8, 3)
        assert np.all(np.abs(np.arctan2(corners[..., 1], corners[..., 0])) <= fov + 1e-9)
        r = np.hypot(corners[..., 0], corners[..., 1])
        assert r.min() >= cfg.min_range_m - 1e-9 and r.max() <= cfg.max_range_m + 1e-9
        # Cars stand on the ground where they are (it rises with the scene's grade).
        bottom = sc.boxes[:, 2] - sc.boxes[:, 5] / 2
        tol = 1e-9 if kind == "highway" else 0.25
        assert np.allclose(bottom, sc.ground_at(sc.boxes[:, 0]), atol=tol)
        for i in range(len(sc.boxes)):
            for j in range(i):
                d = np.hypot(*(sc.boxes[i, :2] - sc.boxes[j, :2]))
                assert d > 2.0
        if kind == "highway":
            assert sc.paved_right_y < lat.min() and lat.max() < sc.road_left_y
        # Roadside objects stand beyond the guard rails, never on the paved area.
        right, left = sc.guardrail_y
        off_road = sc.statics.boxes[sc.statics.kind != RAIL]
        off_lat = sc.lateral(off_road[:, 0], off_road[:, 1])
        assert np.all((off_lat < right) | (off_lat > left))


@pytest.mark.parametrize("kind", ["highway", "varied"])
def test_moving_traffic_does_not_depend_on_the_roadside_knobs(kind: str) -> None:
    fov = np.radians(24.0)
    bare_cfg = replace(LayoutConfig.bare(), kind=kind)
    full = random_scene(np.random.default_rng(4), LayoutConfig(kind=kind), fov, max_range_m=103.0)
    bare = random_scene(np.random.default_rng(4), bare_cfg, fov, max_range_m=103.0)
    moving = ~np.all(full.velocity == 0.0, axis=1)
    np.testing.assert_array_equal(full.boxes[moving], bare.boxes)
    assert len(bare.statics.of(POLE)) == 0 and len(bare.statics.of(BUILDING)) == 0
    assert bare.parking_width_m == 0.0
    if kind == "highway":
        assert len(bare.statics.of(RAIL)) == 2


def test_layout_config_rejects_bad_knobs() -> None:
    with pytest.raises(ValueError, match="n_cars"):
        LayoutConfig(n_cars=(3, 1))
    with pytest.raises(ValueError, match="min_range_m"):
        LayoutConfig(min_range_m=50.0, max_range_m=40.0)


def test_scene_from_boxes_wraps_yaw_and_holds_the_boxes() -> None:
    boxes = np.array([[30.0, 9.0, 0.1, 2.0, 4.7, 1.7, 3.25], [50.0, -6.0, 0.0, 2.0, 4.7, 1.7, 0.0]])
    sc = scene_from_boxes(np.random.default_rng(0), boxes, LayoutConfig(), source_frame=7)
    assert sc.source_frame == 7 and -np.pi <= sc.boxes[0, 6] < np.pi
    assert np.isclose(sc.ground_z, np.median(boxes[:, 2] - boxes[:, 5] / 2))  # cars on the ground
    assert sc.road_right_y < -6.0 and sc.road_left_y > 9.0
    # Oncoming car (yaw ~ pi) moves towards -x.
    assert sc.velocity[0, 0] <= 0.0 <= sc.velocity[1, 0]
    empty = scene_from_boxes(np.random.default_rng(0), np.zeros((0, 7)), LayoutConfig())
    assert len(empty.boxes) == 0


def test_boxes_in_radar_view() -> None:
    boxes = np.array(
        [
            [50.0, 0.0, 0, 2, 4.7, 1.7, 0],
            [110.0, 0.0, 0, 2, 4.7, 1.7, 0],
            [10.0, 15.0, 0, 2, 4.7, 1.7, 0],
        ]
    )
    kept = boxes_in_radar_view(boxes, max_range_m=103.0, fov_half_rad=np.radians(32.0))
    assert kept[:, 0].tolist() == [50.0]


def test_frame_splits_are_disjoint_blocks() -> None:
    frames = np.arange(0, 20000)
    split = split_of_frame(frames)
    assert set(split.tolist()) == {"train", "val", "test"}
    # Whole blocks of 100 consecutive frames share a split (no leakage across neighbours).
    assert all(len(set(split[b * 100 : (b + 1) * 100].tolist())) == 1 for b in range(200))
    parts = [set(frames_of_split(frames, s).tolist()) for s in ("train", "val", "test")]
    assert sum(len(p) for p in parts) == len(frames) and not (parts[0] & parts[1] & parts[2])
    assert 0.65 < len(parts[0]) / len(frames) < 0.95
    with pytest.raises(ValueError, match="split"):
        frames_of_split(frames, "dev")


def test_find_radial_labels(tmp_path, monkeypatch) -> None:
    csv = tmp_path / "labels.csv"
    csv.write_text("x\n")
    assert find_radial_labels(csv) == csv
    with pytest.raises(FileNotFoundError):
        find_radial_labels(tmp_path / "missing.csv")
    monkeypatch.setenv(RADIAL_LABELS_ENV, str(csv))
    assert find_radial_labels() == csv
    monkeypatch.setenv(RADIAL_LABELS_ENV, str(tmp_path / "nope.csv"))
    with pytest.raises(FileNotFoundError, match=RADIAL_LABELS_ENV):
        find_radial_labels()
