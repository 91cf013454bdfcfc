"""The Q1 experiment driver end to end on a tiny setting: provenance, paired stats, resume."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from deeperradar.training.experiments import recon_vs_nrx
from deeperradar.training.provenance import paired_differences


def _argv(tmp_path: Path, *extra: str) -> list[str]:
    return ["--n-r", "3", "16", "--seeds", "0", "1", "--lambdas", "1e-4", "--variants", "st",
            "--steps", "2", "--batch", "2", "--n-train", "4", "--n-test", "2", "--source",
            "points", "--unet-base", "4", "--workers", "1", "--out", str(tmp_path / "out"),
            "--runs-dir", str(tmp_path / "runs"), *extra]  # fmt: skip


def test_experiment_records_provenance_pairs_seeds_and_resumes(tmp_path: Path) -> None:
    assert recon_vs_nrx.main(_argv(tmp_path)) == 0
    out = tmp_path / "out"
    blob = json.loads((out / "results.json").read_text())
    # 2 seeds x (3 heuristic + 1 learned at n_R = 3, 1 full-array run, 1 budget run)
    assert len(blob["runs"]) == 12
    prov = blob["meta"]["provenance"]
    assert len(prov) == 1 and len(prov[0]["commit"]) == 40 and prov[0]["run_torch_threads"] == 1
    assert prov[0]["data_fingerprint"] == blob["meta"]["data_fingerprint"]
    row = next(r for r in blob["summary"]["table"] if r["n_r"] == 3)
    paired = row["learned_st_paired"]
    learned = {r["seed"]: r["metrics"]["psnr"] for r in blob["runs"]
               if r["kind"] == "learned_st" and r["n_r"] == 3}  # fmt: skip
    heur = {s: np.mean([r["metrics"]["psnr"] for r in blob["runs"] if r["kind"] == "heuristic"
                        and r["n_r"] == 3 and r["seed"] == s]) for s in (0, 1)}  # fmt: skip
    want = paired_differences([learned[0], learned[1]], [heur[0], heur[1]])
    assert paired["seeds"] == [0, 1] and paired["n"] == 2
    assert paired["diffs"] == pytest.approx(want["diffs"])
    assert paired["ci95"] == pytest.approx(want["ci95"])
    md = (out / "results.md").read_text()
    assert "Paired per seed" in md and prov[0]["commit"] in md
    assert (out / "psnr_vs_nrx.png").stat().st_size > 0

    # a kill after a run finished but before results.json was rewritten: --resume takes the
    # finished run from its directory and trains nothing again
    lost = blob["runs"].pop()
    (out / "results.json").write_text(json.dumps(blob))
    mtime = (tmp_path / "runs" / lost["tag"] / "metrics.json").stat().st_mtime_ns
    assert recon_vs_nrx.main(_argv(tmp_path, "--resume")) == 0
    again = json.loads((out / "results.json").read_text())
    assert len(again["runs"]) == 12 and len(again["meta"]["provenance"]) == 2
    assert (tmp_path / "runs" / lost["tag"] / "metrics.json").stat().st_mtime_ns == mtime
    back = next(r for r in again["runs"] if r["tag"] == lost["tag"])
    assert back["metrics"]["psnr"] == lost["metrics"]["psnr"]


def test_resume_refuses_runs_on_other_frames(tmp_path: Path) -> None:
    out = tmp_path / "out"
    out.mkdir()
    stale = {"kind": "heuristic", "n_rx": 3, "seed": 0, "layout": 0, "tag": "x",
             "metrics": {"data_fingerprint": "0123456789", "psnr": 20.0}}  # fmt: skip
    (out / "results.json").write_text(json.dumps({"meta": {}, "runs": [stale]}))
    assert recon_vs_nrx.main(_argv(tmp_path, "--resume")) == 2
