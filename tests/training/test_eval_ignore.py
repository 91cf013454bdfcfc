"""AP with ignored (unobservable, KITTI DontCare) ground truth: hand-computed answers."""

from __future__ import annotations

import numpy as np
import pytest

from deeperradar.hwconfig.errors import ConfigError, DataError
from deeperradar.training.eval.ap import evaluate, match_ignoring
from deeperradar.training.eval.preds import FramePredictions, ap_from_dump, write_predictions

A = [10.0, 0.0, 0.0, 2.0, 4.0, 1.5, 0.0]  # counted car, near band
B = [30.0, 5.0, 0.0, 2.0, 4.0, 1.5, 0.0]  # unobservable car, near band
FAR = [70.0, 0.0, 0.0, 2.0, 4.0, 1.5, 0.0]  # unobservable car, far band
NOWHERE = [20.0, -8.0, 0.0, 2.0, 4.0, 1.5, 0.0]


def _pred(score: float, box: list[float]) -> list[float]:
    return [score, *box]


def test_a_prediction_on_an_ignored_box_is_neither_tp_nor_fp() -> None:
    preds = [np.array([_pred(0.95, NOWHERE), _pred(0.9, B), _pred(0.8, A)])]
    gts, ignore = [np.array([A, B])], [np.array([False, True])]
    dc = evaluate(preds, gts, ignore=ignore)
    # Ranked: FP (P 0), [B dropped], TP (P 1/2, recall 1): precision 1/2 at every point.
    assert dc["ap3d"] == pytest.approx(50.0)
    assert dc["n_gt"] == 1 and dc["n_ignored"] == 1 and dc["n_pred"] == 2
    old = evaluate(preds, gts, ignore=ignore, ignored="miss")
    # Every box counts: FP, TP (1/2, recall 1/2), TP (2/3, recall 1): envelope 2/3 throughout.
    assert old["ap3d"] == pytest.approx(100.0 * 2.0 / 3.0)
    assert old["n_gt"] == 2 and old["n_ignored"] == 0 and old["n_pred"] == 3
    assert evaluate(preds, gts)["ap3d"] == pytest.approx(old["ap3d"])  # no flags: all count


def test_an_unmatched_ignored_box_is_not_a_miss() -> None:
    preds = [np.array([_pred(0.9, A)])]
    gts, ignore = [np.array([A, B])], [np.array([False, True])]
    assert evaluate(preds, gts, ignore=ignore)["ap3d"] == pytest.approx(100.0)
    # As a miss: recall 1/2, so precision 1 at the 51 recall points 0 .. 0.50 only.
    old = evaluate(preds, gts, ignore=ignore, ignored="miss")
    assert old["ap3d"] == pytest.approx(100.0 * 51 / 101)


def test_a_second_prediction_on_an_ignored_box_is_a_false_positive() -> None:
    preds = [np.array([_pred(0.9, B), _pred(0.8, B), _pred(0.7, A)])]
    r = evaluate(preds, [np.array([A, B])], ignore=[np.array([False, True])])
    assert r["ap3d"] == pytest.approx(50.0)  # dropped, FP (0), TP (1/2, recall 1)


def test_a_counted_box_is_preferred_to_a_better_ignored_one() -> None:
    a = [10.0, 0.0, 0.0, 2.0, 4.0, 1.5, 0.0]
    b = [10.4, 0.0, 0.0, 2.0, 4.0, 1.5, 0.0]  # overlaps a; ignored
    p = [0.9, 10.35, 0.0, 0.0, 2.0, 4.0, 1.5, 0.0]  # IoU 0.84 with a, 0.98 with b
    r = evaluate([np.array([p])], [np.array([a, b])], ignore=[np.array([False, True])])
    assert r["ap3d"] == pytest.approx(100.0) and r["n_pred"] == 1
    tp, dropped = match_ignoring(np.array([[0.84, 0.98]]), 0.5, np.array([False, True]))
    assert tp.tolist() == [True] and dropped.tolist() == [False]


def test_ignored_boxes_are_counted_per_band() -> None:
    preds = [np.array([_pred(0.9, A)]), np.zeros((0, 8))]
    gts = [np.array([A, B]), np.array([FAR, NOWHERE])]
    ignore = [np.array([False, True]), np.array([True, False])]
    r = evaluate(preds, gts, ignore=ignore)
    assert (r["n_ignored"], r["n_ignored_0_50"], r["n_ignored_50_100"]) == (2, 1, 1)
    assert (r["n_gt"], r["n_gt_0_50"], r["n_gt_50_100"]) == (2, 2, 0)
    assert r["ap3d_50_100"] is None  # the far band holds only an ignored box
    assert r["ap3d_0_50"] == pytest.approx(100.0 * 51 / 101)  # A found, NOWHERE missed


def test_bad_ignore_flags_are_refused() -> None:
    preds, gts = [np.zeros((0, 8))], [np.array([A])]
    with pytest.raises(DataError, match="ignore"):
        evaluate(preds, gts, ignore=[np.array([True, False])])
    with pytest.raises(DataError, match="ignore"):
        evaluate(preds, gts, ignore=[])
    with pytest.raises(ConfigError, match="ignored"):
        evaluate(preds, gts, ignore=[np.array([True])], ignored="skip")


def test_ignore_flags_travel_in_the_dump(tmp_path) -> None:
    path = tmp_path / "preds.jsonl"
    frames = [
        FramePredictions(
            0,
            np.array([_pred(0.95, NOWHERE), _pred(0.9, B), _pred(0.8, A)]),
            np.array([A, B]),
            np.array([False, True]),
        ),
        FramePredictions(1, np.zeros((0, 8)), np.zeros((0, 7))),
    ]
    write_predictions(path, frames)
    assert ap_from_dump(path)["ap3d"] == pytest.approx(50.0)
    assert ap_from_dump(path, ignored="miss")["ap3d"] == pytest.approx(100.0 * 2.0 / 3.0)
    with pytest.raises(DataError, match="ignore"):
        FramePredictions(2, np.zeros((0, 8)), np.array([A]), np.array([True, True]))
