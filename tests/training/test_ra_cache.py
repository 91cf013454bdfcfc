"""The RA-map cache: only fixed masks are cached, a cached map is the front-end's own output,
and a run that reads the cache trains as one that runs the front-end every step."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from deeperradar.hwconfig.profile import load_profile
from deeperradar.training.cli_train import main as train_main
from deeperradar.training.config import DataConfig, TrainConfig
from deeperradar.training.detector import DetectorConfig
from deeperradar.training.mimo import MimoConfig
from deeperradar.training.model import DeeperRadarModel, ModelConfig
from deeperradar.training.ra_cache import RaMapCache, fixed_masks
from deeperradar.training.selection import frames_for

TINY = ["--n-train", "8", "--n-test", "4", "--width", "8", "--batch-size", "2", "--quiet"]


def _model(stack: str = "R", **mimo: object) -> DeeperRadarModel:
    cfg = ModelConfig(detector=DetectorConfig(stack=stack, width=8), mimo=MimoConfig(**mimo))  # type: ignore[arg-type]
    return DeeperRadarModel(load_profile("mini"), cfg)


def test_only_fixed_masks_are_cached() -> None:
    heuristic = _model(mode="heuristic", n_active=3)
    assert fixed_masks(heuristic) == (tuple(heuristic.mimo.selected_rx()), None)
    learned = _model(mode="learned", n_active=3)
    assert fixed_masks(learned) is None  # a random sample every step
    learned.mimo.deployed = True  # the recipe's hard phase
    assert fixed_masks(learned) == (tuple(learned.mimo.selected_rx()), None)
    assert fixed_masks(_model(stack="C", mode="heuristic", n_active=3)) is None


@pytest.fixture(scope="module")
def frames(tmp_path_factory: pytest.TempPathFactory):  # type: ignore[no-untyped-def]
    cfg = TrainConfig(data=DataConfig(n_train=8, n_test=0), steps=1, batch_size=2)
    return frames_for(cfg, load_profile("mini"), "train", tmp_path_factory.mktemp("frames"))


def test_a_cached_map_is_the_front_end_output_of_its_frame(frames) -> None:  # type: ignore[no-untyped-def]
    model = _model(mode="heuristic", n_active=5)
    cache = RaMapCache(frames, chunk=4)
    got = cache.lookup(model, [5, 1, 6, 2], torch.device("cpu"))
    assert got is not None and cache.builds == 1
    mask = model.mimo.hard_mask()[None]
    with torch.no_grad():  # the same chunks the cache ran: bit for bit the same output
        want = torch.cat(
            [
                model.radar_input_rd(
                    torch.from_numpy(np.array(frames.rd[lo : lo + 4])), mask.expand(4, -1)
                )
                for lo in (0, 4)
            ]
        )
    assert torch.equal(got, want[[1, 2, 5, 6]])  # ascending frame order, as to_tensors reads
    assert cache.lookup(model, [0], torch.device("cpu")) is not None and cache.builds == 1
    model.mimo.layout = (0, 1, 2, 3, 4)  # another fixed mask: the cache is rebuilt for it
    again = cache.lookup(model, [1], torch.device("cpu"))
    assert cache.builds == 2 and again is not None and not torch.equal(again[0], got[0])


def _records(out: Path) -> list[dict[str, object]]:
    return [json.loads(ln) for ln in (out / "metrics.jsonl").read_text().splitlines()]


def _losses(out: Path) -> list[float]:
    return [float(r["loss"]) for r in _records(out)]  # type: ignore[arg-type]


def test_a_cached_run_trains_as_an_uncached_one(tmp_path: Path) -> None:
    cache = tmp_path / "frames"
    args = [*TINY, "--stack", "R+C", "--mode", "heuristic", "--n-r", "3", "--steps", "3"]
    args += ["--log-every", "1", "--cache-dir", str(cache)]
    assert train_main([*args, "--out", str(tmp_path / "cached")]) == 0
    assert train_main([*args, "--out", str(tmp_path / "plain"), "--no-ra-cache"]) == 0
    recs = [
        json.loads(ln) for ln in (tmp_path / "cached" / "metrics.jsonl").read_text().splitlines()
    ]
    assert [r["ra_cached"] for r in recs] == [True] * 3
    plain = [
        json.loads(ln) for ln in (tmp_path / "plain" / "metrics.jsonl").read_text().splitlines()
    ]
    assert [r["ra_cached"] for r in plain] == [False] * 3
    # The two read the same RA maps up to the batched GEMMs' float32 round-off (the cache ran
    # the front-end on chunks of 32 frames, the plain run on the step's 2): relative 1e-5 on
    # the loss is ~100 float32 ulps, far above that round-off and far below a step's change.
    torch.testing.assert_close(
        torch.tensor(_losses(tmp_path / "cached")),
        torch.tensor(_losses(tmp_path / "plain")),
        rtol=1e-5,
        atol=0.0,
    )
    first, last = _losses(tmp_path / "plain")[0], _losses(tmp_path / "plain")[-1]
    assert abs(first - last) > 1e-3 * abs(first)  # the bound is far below a step's change


def test_a_learned_run_reads_the_cache_in_its_hard_phase_only(tmp_path: Path) -> None:
    out = tmp_path / "run"
    args = [*TINY, "--stack", "R", "--mode", "learned", "--n-r", "3", "--steps", "6"]
    args += ["--log-every", "1", "--mimo-warmup", "2", "--hard-steps", "2"]
    assert train_main([*args, "--out", str(out), "--cache-dir", str(tmp_path / "frames")]) == 0
    assert [(r["phase"], r["ra_cached"]) for r in _records(out)] == [
        ("warmup", False), ("warmup", False), ("learn", False), ("learn", False),
        ("hard", True), ("hard", True),
    ]  # fmt: skip
