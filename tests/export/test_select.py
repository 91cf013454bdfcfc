"""Receiver choice for the export (the hard mask the deploy graph folds in)."""

from __future__ import annotations

import pytest
import torch

from deeperradar.export.select import choose_rx, parse_rx_list
from deeperradar.hwconfig import load_profile
from deeperradar.hwconfig.errors import ConfigError
from deeperradar.hwconfig.geometry import rx_positions_m
from deeperradar.training.mimo import MimoConfig, MimoDesign


def _design(mode: str = "budget", n_active: float | None = None) -> MimoDesign:
    p = load_profile("mini")
    mimo = MimoDesign(list(rx_positions_m(p)[:, 0]), MimoConfig(mode=mode, n_active=n_active))
    with torch.no_grad():
        mimo.log_alpha.copy_(torch.tensor([float(v) for v in range(16)]) * 0.1)  # Rx 15 best
        mimo.log_alpha[3] = 5.0
    return mimo


def test_budget_top_n_and_explicit() -> None:
    mimo = _design("budget", 6.4)  # round(6.4) = 6 at deployment
    budget = choose_rx(mimo)
    assert budget.how == "budget" and budget.rx == (3, 11, 12, 13, 14, 15)
    assert budget.rx == tuple(mimo.selected_rx())
    top = choose_rx(mimo, n_r=3)
    assert top.how == "top-n" and top.rx == (3, 14, 15) and top.scores is not None
    assert choose_rx(mimo, n_r=16).rx == tuple(range(16))
    assert choose_rx(mimo, rx=[9, 2, 5]).rx == (2, 5, 9)


def test_ties_go_to_the_lower_index() -> None:
    mimo = _design("learned", 4)
    with torch.no_grad():
        mimo.log_alpha.zero_()
    assert choose_rx(mimo, n_r=4).rx == (0, 1, 2, 3)


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"n_r": 1}, "n_R must be in 2..16"),
        ({"n_r": 17}, "n_R must be in 2..16"),
        ({"rx": [4]}, "n_R must be in 2..16"),
        ({"rx": [1, 4, 4]}, r"Rx \[4\] listed more than once"),
        ({"rx": [1, 16]}, r"unknown Rx \[16\]"),
        ({"rx": [-1, 2]}, r"unknown Rx \[-1\]"),
        ({"rx": [0, 1], "n_r": 2}, "not both"),
    ],
)
def test_bad_choices_are_refused(kwargs: dict[str, object], message: str) -> None:
    with pytest.raises(ConfigError, match=message):
        choose_rx(_design(), **kwargs)  # type: ignore[arg-type]


def test_heuristic_layout_has_no_scores_to_rank() -> None:
    mimo = _design("heuristic", 5)
    assert choose_rx(mimo).rx == tuple(mimo.layout or ())
    with pytest.raises(ConfigError, match="no learned scores"):
        choose_rx(mimo, n_r=4)


def test_parse_rx_list() -> None:
    assert parse_rx_list("0, 3,7") == [0, 3, 7]
    with pytest.raises(ConfigError, match="comma-separated"):
        parse_rx_list("0;3")
