"""The Tx half of the design module: masks over Tx, the torch twin with a Tx subset, checkpoints."""

from __future__ import annotations

import itertools
from functools import partial

import numpy as np
import pytest
import torch

from deeperradar.hwconfig import load_profile
from deeperradar.hwconfig.ddm_code import is_decodable
from deeperradar.hwconfig.errors import ConfigError
from deeperradar.hwconfig.physics import Scatterers, simulate_adc
from deeperradar.runtime.dsp import range_azimuth, range_azimuth_masked
from deeperradar.training.frontend import RadarFrontend
from deeperradar.training.mimo import MimoConfig, MimoDesign, admissible_topk, heuristic_pool
from deeperradar.training.model import DeeperRadarModel, ModelConfig

pytestmark = pytest.mark.numeric  # float32 parity: CI reruns it with the ISA forced down

MINI = load_profile("mini")
RX = [0, 2, 5, 7, 9, 12, 15]


def _scene(seed: int = 0) -> Scatterers:
    rng = np.random.default_rng(seed)
    k = 4
    return Scatterers(
        range_m=rng.uniform(5.0, 0.9 * MINI.max_range_m, k),
        azimuth_rad=np.arcsin(rng.uniform(-0.45, 0.45, k)),
        velocity_mps=rng.uniform(-0.8, 0.8, k) * MINI.slot_velocity_mps,
        amplitude=rng.uniform(20.0, 300.0, k) * np.exp(2j * np.pi * rng.random(k)),
    )


def _close(a: np.ndarray, b: np.ndarray) -> None:
    np.testing.assert_allclose(a, b, rtol=2e-4, atol=2e-5 * float(np.abs(b).max()))


def _rx_mask() -> torch.Tensor:
    m = torch.zeros(MINI.n_rx)
    m[RX] = 1.0
    return m


@pytest.mark.parametrize("tx_mask", [[1.0] * 12, [0, 0.3, 1, 0, 0, 0.7, 1, 0, 0.5, 0, 0, 1]])
def test_soft_tx_mask_matches_numpy(tx_mask: list[float]) -> None:
    adc = simulate_adc(MINI, _scene(), noise_std=3.0, rng=np.random.default_rng(1))
    fe = RadarFrontend(MINI)
    got = fe.ra_from_rd(
        fe.range_doppler(torch.from_numpy(adc)[None]), _rx_mask(), torch.tensor(tx_mask)
    )[0]
    want = range_azimuth_masked(adc, MINI, _rx_mask().numpy(), tx_mask=np.array(tx_mask))
    _close(got.numpy(), want)


@pytest.mark.parametrize("tx", [[0, 3, 7], [2, 6, 9], [4, 5, 6, 7, 8, 11]])
def test_deployed_radar_decoding_matches_numpy(tx: list[int]) -> None:
    """Frames where only ``tx`` transmitted: the twin decodes them as the runtime does."""
    adc_all_rx = simulate_adc(MINI, _scene(2), tx=tx, noise_std=3.0, rng=np.random.default_rng(3))
    fe = RadarFrontend(MINI)
    m_tx = torch.zeros(MINI.n_tx)
    m_tx[tx] = 1.0
    rd = fe.range_doppler(torch.from_numpy(adc_all_rx)[None])
    got = fe.ra_from_rd(rd, _rx_mask(), m_tx, transmitted=tx)[0]
    want = range_azimuth(np.ascontiguousarray(adc_all_rx[:, :, RX]), MINI, rx=RX, tx=tx)
    _close(got.numpy(), want)


def test_a_repeating_tx_set_is_refused_by_the_twin() -> None:
    fe = RadarFrontend(MINI)
    rd = fe.range_doppler(torch.from_numpy(simulate_adc(MINI, _scene(), tx=[0, 4]))[None])
    with pytest.raises(ConfigError, match="repeats"):
        fe.ra_from_rd(rd, _rx_mask(), None, transmitted=[0, 4])


def test_heuristic_tx_layouts_are_all_decodable() -> None:
    ok = partial(is_decodable, MINI)
    for n in (2, 4, 6):
        pool = heuristic_pool(MINI.tx_az, n, ok)
        assert len(pool) == 9 and all(ok(lay) and len(lay) == n for lay in pool)
    # without the rule, the uniform pair of the 12 Tx positions would include a repeating one
    raw = [lay for lay in heuristic_pool(MINI.tx_az, 2) if not ok(lay)]
    assert raw == [(1, 9)]
    filtered = heuristic_pool(MINI.tx_az, 2, ok)
    assert not set(raw) & set(filtered)


def test_hard_tx_mask_skips_a_repeating_pair() -> None:
    ok = partial(is_decodable, MINI)
    scores = torch.tensor([5.0, 0, 0, 0, 4.0, 0, 0, 3.0, 0, 0, 0, 0])  # Tx0 and Tx4 repeat
    mask = admissible_topk(scores, 2, ok)
    assert torch.nonzero(mask).flatten().tolist() == [0, 7]
    assert admissible_topk(scores, 3, ok).nonzero().flatten().tolist() == [0, 4, 7]
    with pytest.raises(ConfigError, match="no admissible"):
        admissible_topk(scores, 2, lambda _s: False)


def test_every_learned_pair_is_decodable() -> None:
    ok = partial(is_decodable, MINI)
    for i, j in itertools.combinations(range(12), 2):
        scores = torch.zeros(12)
        scores[[i, j]] = torch.tensor([2.0, 1.0])
        kept = tuple(torch.nonzero(admissible_topk(scores, 2, ok)).flatten().tolist())
        assert ok(kept) and i in kept  # the best-scored Tx always stays


def test_model_with_a_tx_budget_samples_tx_masks_and_keeps_a_decodable_set() -> None:
    cfg = ModelConfig(mimo_tx=MimoConfig(mode="budget", kappa_min=1.0, lam=0.01))
    model = DeeperRadarModel(MINI, cfg)
    assert model.mimo_tx is not None
    model.train()
    m = model.tx_mask(3)
    assert m is not None and m.shape == (3, 12)
    assert float(m[0].sum().detach()) == pytest.approx(
        float(model.mimo_tx.kappa().detach()), rel=1e-4
    )
    model.eval()
    kept = model.selected_tx()
    assert is_decodable(MINI, kept) and len(kept) == model.mimo_tx.n_deploy()
    assert float(model.budget_loss()) == pytest.approx(
        float(model.mimo.budget_loss() + model.mimo_tx.budget_loss())
    )
    # the config round-trips, and a config without a Tx design means every Tx
    assert ModelConfig.from_dict(cfg.to_dict()) == cfg
    old = ModelConfig().to_dict()
    del old["mimo_tx"]
    assert ModelConfig.from_dict(old).mimo_tx is None
    assert DeeperRadarModel(MINI, ModelConfig()).selected_tx() == list(range(12))


def test_gradient_reaches_the_tx_design() -> None:
    design = MimoDesign(MINI.tx_az, MimoConfig(mode="learned", n_active=4, kappa_min=1.0))
    design.train()
    fe = RadarFrontend(MINI)
    rd = fe.range_doppler(torch.from_numpy(simulate_adc(MINI, _scene()))[None])
    ra = fe.ra_from_rd(rd, torch.ones(MINI.n_rx), design(1))
    ra.sum().backward()
    assert design.log_alpha.grad is not None and float(design.log_alpha.grad.abs().sum()) > 0
