"""The export's box-by-box check: every field, one-to-one, yaw as a heading."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from deeperradar.export import exporter as exporter_mod
from deeperradar.export.exporter import ExportConfig, run_export
from deeperradar.export.verify import BoxTolerance, compare_boxes, yaw_diff
from deeperradar.hwconfig.errors import ExportError


def _frame(seed: int, k: int = 16) -> np.ndarray:
    """K plausible boxes (score, x, y, z, w, l, h, yaw), scores well apart, descending."""
    rng = np.random.default_rng(seed)
    score = np.sort(rng.uniform(0.05, 0.95, k))[::-1]
    score = np.maximum.accumulate(score[::-1] + np.arange(k) * 1e-3)[::-1]  # >= 1e-3 apart
    x, y = rng.uniform(5.0, 90.0, k), rng.uniform(-20.0, 20.0, k)
    z = rng.normal(0.0, 0.3, k)
    w, l, h = rng.uniform(1.5, 2.2, k), rng.uniform(3.5, 5.0, k), rng.uniform(1.3, 1.9, k)
    yaw = rng.uniform(-np.pi, np.pi, k)
    return np.stack([score, x, y, z, w, l, h, yaw], axis=1).astype(np.float32)


@pytest.fixture
def ref() -> list[np.ndarray]:
    return [_frame(s) for s in range(3)]


def _copy(ref: list[np.ndarray]) -> list[np.ndarray]:
    return [f.copy() for f in ref]


def test_identical_and_float_noise_agree(ref: list[np.ndarray]) -> None:
    assert compare_boxes(_copy(ref), ref).ok()
    rng = np.random.default_rng(9)
    noisy = [f + rng.normal(0, 1e-6, f.shape).astype(np.float32) for f in ref]
    a = compare_boxes(noisy, ref)
    assert a.ok(), a
    assert a.boxes == 48 and a.unmatched == 0 and a.max_size_diff_m < 1e-4


def test_a_size_off_by_10_m_is_refused(ref: list[np.ndarray]) -> None:
    ours = _copy(ref)
    ours[1][5, 5] += 10.0  # one box 10 m longer
    a = compare_boxes(ours, ref)
    assert not a.ok()
    assert a.max_size_diff_m == pytest.approx(10.0, abs=1e-3)
    assert any(f.startswith("max size diff 10") for f in a.failures())


def test_a_yaw_off_by_3_rad_is_refused(ref: list[np.ndarray]) -> None:
    ours = _copy(ref)
    ours[0][2, 7] = np.remainder(ours[0][2, 7] + 3.0 + np.pi, 2 * np.pi) - np.pi
    a = compare_boxes(ours, ref)
    assert not a.ok() and a.max_yaw_diff_rad == pytest.approx(3.0, abs=1e-4)
    assert any("yaw" in f for f in a.failures())


def test_a_duplicate_replacing_a_lost_box_is_refused(ref: list[np.ndarray]) -> None:
    base = _copy(ref)
    base[2][3, 0] = base[2][2, 0] - 2e-5  # two boxes of near-equal score
    ours = _copy(base)
    ours[2][3] = base[2][2]  # box 3 lost, box 2 reported twice, at box 3's score
    ours[2][3, 0] = base[2][3, 0]
    a = compare_boxes(ours, base)
    assert not a.ok() and a.unmatched == 2
    assert any("without a partner" in f for f in a.failures())


def test_a_lost_box_with_fewer_rows_is_refused(ref: list[np.ndarray]) -> None:
    ours = _copy(ref)
    ours[0] = ours[0][1:]
    assert compare_boxes(ours, ref).unmatched == 1


def test_yaw_is_a_heading_compared_modulo_2pi(ref: list[np.ndarray]) -> None:
    assert yaw_diff(np.array(np.pi - 1e-5), np.array(-np.pi + 1e-5)) == pytest.approx(2e-5)
    ours, base = _copy(ref), _copy(ref)
    base[0][0, 7], ours[0][0, 7] = np.float32(np.pi - 2e-4), np.float32(-np.pi + 2e-4)
    assert compare_boxes(ours, base).ok()  # the same heading across the wrap
    ours[0][0, 7] = base[0][0, 7] - np.pi  # the opposite heading is another box
    assert not compare_boxes(ours, base).ok()


def test_near_equal_scores_may_swap_places(ref: list[np.ndarray]) -> None:
    base = _copy(ref)
    base[0][4, 0] = base[0][5, 0] + 2e-5
    ours = _copy(base)
    ours[0][4, 0], ours[0][5, 0] = base[0][5, 0] - 2e-5, base[0][4, 0]  # order flips
    a = compare_boxes(ours, base)
    assert a.ok(), a.failures()
    assert a.swapped == 2


def test_a_near_tie_at_the_top_k_cut_is_excused_but_not_elsewhere(ref: list[np.ndarray]) -> None:
    base = _copy(ref)
    low = base[1][-1, 0]
    ours = _copy(base)
    ours[1][-1] = [low + 3e-5, 40.0, 1.0, 0.0, 1.8, 4.5, 1.5, 0.3]  # another box took the slot
    a = compare_boxes(ours, base)
    assert a.ok(), a.failures()
    assert a.at_cut == 1
    wrong_yaw = _copy(base)  # the same box at the cut with a wrong heading is not a tie
    wrong_yaw[1][-1, 7] += 1.0
    assert not compare_boxes(wrong_yaw, base).ok()
    ours[1][0] = ours[1][-1]  # and a box replaced at the top is never excused
    ours[1][0, 0] = base[1][0, 0]
    assert not compare_boxes(ours, base).ok()


def test_nan_fails(ref: list[np.ndarray]) -> None:
    ours = _copy(ref)
    ours[0][0, 4] = np.nan
    a = compare_boxes(ours, ref)
    assert not a.ok() and any("size" in f for f in a.failures())


def test_tolerance_is_honoured(ref: list[np.ndarray]) -> None:
    ours = _copy(ref)
    ours[0][:, 1] += 0.5  # every centre 0.5 m off
    assert not compare_boxes(ours, ref).ok()
    assert compare_boxes(ours, ref, BoxTolerance(centre_m=0.6)).ok()


@pytest.mark.parametrize(
    ("ours", "ref"),
    [([], []), ([np.zeros((2, 8))], []), ([np.zeros((2, 7))], [np.zeros((2, 7))])],
)
def test_bad_shapes_are_refused(ours: list[np.ndarray], ref: list[np.ndarray]) -> None:
    with pytest.raises(ExportError):
        compare_boxes(ours, ref)


def test_the_export_refuses_a_graph_whose_sizes_differ(
    ckpt_r: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Fault injection: the reference's first box 10 m longer; nothing may be written."""
    real = exporter_mod.source_boxes

    def longer(*args: object) -> np.ndarray:
        boxes = real(*args).copy()  # type: ignore[arg-type]
        boxes[np.argmax(boxes[:, 0]), 5] += 10.0
        return boxes

    monkeypatch.setattr(exporter_mod, "source_boxes", longer)
    with pytest.raises(ExportError, match=r"disagrees with PyTorch .*max size diff 10"):
        run_export(ExportConfig(ckpt_r, tmp_path / "exp", verify_frames=1, ap_frames=1))
    assert list(tmp_path.iterdir()) == []
