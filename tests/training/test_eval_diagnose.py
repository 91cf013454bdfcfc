"""The substitution diagnostic names the quantity that is wrong, and leaves ghosts alone."""

from __future__ import annotations

import numpy as np
import pytest

from deeperradar.training.eval.diagnose import matched_errors, substitute, substitution_table


def _scene(seed: int = 0, n: int = 40) -> tuple[list[np.ndarray], list[np.ndarray]]:
    rng = np.random.default_rng(seed)
    gts, preds = [], []
    for _ in range(n):
        g = np.column_stack(
            [
                rng.uniform(10, 90, 3),
                rng.uniform(-10, 10, 3),
                rng.uniform(-0.5, 0.5, 3),
                np.full(3, 1.8),
                np.full(3, 4.5),
                np.full(3, 1.5),
                rng.uniform(-np.pi, np.pi, 3),
            ]
        )
        p = np.column_stack([rng.uniform(0.5, 1.0, 3), g])
        p[:, 3] += 1.2  # every box 1.2 m too high: BEV right, 3D wrong
        gts.append(g)
        preds.append(p)
    return preds, gts


def test_a_wrong_z_is_named_and_substituting_it_restores_the_ap() -> None:
    preds, gts = _scene()
    table = substitution_table(preds, gts)
    assert table["as predicted"]["apbev"] == pytest.approx(100.0)
    assert table["as predicted"]["ap3d"] < 5.0
    assert table["z"]["ap3d"] == pytest.approx(100.0)
    assert table["h"]["ap3d"] < 5.0 and table["xy"]["ap3d"] < 5.0


def test_a_ghost_keeps_its_own_values() -> None:
    preds, gts = _scene(n=1)
    ghost = np.array([[0.9, 50.0, 40.0, 3.0, 1.8, 4.5, 1.5, 0.0]])  # 30 m from every car
    out = substitute([np.vstack([preds[0], ghost])], gts, "z")
    assert out[0][-1, 3] == 3.0
    np.testing.assert_array_equal(out[0][:3, 3], gts[0][:, 2])
    with pytest.raises(ValueError, match="quantity"):
        substitute(preds, gts, "colour")


def test_errors_split_range_from_cross_range() -> None:
    preds, gts = _scene(n=30)
    for p, g in zip(preds, gts, strict=True):
        az = np.arctan2(g[:, 1], g[:, 0])
        p[:, 1] += 0.5 * -np.sin(az)  # 0.5 m across the line of sight only
        p[:, 2] += 0.5 * np.cos(az)
    bands = [b for b in matched_errors(preds, gts) if b["n"]]
    assert all(b["cross_range_m"] == pytest.approx(0.5) for b in bands)
    assert all(b["range_m"] == pytest.approx(0.0, abs=1e-9) for b in bands)
    assert all(b["z_m"] == pytest.approx(1.2) for b in bands)
