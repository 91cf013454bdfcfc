"""Experiment provenance and paired statistics: known answers and a real git checkout."""

from __future__ import annotations

import json
import math
import os
import subprocess
from pathlib import Path

import numpy as np
import pytest

from deeperradar.hwconfig.errors import ConfigError
from deeperradar.training.provenance import (
    git_state,
    paired_differences,
    provenance,
    summarise,
    t_quantile_975,
)


def _git(cwd: Path, *args: str) -> str:
    cmd = ["git", "-c", "user.name=t", "-c", "user.email=t@t", *args]
    return subprocess.run(cmd, cwd=cwd, check=True, capture_output=True, text=True).stdout


def test_paired_differences_known_answer() -> None:
    # d = (2, 3, 0): mean 5/3, sample std sqrt(7/3), t_{0.975, 2} = 4.302653 (tables)
    out = paired_differences([3.0, 5.0, 4.0], [1.0, 2.0, 4.0])
    assert out["diffs"] == [2.0, 3.0, 0.0]
    assert out["mean"] == pytest.approx(5 / 3)
    assert out["std"] == pytest.approx(math.sqrt(7 / 3))
    assert out["n"] == 3
    half = 4.302653 * math.sqrt(7 / 3) / math.sqrt(3)
    assert out["ci95"] == pytest.approx([5 / 3 - half, 5 / 3 + half], abs=1e-5)
    assert (out["wins"], out["ties"], out["losses"]) == (2, 1, 0)
    assert out["verdict"] == "not resolved"  # the interval spans 0


def test_paired_differences_resolved_both_ways_and_ties() -> None:
    up = paired_differences([1.1, 2.2, 3.05, 4.1], [1.0, 2.0, 3.0, 4.0])
    assert up["ci95"][0] > 0 and up["verdict"] == "a > b"
    down = paired_differences([1.0, 2.0, 3.0, 4.0], [1.1, 2.2, 3.05, 4.1])
    assert down["ci95"][1] < 0 and down["verdict"] == "a < b"
    assert (down["wins"], down["ties"], down["losses"]) == (0, 0, 4)
    tol = paired_differences([1.0, 2.0, 3.0], [1.01, 2.5, 2.99], tie_tol=0.02)
    assert (tol["wins"], tol["ties"], tol["losses"]) == (0, 2, 1)


def test_t_quantile_matches_tables() -> None:
    for dof, q in [(1, 12.7062), (2, 4.30265), (4, 2.77645), (9, 2.26216), (30, 2.04227)]:
        assert t_quantile_975(dof) == pytest.approx(q, abs=1e-4)


def test_paired_differences_single_pair_has_no_interval() -> None:
    out = paired_differences([2.0], [1.5])
    assert out["mean"] == 0.5 and out["std"] == 0.0 and out["ci95"] is None
    assert out["verdict"] == "not resolved" and out["wins"] == 1


@pytest.mark.parametrize(
    "a, b",
    [([1.0, 2.0], [1.0]), ([], []), ([1.0, np.inf], [1.0, 2.0]), ([[1.0]], [[1.0]])],
)
def test_paired_differences_bad_input(a: list[float], b: list[float]) -> None:
    with pytest.raises(ConfigError):
        paired_differences(a, b)


def test_summarise() -> None:
    s = summarise([1.0, 2.0, 4.0])
    assert s["mean"] == pytest.approx(7 / 3) and s["n"] == 3
    assert s["std"] == pytest.approx(np.std([1.0, 2.0, 4.0], ddof=1))
    assert summarise([5.0]) == {"mean": 5.0, "std": 0.0, "n": 1}
    assert summarise([math.inf, math.inf]) == {"mean": math.inf, "std": 0.0, "n": 2}
    with pytest.raises(ConfigError):
        summarise([])
    with pytest.raises(ConfigError):
        summarise([1.0, math.nan])


def test_provenance_of_this_checkout(monkeypatch: pytest.MonkeyPatch) -> None:
    import torch

    monkeypatch.setenv("OMP_NUM_THREADS", "1")
    monkeypatch.delenv("MKL_NUM_THREADS", raising=False)
    p = provenance()
    json.dumps(p)  # JSON-able as written into results.json
    here = Path(__file__).parent
    assert p["commit"] == _git(here, "rev-parse", "HEAD").strip()
    assert isinstance(p["dirty"], bool)
    assert p["versions"]["numpy"] == np.__version__
    assert p["versions"]["torch"] == torch.__version__
    assert p["logical_cores"] == os.cpu_count()
    assert p["torch_threads"] == torch.get_num_threads()
    assert p["thread_env"]["OMP_NUM_THREADS"] == "1"
    assert p["thread_env"]["MKL_NUM_THREADS"] is None
    assert p["cpu_model"] and p["python"].count(".") == 2


def test_git_state_dirty_flag_and_no_checkout(tmp_path: Path) -> None:
    repo = tmp_path / "repo"
    repo.mkdir()
    _git(repo, "init", "-q")
    (repo / "a.txt").write_text("one\n")
    _git(repo, "add", "a.txt")
    _git(repo, "commit", "-q", "-m", "one")
    clean = git_state(repo)
    assert clean["commit"] == _git(repo, "rev-parse", "HEAD").strip() and clean["dirty"] is False
    (repo / "a.txt").write_text("two\n")
    (repo / "untracked.txt").write_text("not counted\n")
    dirty = git_state(repo / "a.txt")
    assert dirty["dirty"] is True and dirty["dirty_files"] == ["a.txt"]
    lone = tmp_path / "lone"
    lone.mkdir()
    assert git_state(lone) == {"commit": None, "dirty": None, "dirty_files": None, "git_dir": None}
