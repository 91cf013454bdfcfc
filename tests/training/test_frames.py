"""The frame cache: a round trip to disk, and no stale reuse when the data changes."""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from deeperradar.hwconfig import load_profile
from deeperradar.hwconfig.errors import DataError
from deeperradar.training import frames
from deeperradar.training.detector.grid import PolarGrid
from deeperradar.training.frames import build_frames, load_frames

MINI = load_profile("mini")
GRID = PolarGrid.for_profile(MINI, 2)


@dataclass
class _Item:
    adc: np.ndarray
    image: np.ndarray
    lidar_grid: np.ndarray
    boxes: np.ndarray
    ignore: np.ndarray | None = None


class _Frames:
    """A tiny map-style dataset with the Sample fields the cache reads (ignore flags when
    ``flagged``: frame i has i + 1 boxes, the second of each frame flagged)."""

    def __init__(self, value: float, n: int = 3, flagged: bool = False) -> None:
        self.value, self.n, self.flagged = value, n, flagged

    def __len__(self) -> int:
        return self.n

    def __getitem__(self, i: int) -> _Item:
        rng = np.random.default_rng([i, int(self.value * 10)])
        adc = (rng.standard_normal((64, 128, 16)) * self.value).astype(np.complex64)
        box = np.array([[10.0 + 5 * i, 1.0, 0.8, 1.9, 4.5, 1.6, 0.2]], np.float32)
        image, grid = np.zeros((128, 256, 3), np.uint8), np.zeros((4, 64, 128), np.float32)
        if not self.flagged:
            return _Item(adc, image, grid, box)
        boxes = np.concatenate([box + [0, 6.0 * k, 0, 0, 0, 0, 0] for k in range(i + 1)])
        return _Item(adc, image, grid, boxes, np.arange(i + 1) == 1)


def test_cache_round_trip_and_fingerprint(tmp_path: Path) -> None:
    built = build_frames(_Frames(1.0), MINI, GRID, {"what": "test"}, tmp_path)
    again = build_frames(_Frames(1.0), MINI, GRID, {"what": "test"}, tmp_path)
    assert built.meta["key"] == again.meta["key"]
    np.testing.assert_array_equal(built.rd, again.rd)
    assert [b.tolist() for b in built.boxes] == [b.tolist() for b in again.boxes]
    assert built.rd.shape == (3, 64, 128, 16) and built.regmask.sum() == 3  # (F, C, N, R)
    # same description, different content (a changed simulator): a new cache entry
    changed = build_frames(_Frames(2.0), MINI, GRID, {"what": "test"}, tmp_path)
    assert changed.meta["key"] != built.meta["key"]
    assert not np.array_equal(changed.rd, built.rd)
    assert len(list(tmp_path.glob("frames-*"))) == 2


def test_cache_round_trips_the_ignore_flags(tmp_path: Path) -> None:
    built = build_frames(_Frames(1.0, flagged=True), MINI, GRID, {"what": "t"}, tmp_path)
    assert built.meta["ignore_flags"] is True
    expected = [[False], [False, True], [False, True, False]]
    assert [f.tolist() for f in built.ignore] == expected
    # read back from disk alone, and again through the cache hit
    (entry,) = tmp_path.glob("frames-*")
    assert [f.tolist() for f in load_frames(entry).ignore] == expected
    again = build_frames(_Frames(1.0, flagged=True), MINI, GRID, {"what": "t"}, tmp_path)
    assert [f.tolist() for f in again.ignore] == expected
    assert [len(b) for b in again.boxes] == [1, 2, 3]
    # the same frames with and without flags never share an entry
    plain = build_frames(_Frames(1.0), MINI, GRID, {"what": "t"}, tmp_path)
    assert plain.meta["key"] != built.meta["key"] and plain.meta["ignore_flags"] is False
    assert [f.tolist() for f in plain.ignore] == [[False]] * 3  # no flags: none ignored


def test_a_cache_without_flags_is_refused_not_misread(tmp_path: Path) -> None:
    build_frames(_Frames(1.0, flagged=True), MINI, GRID, {"what": "t"}, tmp_path)
    (entry,) = tmp_path.glob("frames-*")
    with np.load(entry / "boxes.npz") as z:
        np.savez(entry / "boxes.npz", boxes=z["boxes"], offsets=z["offsets"])  # version 1
    with pytest.raises(DataError, match="unreadable"):
        load_frames(entry)


def test_cache_build_says_its_progress_and_size(
    tmp_path: Path, caplog: pytest.LogCaptureFixture, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(frames, "PROGRESS_CHUNK", 2)  # a line per 2 frames of the 5
    caplog.set_level(logging.INFO, logger="deeperradar.training.frames")
    build_frames(_Frames(1.0, n=5), MINI, GRID, {"what": "test"}, tmp_path)
    said = [r.getMessage() for r in caplog.records]
    progress = [m for m in said if m.startswith("frame cache: ")]
    assert [m.split(" frames")[0] for m in progress] == [
        "frame cache: 2/5",
        "frame cache: 4/5",
        "frame cache: 5/5",
    ]
    size = sum(f.stat().st_size for f in next(tmp_path.glob("frames-*")).iterdir())
    built = [m for m in said if m.startswith("frame cache built: ")]
    assert len(built) == 1 and built[0].endswith(f"(5 frames, {size / 1e6:.0f} MB)"), built
    caplog.clear()
    build_frames(_Frames(1.0, n=5), MINI, GRID, {"what": "test"}, tmp_path)
    said = [r.getMessage() for r in caplog.records]
    assert said == [built[0].replace("built", "reused")]  # no simulation, the size again
