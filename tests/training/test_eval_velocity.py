"""Velocity evaluation: known errors on true positives by range band, the velocity AP's
tolerance, the AP's own matching, and the prediction dump with and without velocities."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from deeperradar.hwconfig.errors import DataError
from deeperradar.training.eval.ap import evaluate, match_ignoring
from deeperradar.training.eval.preds import (
    FramePredictions,
    ap_from_dump,
    read_predictions,
    velocity_from_dump,
    write_predictions,
)
from deeperradar.training.eval.velocity import (
    VelocityTruth,
    assign,
    radial_of,
    velocity_metrics,
)

CAR = [1.8, 4.5, 1.5, 0.0]  # w, l, h, yaw


def _box(x: float, y: float) -> list[float]:
    return [x, y, 0.0, *CAR]


def _pred(score: float, x: float, y: float, vx: float, vy: float) -> list[float]:
    return [score, *_box(x, y), vx, vy]


def _truth(ground: list[list[float]], ego: float, boxes: list[list[float]]) -> VelocityTruth:
    g = np.asarray(ground, dtype=np.float64)
    c = np.asarray(boxes, dtype=np.float64)[:, :3]
    los = c[:, :2] / np.linalg.norm(c, axis=1, keepdims=True)
    return VelocityTruth(g, np.einsum("mi,mi->m", los, g - [ego, 0.0]), ego)


def _frame() -> tuple[list[list[float]], list[list[float]], VelocityTruth]:
    """One near car (20 m) and one far car (70 m), predictions on them with known errors."""
    gts = [_box(20.0, 0.0), _box(70.0, 0.0)]
    preds = [_pred(0.9, 20.0, 0.0, 5.3, 0.4), _pred(0.8, 70.0, 0.0, 12.0, -2.0)]
    truth = _truth([[5.0, 0.0], [10.0, 0.0]], 8.0, gts)
    return preds, gts, truth


def test_true_positive_errors_are_the_known_ones_per_band() -> None:
    preds, gts, truth = _frame()
    m = velocity_metrics([preds], [gts], [truth])
    assert m["n_tp_0_50"] == 1 and m["n_tp_50_100"] == 1 and m["n_tp"] == 2
    assert m["err2d_median_0_50"] == pytest.approx(0.5, abs=1e-12)  # |(0.3, 0.4)|
    assert m["err2d_median_50_100"] == pytest.approx(np.hypot(2.0, 2.0), abs=1e-12)
    # on the x axis the line of sight is +x: the radial error is the vx error
    assert m["err_radial_median_0_50"] == pytest.approx(0.3, abs=1e-12)
    assert m["err_radial_p90_50_100"] == pytest.approx(2.0, abs=1e-12)
    assert m["err2d_p90"] == pytest.approx(0.5 + 0.9 * (np.hypot(2, 2) - 0.5), abs=1e-12)


def test_the_velocity_ap_requires_the_tolerance() -> None:
    preds, gts, truth = _frame()
    m = velocity_metrics([preds], [gts], [truth], tol_mps=1.0)
    assert m["ap3d_vel_0_50"] == pytest.approx(100.0) and m["ap3d_vel_50_100"] == 0.0
    # the plain AP sees two hits whatever the velocity: its numbers are the AP module's
    boxes = [np.asarray(preds)[:, :8]]
    assert evaluate(boxes, [gts])["ap3d"] == pytest.approx(100.0)
    loose = velocity_metrics([preds], [gts], [truth], tol_mps=3.0)
    assert loose["ap3d_vel"] == pytest.approx(evaluate(boxes, [gts])["ap3d"])
    tight = velocity_metrics([preds], [gts], [truth], tol_mps=0.4)
    assert tight["ap3d_vel"] == 0.0


def test_a_miss_and_a_false_positive_leave_the_errors_alone() -> None:
    gts = [_box(30.0, 0.0), _box(30.0, 8.0)]
    preds = [_pred(0.9, 30.0, 0.0, 1.0, 0.0), _pred(0.5, 60.0, -9.0, 40.0, 0.0)]
    truth = _truth([[1.0, 0.0], [3.0, 0.0]], 0.0, gts)
    m = velocity_metrics([preds], [gts], [truth])
    assert m["n_tp"] == 1 and m["err2d_median"] == 0.0 and m["err2d_p90"] == 0.0
    assert m["n_tp_50_100"] == 0 and m["err2d_median_50_100"] is None
    assert m["ap3d_vel"] == pytest.approx(evaluate([np.asarray(preds)[:, :8]], [gts])["ap3d"])


def test_a_prediction_on_an_ignored_car_leaves_the_evaluation() -> None:
    preds, gts, truth = _frame()
    m = velocity_metrics([preds], [gts], [truth], ignore=[np.array([False, True])])
    assert m["n_tp"] == 1 and m["ap3d_vel"] == pytest.approx(100.0)


def test_radial_velocity_of_a_box_is_relative_to_the_radar() -> None:
    # a car 30 m ahead on the left at 45 degrees, driving +x at 10 m/s, radar at 10 m/s:
    # no relative motion; at rest, the line of sight's share of 10 m/s
    row = [_pred(1.0, 30.0, 30.0, 10.0, 0.0)]
    assert radial_of(row, 10.0)[0] == pytest.approx(0.0, abs=1e-12)
    assert radial_of(row, 0.0)[0] == pytest.approx(10.0 / np.sqrt(2.0), abs=1e-12)


@pytest.mark.parametrize("seed", range(20))
def test_assign_is_the_aps_matching(seed: int) -> None:
    rng = np.random.default_rng(seed)
    p, g = rng.integers(0, 6), rng.integers(0, 6)
    iou = np.round(rng.random((p, g)), 1)  # ties, and IoUs exactly at the threshold
    ign = rng.random(g) < 0.3
    box, dropped = assign(iou, 0.5, ign)
    tp, want_dropped = match_ignoring(iou, 0.5, ign)
    np.testing.assert_array_equal(dropped, want_dropped)
    np.testing.assert_array_equal((box >= 0) & ~dropped, tp)
    assert len(set(box[box >= 0].tolist())) == int((box >= 0).sum())  # one prediction a box


def test_dumps_round_trip_with_velocities_and_read_without(tmp_path: Path) -> None:
    preds, gts, truth = _frame()
    arr = np.asarray(preds)
    with_v = tmp_path / "v.jsonl.gz"
    write_predictions(with_v, [FramePredictions(0, arr[:, :8], gts, None, arr[:, 8:], truth)])
    back = read_predictions(with_v)[0]
    assert back.truth is not None and back.pred_velocity is not None
    np.testing.assert_array_equal(back.pred_with_velocity, arr)
    np.testing.assert_array_equal(back.truth.radial, truth.radial)
    assert back.truth.ego_speed_mps == truth.ego_speed_mps
    assert velocity_from_dump(with_v) == velocity_metrics([preds], [gts], [truth])
    plain = tmp_path / "p.jsonl"
    write_predictions(plain, [FramePredictions(0, arr[:, :8], gts)])
    assert ap_from_dump(plain) == ap_from_dump(with_v)  # the AP reads either dump alike
    with pytest.raises(DataError, match="velocities"):
        velocity_from_dump(plain)


def test_a_dump_line_with_part_of_the_velocity_is_refused(tmp_path: Path) -> None:
    path = tmp_path / "bad.jsonl"
    path.write_text(
        '{"frame": 0, "pred": [], "gt": [], "pred_velocity": [], "ego_speed_mps": 1.0}\n'
    )
    with pytest.raises(DataError, match="velocity needs all of"):
        read_predictions(path)
