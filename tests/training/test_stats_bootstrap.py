"""The seeds x frames bootstrap: known answers for runs that differ by seed, by frames, or not."""

from __future__ import annotations

import numpy as np
import pytest
from test_eval_bootstrap import scene

from deeperradar.hwconfig.errors import ConfigError, DataError
from deeperradar.training.eval.ap import evaluate
from deeperradar.training.eval.bootstrap import (
    Z_80,
    Z_975,
    equivalence,
    frame_draw_aps,
    resample_counts,
    seeds_frames_interval,
)


def test_identical_runs_differ_by_exactly_zero() -> None:
    preds, gts = scene(3, 60)
    counts = resample_counts(len(gts), 200, seed=1)
    ap, draws = frame_draw_aps(preds, gts, counts)["ap3d"]
    assert ap == evaluate(preds, gts)["ap3d"]
    d = np.stack([draws, draws, draws])  # (3 seeds, B)
    r = seeds_frames_interval([ap] * 3, d, [ap] * 3, d)
    assert r["point"] == 0.0 and r["ci95"] == [0.0, 0.0] and r["mde80"] == 0.0
    assert r["n_seeds"] == 3 and r["n_draws"] == 200


def test_seed_spread_alone_is_a_bootstrap_of_the_seed_mean() -> None:
    # No frame noise: every draw of seed s scores s's AP, so only the seed resampling varies.
    points = [40.0, 50.0, 60.0, 45.0, 55.0]
    draws = np.repeat(np.array(points)[:, None], 4000, axis=1)  # (5, B)
    r = seeds_frames_interval(points, draws)
    assert r["point"] == 50.0
    assert r["mean"] == pytest.approx(50.0, abs=0.3)
    # The bootstrap sd of a mean of 5 draws from these points: population sd / sqrt(5).
    assert r["std"] == pytest.approx(np.std(points) / np.sqrt(5), rel=0.05)
    assert 40.0 <= r["ci95"][0] < 50.0 < r["ci95"][1] <= 60.0
    assert r["mde80"] == pytest.approx((Z_975 + Z_80) * r["std"])


def test_frame_spread_alone_with_one_seed_is_the_frame_bootstrap() -> None:
    preds, gts = scene(4, 80)
    counts = resample_counts(len(gts), 500, seed=2)
    ap, draws = frame_draw_aps(preds, gts, counts)["ap3d"]
    r = seeds_frames_interval([ap], draws[None])
    assert r["std"] == pytest.approx(float(np.nanstd(draws, ddof=1)))
    assert r["ci95"][0] < ap < r["ci95"][1]


def test_a_detector_that_misses_half_its_cars_is_resolved_worse() -> None:
    preds, gts = scene(5, 200)
    worse = [p if i % 2 else p[:0] for i, p in enumerate(preds)]  # no detections on even frames
    counts = resample_counts(len(gts), 300, seed=3)
    a = frame_draw_aps(preds, gts, counts)["ap3d"]
    b = frame_draw_aps(worse, gts, counts)["ap3d"]
    r = seeds_frames_interval(
        [a[0], a[0]], np.stack([a[1], a[1]]), [b[0], b[0]], np.stack([b[1], b[1]])
    )
    assert r["point"] == pytest.approx(a[0] - b[0]) and r["point"] > 20
    assert r["ci95"][0] > 0 and r["p_not_better"] == 0.0


def test_paired_draws_are_narrower_than_unpaired() -> None:
    # Two detectors sharing most of their errors: pairing on the same frames cancels them.
    preds, gts = scene(6, 150)
    jitter = [p + np.r_[0, 0.02, 0, 0, 0, 0, 0, 0] for p in preds]
    counts = resample_counts(len(gts), 400, seed=4)
    a = frame_draw_aps(preds, gts, counts)["ap3d"]
    b = frame_draw_aps(jitter, gts, counts)["ap3d"]
    paired = seeds_frames_interval([a[0]], a[1][None], [b[0]], b[1][None])
    alone = seeds_frames_interval([a[0]], a[1][None])
    assert paired["std"] < 0.5 * alone["std"]


def test_equivalence_uses_the_90_percent_interval() -> None:
    assert equivalence({"ci90": [-1.0, 0.5]}, 2.0) == {
        "margin": 2.0,
        "equivalent": True,
        "bound": 1.0,
    }
    assert equivalence({"ci90": [-2.5, 0.5]}, 2.0)["equivalent"] is False


def test_bad_shapes_and_keys_are_clear_errors() -> None:
    preds, gts = scene(7, 10)
    with pytest.raises(DataError, match="counts"):
        frame_draw_aps(preds, gts, np.ones((3, 4), dtype=np.int64))
    with pytest.raises(ConfigError, match="unknown AP keys"):
        frame_draw_aps(preds, gts, resample_counts(10, 2, 0), keys=("ap9d",))
    with pytest.raises(DataError, match="paired"):
        seeds_frames_interval([1.0, 2.0], np.ones((2, 5)), [1.0], np.ones((1, 5)))
    with pytest.raises(ConfigError, match="both"):
        seeds_frames_interval([1.0], np.ones((1, 5)), [1.0], None)
