"""The manifest's Tx set: schema 2 carries it with n_T * n_R and the velocity it implies."""

from __future__ import annotations

import dataclasses
import json
from typing import Any

import pytest

from deeperradar.hwconfig import load_profile
from deeperradar.hwconfig.channels import ChannelConfig
from deeperradar.hwconfig.ddm_code import max_velocity_mps
from deeperradar.hwconfig.errors import ConfigError, ExportError
from deeperradar.runtime.manifest import (
    Manifest,
    OnnxFile,
    boxes_output,
    radar_input,
    steering_for,
    velocity_for,
)

MINI = load_profile("mini")
RX, TX = (0, 5, 9, 14), (2, 6, 9)


def make(tx: tuple[int, ...] = TX, with_velocity: bool = True) -> Manifest:
    channels = ChannelConfig.for_profile(MINI, RX, tx)
    return Manifest(
        MINI.name,
        MINI.hash,
        "R",
        channels,
        steering_for(MINI, channels),
        (radar_input(MINI, len(RX)),),
        (boxes_output(8),),
        OnnxFile("model.onnx", "0" * 64, 18),
        source={"checkpoint": "c.pt", "step": 0, "metrics": {}},
        max_velocity_mps=velocity_for(MINI, channels) if with_velocity else None,
    )


def test_schema_3_carries_the_tx_set_and_its_velocity() -> None:
    m = make()
    d = json.loads(m.to_json())
    assert d["schema_version"] == 3
    assert d["tx"] == {
        "active_tx": [2, 6, 9],
        "n_tx": 3,
        "n_virtual": 3 * len(RX),
        "max_velocity_mps": max_velocity_mps(MINI, TX),
    }
    assert d["channels"]["tx"] == [2, 6, 9] and d["channels"]["tx_mask"] == 0b1001000100
    assert d["steering"]["shape"] == [MINI.n_angle, 3 * len(RX)]
    again = Manifest.from_json(m.to_json())
    assert again == m and again.n_virtual == 12 and again.active_tx == TX
    again.check_profile(MINI)


def test_schema_1_without_the_block_still_reads() -> None:
    """An export written before the Tx block: its Tx set is in its channels."""
    m = make(with_velocity=False)
    d = json.loads(m.to_json())
    assert d["schema_version"] == 1 and "tx" not in d
    again = Manifest.from_dict(d)
    assert again.active_tx == TX and again.max_velocity_mps is None
    again.check_profile(MINI)


def _edited(edit: dict[str, Any]) -> dict[str, Any]:
    d = json.loads(make().to_json())
    d["tx"].update(edit)
    return d


@pytest.mark.parametrize(
    ("edit", "match"),
    [
        ({"active_tx": [2, 6]}, "disagrees with its channels"),
        ({"n_tx": 12}, "disagrees with its channels"),
        ({"n_virtual": 48}, "disagrees with its channels"),
        ({"max_velocity_mps": -1.0}, "positive number"),
        ({"max_velocity_mps": "fast"}, "positive number"),
    ],
)
def test_a_hand_edited_tx_block_is_refused(edit: dict[str, Any], match: str) -> None:
    with pytest.raises(ExportError, match=match):
        Manifest.from_dict(_edited(edit))


def test_a_velocity_the_profile_does_not_give_is_refused() -> None:
    m = Manifest.from_dict(_edited({"max_velocity_mps": 3.0}))
    with pytest.raises(ExportError, match="is not what Tx \\[2, 6, 9\\] give"):
        m.check_profile(MINI)


def test_block_missing_from_schema_2_on_or_present_in_1_is_refused() -> None:
    d = json.loads(make().to_json())
    del d["tx"]
    with pytest.raises(ExportError, match=r"missing keys \['tx'\]"):
        Manifest.from_dict(d)
    d = json.loads(make().to_json())
    d["schema_version"], d["n_rx"] = 1, d.pop("n_r")  # schema 1 names n_R "n_rx"
    with pytest.raises(ExportError, match=r"unknown keys \['tx'\]"):
        Manifest.from_dict(d)
    with pytest.raises(ExportError, match="schema_version 1 manifest has no max_velocity_mps"):
        dataclasses.replace(make(), schema_version=1)


def test_a_repeating_tx_set_is_refused_before_any_export() -> None:
    with pytest.raises(ConfigError, match="repeats every 8"):
        ChannelConfig.for_profile(MINI, RX, (0, 4))  # slots 0 and 8
    # a hand-edited channels block with such a set: the profile check refuses it
    good = json.loads(make(with_velocity=False).to_json())
    good["channels"]["tx"], good["channels"]["tx_mask"] = [0, 4], 0b10001
    good["channels"]["tx_chip_masks"] = [1, 2, 0, 0]
    good["steering"]["shape"] = [MINI.n_angle, 2 * len(RX)]
    good["steering"]["sparsity"] = 1 - 2 * len(RX) / MINI.n_virtual
    m = Manifest.from_dict(good)
    with pytest.raises(ExportError, match="repeats every 8"):
        m.check_profile(MINI)


def test_schema_2_names_n_r_n_rx_and_still_reads() -> None:
    """An export written before the rename (schema 2, as the shipped one): its kept count is
    "n_rx"; it reads, writes back as it was (the model's embedded copy still matches), and
    upgrades to schema 3, where the kept count is "n_r"."""
    d = json.loads(make().to_json())
    d["schema_version"], d["n_rx"] = 2, d.pop("n_r")
    old = Manifest.from_dict(d)
    assert old.schema_version == 2 and old.n_r == len(RX)
    assert json.loads(old.to_json()) == d
    with pytest.raises(ExportError, match="disagree with its channels"):
        Manifest.from_dict({**d, "n_rx": len(RX) + 1})
    with pytest.raises(ExportError, match="missing"):
        Manifest.from_dict({**{k: v for k, v in d.items() if k != "n_rx"}, "n_r": len(RX)})
    new = json.loads(dataclasses.replace(old, schema_version=3).to_json())
    assert new["schema_version"] == 3 and new["n_r"] == len(RX) and "n_rx" not in new
    assert Manifest.from_dict(new) == dataclasses.replace(old, schema_version=3)
    with pytest.raises(ExportError, match="disagree with its channels"):
        Manifest.from_dict({**new, "n_r": len(RX) + 1})
    with pytest.raises(ExportError, match=r"unknown keys \['n_rx'\]"):
        Manifest.from_dict({**new, "n_rx": len(RX)})  # schema 3 has one name for n_R
