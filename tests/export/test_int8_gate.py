"""The INT8 gate on constructed box sets: what it lets through and what it refuses."""

from __future__ import annotations

import numpy as np
import pytest

from deeperradar.export.int8_gate import Int8Gate, int8_agreement
from deeperradar.hwconfig.errors import ConfigError, ExportError

AP = {"ap3d": 40.0, "apbev": 50.0}


def _frame(seed: int, visible: int = 3, k: int = 12) -> np.ndarray:
    """K boxes: ``visible`` cars scoring 0.5..0.9, the rest noise peaks below 0.2."""
    rng = np.random.default_rng(seed)
    score = np.concatenate([rng.uniform(0.5, 0.9, visible), rng.uniform(0.01, 0.2, k - visible)])
    x, y = rng.uniform(5.0, 90.0, k), rng.uniform(-20.0, 20.0, k)
    z = np.zeros(k)
    w, l, h = np.full(k, 1.8), np.full(k, 4.5), np.full(k, 1.5)
    yaw = rng.uniform(-np.pi, np.pi, k)
    boxes = np.stack([score, x, y, z, w, l, h, yaw], axis=1).astype(np.float32)
    return boxes[np.argsort(-boxes[:, 0])]


@pytest.fixture
def fp32() -> list[np.ndarray]:
    return [_frame(s) for s in range(20)]


def _copy(boxes: list[np.ndarray]) -> list[np.ndarray]:
    return [b.copy() for b in boxes]


def test_int8_rounding_passes(fp32: list[np.ndarray]) -> None:
    rng = np.random.default_rng(1)
    int8 = [b + rng.normal(0, 0.01, b.shape).astype(np.float32) for b in fp32]  # 1 cm, 0.01
    a = int8_agreement(int8, fp32, {"ap3d": 39.5, "apbev": 50.2}, AP)
    assert a.ok(), a.failures()
    assert a.fp32_boxes == 60 and a.recall == 1.0 and a.precision == 1.0
    assert a.same_frames == 1.0 and a.max_centre_diff_m < 0.1
    assert a.ap["gap"] == pytest.approx(0.5)


def test_a_score_across_the_threshold_is_hysteresis_not_a_loss(fp32: list[np.ndarray]) -> None:
    base, int8 = _copy(fp32), _copy(fp32)
    base[0][2, 0], int8[0][2, 0] = 0.31, 0.29
    a = int8_agreement(int8, base, AP, AP)
    assert a.ok(), a.failures()
    assert a.count_changed_frames == 1  # the raw count does change, and is reported


def test_a_lost_box_fails_recall(fp32: list[np.ndarray]) -> None:
    int8 = _copy(fp32)
    for b in int8[:4]:
        b[0, 0] = 0.05  # the strongest car of four frames falls into the noise
    a = int8_agreement(int8, fp32, AP, AP)
    assert not a.ok() and a.recall == pytest.approx(56 / 60)
    assert any(f.startswith("matched-box recall 0.933 of 60") for f in a.failures())


def test_an_invented_box_fails_precision(fp32: list[np.ndarray]) -> None:
    int8 = _copy(fp32)
    for b in int8[:4]:
        b[-1, 0] = 0.8  # a noise peak becomes a car
    a = int8_agreement(int8, fp32, AP, AP)
    assert not a.ok() and a.precision == pytest.approx(60 / 64)
    assert any("precision" in f for f in a.failures())


def test_centres_84_m_off_fail(fp32: list[np.ndarray]) -> None:
    int8 = _copy(fp32)
    int8[3][1, 1] += 84.0  # the worst centre
    a = int8_agreement(int8, fp32, AP, AP)
    assert a.recall == pytest.approx(59 / 60) and a.precision == pytest.approx(59 / 60)
    assert a.same_frames == pytest.approx(19 / 20)
    assert a.ok()  # one box in 60 is within the gate's 95 %
    for b in int8[4:8]:
        b[1, 1] += 84.0
    a = int8_agreement(int8, fp32, AP, AP)
    assert not a.ok() and any("differ on 25% of 20 frames" in f for f in a.failures())


def test_a_swap_of_two_boxes_is_not_a_change(fp32: list[np.ndarray]) -> None:
    int8 = _copy(fp32)
    int8[0][[0, 1]] = int8[0][[1, 0]]  # rows in another order
    assert int8_agreement(int8, fp32, AP, AP).ok()


@pytest.mark.parametrize(
    ("ap_int8", "message"),
    [
        ({"ap3d": 38.9, "apbev": 50.0}, "1.10 points apart"),
        ({"ap3d": 40.0, "apbev": 51.5}, "1.50 points apart"),
        ({"ap3d": None, "apbev": 50.0}, "undefined"),
    ],
)
def test_an_ap_gap_over_one_point_fails(
    fp32: list[np.ndarray], ap_int8: dict[str, float | None], message: str
) -> None:
    a = int8_agreement(_copy(fp32), fp32, ap_int8, AP)
    assert not a.ok() and any(message in f for f in a.failures()), a.failures()


def test_the_threshold_decides_what_is_visible(fp32: list[np.ndarray]) -> None:
    int8 = _copy(fp32)
    for b in int8:
        b[3:, 1] += 30.0  # every noise peak moves
    assert int8_agreement(int8, fp32, AP, AP).ok()  # nobody sees them at 0.3
    assert not int8_agreement(int8, fp32, AP, AP, Int8Gate(min_score=0.0)).ok()


def test_bad_input_is_refused(fp32: list[np.ndarray]) -> None:
    with pytest.raises(ExportError, match="same, non-zero number"):
        int8_agreement(fp32[:3], fp32, AP, AP)
    bad = _copy(fp32)
    bad[0][0, 1] = np.nan
    with pytest.raises(ExportError, match="non-finite"):
        int8_agreement(bad, fp32, AP, AP)
    with pytest.raises(ConfigError, match="min_score"):
        Int8Gate(min_score=1.5)


def test_a_vacuous_verdict_is_refused(fp32: list[np.ndarray]) -> None:
    """Issue 24.7: ``--int8-min-score 1.0 --ap-frames 2`` gave recall and precision "1.0" of
    0 boxes and let the graph through."""
    a = int8_agreement(_copy(fp32), fp32, AP, AP, Int8Gate(min_score=1.0))
    assert a.fp32_boxes == 0 and a.recall == 1.0 and not a.ok()
    assert any("would be vacuous" in f for f in a.failures()), a.failures()
    a = int8_agreement(_copy(fp32[:2]), fp32[:2], AP, AP)
    assert a.fp32_boxes == 6 and not a.ok()
    assert any("only 2 held-out frames" in f for f in a.failures()), a.failures()
    assert int8_agreement(_copy(fp32[:8]), fp32[:8], AP, AP).ok()  # 8 frames, 24 boxes: a verdict
    with pytest.raises(ConfigError, match="min_frames"):
        Int8Gate(min_frames=0)
