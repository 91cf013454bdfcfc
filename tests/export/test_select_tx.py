"""Transmitter choice for the export: the Tx design's deploy mask, top-N decodable, or a list."""

from __future__ import annotations

import pytest
import torch

from deeperradar.export.select import choose_tx, parse_rx_list
from deeperradar.hwconfig import load_profile
from deeperradar.hwconfig.ddm_code import is_decodable, max_velocity_mps
from deeperradar.hwconfig.errors import ConfigError
from deeperradar.training.mimo import MimoConfig, MimoDesign
from deeperradar.training.model import DeeperRadarModel, ModelConfig

MINI = load_profile("mini")


def _design(mode: str = "learned", n_active: float | None = 3) -> MimoDesign:
    cfg = ModelConfig(mimo_tx=MimoConfig(mode=mode, n_active=n_active, kappa_min=1.0))
    mimo_tx = DeeperRadarModel(MINI, cfg).mimo_tx
    assert mimo_tx is not None
    if mimo_tx.learned:
        with torch.no_grad():  # Tx0 and Tx4 best, but together their slots repeat
            mimo_tx.log_alpha.copy_(torch.tensor([5.0, 0, 0, 0, 4.0, 0, 0, 3.0, 0, 0, 1.0, 0]))
    return mimo_tx.eval()


def test_without_a_tx_design_every_tx_transmits() -> None:
    choice = choose_tx(None, MINI)
    assert choice.tx == tuple(range(12)) and choice.how == "all" and choice.scores is None
    assert choice.max_velocity_mps == pytest.approx(MINI.max_velocity_mps)
    assert choose_tx(None, MINI, tx=[7, 0, 3]).tx == (0, 3, 7)  # a list needs no design


def test_design_mask_top_n_and_explicit() -> None:
    mimo_tx = _design("learned", 3)
    design = choose_tx(mimo_tx, MINI)
    assert design.how == "budget" and design.tx == tuple(mimo_tx.selected_rx()) == (0, 4, 7)
    assert design.scores is not None and design.scores[0] == 5.0
    # top 2 by score would be Tx0 + Tx4, a repeating pair: the next best Tx replaces Tx4
    top = choose_tx(mimo_tx, MINI, n_tx=2)
    assert top.how == "top-n" and top.tx == (0, 7) and is_decodable(MINI, top.tx)
    assert choose_tx(mimo_tx, MINI, n_tx=4).tx == (0, 4, 7, 10)
    assert choose_tx(mimo_tx, MINI, n_tx=12).tx == tuple(range(12))
    explicit = choose_tx(mimo_tx, MINI, tx=[9, 2, 5])
    assert explicit.how == "explicit" and explicit.tx == (2, 5, 9)
    assert explicit.max_velocity_mps == pytest.approx(max_velocity_mps(MINI, (2, 5, 9)))
    assert explicit.to_dict()["n_tx"] == 3 and explicit.to_dict()["tx"] == [2, 5, 9]


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"tx": [0, 4]}, r"Tx \[0, 4\] occupy DDM slots .* repeats every 8 of 16"),
        ({"n_tx": 0}, r"n_T must be in 1..12, got 0"),
        ({"n_tx": 13}, r"n_T must be in 1..12, got 13"),
        ({"tx": [1, 4, 4]}, r"Tx \[4\] listed more than once"),
        ({"tx": [0, 12]}, r"unknown Tx \[12\]"),
        ({"tx": []}, "Tx list is empty"),
        ({"tx": [0, 1], "n_tx": 2}, "not both"),
    ],
)
def test_bad_tx_choices_are_refused(kwargs: dict[str, object], message: str) -> None:
    with pytest.raises(ConfigError, match=message):
        choose_tx(_design(), MINI, **kwargs)  # type: ignore[arg-type]


def test_top_n_needs_learned_tx_scores() -> None:
    with pytest.raises(ConfigError, match="no Tx design"):
        choose_tx(None, MINI, n_tx=3)
    heuristic = _design("heuristic", 4)
    assert choose_tx(heuristic, MINI).tx == tuple(heuristic.selected_rx())
    with pytest.raises(ConfigError, match="heuristic Tx layout"):
        choose_tx(heuristic, MINI, n_tx=3)


def test_the_tx_flag_parses_like_the_rx_flag() -> None:
    assert parse_rx_list("7, 0,3", "--tx") == [7, 0, 3]
    with pytest.raises(ConfigError, match="--tx must be comma-separated"):
        parse_rx_list("0,x", "--tx")
