"""Rescoring an old dump: the simulator's ignore flags regenerated for each dumped frame.

The dump is written as the receiver experiment writes its own (gzip JSON lines, boxes rounded
to millimetres, no flags, frame id = index in the split) and named by a run record with its
training config beside it.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from deeperradar.hwconfig.errors import ConfigError, DataError
from deeperradar.training.data import SyntheticDataset
from deeperradar.training.eval.cli_rescore import main as rescore_main
from deeperradar.training.eval.preds import (
    FramePredictions,
    ap_from_dump,
    read_predictions,
    write_predictions,
)
from deeperradar.training.eval.rescore import DumpDataset, attach_ignore, dataset_from_json

SEED, N = 0, 5
RUN = {"config": {"profile": "mini", "data": {"data_seed": SEED, "source": "synthetic"}}}


@pytest.fixture(scope="module")
def dataset() -> SyntheticDataset:
    return SyntheticDataset("mini", "test", seed=SEED, size=N)


@pytest.fixture()
def old_dump(dataset: SyntheticDataset, tmp_path: Path) -> Path:
    """Frames 0..N-1: ground truth rounded to 3 decimals, a perfect prediction of every car
    some sensor sees (none of the hidden ones), no ignore flags."""
    frames = []
    for i in range(N):
        boxes, hidden = dataset.labels(i)
        gt = np.round(boxes.astype(np.float64), 3)
        pred = np.column_stack([np.full(len(gt), 0.9), gt])[~hidden]
        frames.append(FramePredictions(i, pred, gt))
    path = tmp_path / "test.jsonl.gz"
    write_predictions(path, frames)
    return path


def test_labels_are_the_samples_boxes_and_flags(dataset: SyntheticDataset) -> None:
    flagged = 0
    for i in (0, 1, 4):
        boxes, ignore = dataset.labels(i)
        sample = dataset[i]
        np.testing.assert_array_equal(boxes, sample.boxes)
        assert sample.ignore is not None
        np.testing.assert_array_equal(ignore, sample.ignore)
        flagged += int(ignore.sum())
    assert flagged > 0  # the frames checked hold hidden cars


def test_cli_rescores_an_old_dump(
    old_dump: Path, dataset: SyntheticDataset, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    spec, out = tmp_path / "run.json", tmp_path / "flagged.jsonl.gz"
    spec.write_text(json.dumps(RUN))
    assert (
        rescore_main([str(old_dump), "--out", str(out), "--spec", str(spec), "--split", "test"])
        == 0
    )
    report = json.loads(capsys.readouterr().out)
    frames = read_predictions(out)
    assert [f.frame for f in frames] == list(range(N))
    hidden = 0
    for f in frames:
        assert f.ignore is not None
        np.testing.assert_array_equal(f.ignore, dataset[int(f.frame)].ignore)
        hidden += int(f.ignore.sum())
    assert hidden > 0
    # DontCare: every counted car found, nothing else predicted; the old protocol misses the
    # hidden ones, exactly as the dump without flags scores
    assert report["dontcare"]["ap3d"] == pytest.approx(100.0)
    assert report["dontcare"]["n_ignored"] == hidden
    old = ap_from_dump(old_dump)
    for mode in ("dontcare", "miss"):
        again = ap_from_dump(out, ignored=mode)
        assert again["ap3d"] == report[mode]["ap3d"]
    assert report["miss"]["ap3d"] == old["ap3d"] < 100.0
    assert report["miss"]["n_gt"] == old["n_gt"] == report["dontcare"]["n_gt"] + hidden


def test_a_dump_of_other_frames_is_refused(
    old_dump: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "out.jsonl"
    args = [str(old_dump), "--out", str(out), "--profile", "mini", "--split", "test"]
    assert rescore_main([*args, "--seed", str(SEED + 1)]) == 2
    assert "not the" in capsys.readouterr().err and not out.exists()
    assert rescore_main([*args, "--seed", str(SEED), "--preset", "highway"]) == 2
    assert "wrong dataset spec" in capsys.readouterr().err and not out.exists()
    assert rescore_main([*args[:-2], "--seed", "0"]) == 2  # no split
    assert "lacks ['split']" in capsys.readouterr().err


def test_string_ids_and_flagged_dumps_are_refused(tmp_path: Path) -> None:
    frame = FramePredictions("a", np.zeros((0, 8)), np.zeros((0, 7)))
    with pytest.raises(DataError, match="dataset indices"):
        attach_ignore([frame], DumpDataset("mini", "test", 0))
    flagged = tmp_path / "f.jsonl"
    write_predictions(
        flagged, [FramePredictions(0, np.zeros((0, 8)), np.zeros((0, 7)), np.zeros(0, bool))]
    )
    code = rescore_main(
        [str(flagged), "--out", str(tmp_path / "o.jsonl"), "--profile", "mini"]
        + ["--seed", "0", "--split", "test"]
    )
    assert code == 2  # already carries flags


def test_spec_forms() -> None:
    flat = {"profile": "mini", "split": "val", "seed": 3, "preset": "highway"}
    assert dataset_from_json(flat) == DumpDataset("mini", "val", 3, "highway")
    assert dataset_from_json({"dataset": flat, "ap3d": 1.0}) == dataset_from_json(flat)
    assert dataset_from_json(RUN, split="test") == DumpDataset("mini", "test", SEED)
    with pytest.raises(ConfigError, match="unknown dataset spec fields"):
        dataset_from_json({**flat, "size": 4})
    with pytest.raises(ConfigError, match="preset"):
        dataset_from_json({**flat, "preset": "rainy"})
