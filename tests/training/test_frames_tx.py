"""Frames simulated with a Tx subset: the deployed radar's data for a Tx-subset model."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from deeperradar.hwconfig import load_profile
from deeperradar.hwconfig.errors import ConfigError, DataError
from deeperradar.hwconfig.physics import simulate_adc
from deeperradar.training.config import DataConfig, TrainConfig
from deeperradar.training.data import SyntheticDataset
from deeperradar.training.data.radar_scene import scene_scatterers
from deeperradar.training.detector import DetectorConfig
from deeperradar.training.mimo import MimoConfig
from deeperradar.training.model import DeeperRadarModel, ModelConfig
from deeperradar.training.predict import evaluate_model, predict, transmitted_tx
from deeperradar.training.selection import frames_for

MINI = load_profile("mini")
TX = [0, 3, 7]
SIZE = 2


def _config(model: ModelConfig | None = None) -> TrainConfig:
    return TrainConfig(
        model=model or ModelConfig(detector=DetectorConfig(stack="R", width=8)),
        data=DataConfig(n_train=SIZE, n_test=SIZE),
        batch_size=SIZE,
    )


def test_a_tx_subset_changes_only_the_radar_by_the_silent_tx_echoes() -> None:
    every = SyntheticDataset(MINI, "test", seed=0, size=SIZE)
    some = SyntheticDataset(MINI, "test", seed=0, size=SIZE, tx=TX)
    for i in range(SIZE):
        a, b = every[i], some[i]
        for field in ("image", "lidar_points", "lidar_grid", "boxes", "velocity", "ignore"):
            np.testing.assert_array_equal(getattr(a, field), getattr(b, field), err_msg=field)
        assert a.saturated == b.saturated == 0
        # Same scatterers, same noise: the difference is the silent Tx's echoes alone (up to
        # the int16 rounding of each frame, at most half a count on I and on Q).
        rng_layout, rng_radar, _, _ = every._streams(i)
        scene = every._scene(rng_layout, i)
        cfg = every.config
        scat = scene_scatterers(scene, MINI, rng_radar, cfg.radar_config(), cfg.weather)
        silent = [t for t in range(MINI.n_tx) if t not in TX]
        echoes = simulate_adc(MINI, scat, tx=silent, errors=every.array_errors)
        assert float(np.abs(echoes).max()) > 100.0  # the silent Tx carry real signal
        np.testing.assert_allclose(a.adc - b.adc, echoes, rtol=0, atol=1.5)


def test_frames_for_names_the_tx_in_meta_and_cache(tmp_path: Path) -> None:
    cfg = _config()
    every = frames_for(cfg, MINI, "test", tmp_path)
    some = frames_for(cfg, MINI, "test", tmp_path, tx=TX)
    assert "tx" not in every.meta and some.meta["tx"] == TX
    assert some.meta["key"] != every.meta["key"]
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(
        f"frames-{k}" for k in (every.meta["key"], some.meta["key"])
    )
    for name in ("image", "lidar", "heat", "reg", "regmask"):
        np.testing.assert_array_equal(getattr(every, name), getattr(some, name), err_msg=name)
    assert not np.allclose(every.rd, some.rd)
    # every Tx listed is the all-Tx radar: the same cache entry as tx=None
    full = frames_for(cfg, MINI, "test", tmp_path, tx=list(range(MINI.n_tx)))
    assert full.meta["key"] == every.meta["key"] and "tx" not in full.meta
    assert every.meta["fingerprint"] != some.meta["fingerprint"]


def test_frames_for_refuses_bad_tx_sets_and_recordings(tmp_path: Path) -> None:
    cfg = _config()
    with pytest.raises(ConfigError, match="repeats"):
        frames_for(cfg, MINI, "test", tmp_path, tx=[0, 4])
    with pytest.raises(ConfigError, match="ascending"):
        frames_for(cfg, MINI, "test", tmp_path, tx=[7, 3, 0])
    radial = TrainConfig(
        data=DataConfig(source="radial", radial_root="nowhere", radial_labels="none.csv"),
        batch_size=1,
    )
    with pytest.raises(ConfigError, match="RADIal's recordings had every Tx"):
        frames_for(radial, MINI, "test", tmp_path, tx=TX)
    assert not list(tmp_path.iterdir())  # nothing built or read


def test_a_tx_design_model_evaluates_on_frames_of_its_own_tx(tmp_path: Path) -> None:
    model_cfg = ModelConfig(
        detector=DetectorConfig(stack="R", width=8),
        mimo_tx=MimoConfig(mode="learned", n_active=3, kappa_min=1.0),
    )
    model = DeeperRadarModel(MINI, model_cfg).eval()
    kept = model.selected_tx()
    assert len(kept) == 3
    cfg = _config(model_cfg)
    own = frames_for(cfg, MINI, "test", tmp_path, tx=kept)
    metrics, preds = evaluate_model(model, own)
    assert metrics["n_frames"] == SIZE and len(preds) == SIZE
    assert all(p.shape[1] == 8 and np.isfinite(p).all() for p in preds)
    # they are decoded as the deployed radar's (the gap its silent Tx leave); the all-Tx
    # training frames with the training decoding
    assert transmitted_tx(model, own) == kept
    assert transmitted_tx(model, frames_for(cfg, MINI, "test", tmp_path)) is None
    # frames of another Tx set are refused, for this model and for one without a Tx design
    other = [t for t in (1, 2, 5, 8) if t not in kept][:3]
    wrong = frames_for(cfg, MINI, "test", tmp_path, tx=other)
    with pytest.raises(DataError, match="its own Tx set"):
        evaluate_model(model, wrong)
    plain = DeeperRadarModel(MINI, ModelConfig(detector=DetectorConfig(stack="R", width=8)))
    with pytest.raises(DataError, match=r"model runs Tx \[0, 1, 2"):
        predict(plain.eval(), own)
