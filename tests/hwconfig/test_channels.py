"""ChannelConfig: masks from the profile's chip tables, JSON round trip, clear rejections."""

from __future__ import annotations

import json

import pytest

from deeperradar.hwconfig import Profile, load_profile
from deeperradar.hwconfig.channels import ChannelConfig, indices_of, mask_of
from deeperradar.hwconfig.errors import ConfigError


@pytest.fixture(scope="module")
def mini() -> Profile:
    return load_profile("mini")


def test_masks_known_answer(mini: Profile) -> None:
    cfg = ChannelConfig.for_profile(mini, [0, 3, 7, 12])
    assert cfg.rx_mask == 0b0001_0000_1000_1001 == 0x1089
    assert cfg.tx == tuple(range(12)) and cfg.tx_mask == 0xFFF
    # Rx 0, 3 on chip 0 (bits 0, 3), Rx 7 on chip 1 (bit 3), Rx 12 on chip 3 (bit 0).
    assert cfg.rx_chip_masks == (0b1001, 0b1000, 0, 0b0001)
    assert cfg.tx_chip_masks == (7, 7, 7, 7)
    assert cfg.profile_id == mini.profile_id and cfg.profile_hash == mini.hash


def test_tx_subset_chip_masks(mini: Profile) -> None:
    cfg = ChannelConfig.for_profile(mini, [1, 2], tx=[0, 4, 11])
    assert cfg.tx_mask == (1 << 0) | (1 << 4) | (1 << 11)
    assert cfg.tx_chip_masks == (0b001, 0b010, 0, 0b100)


def test_json_round_trip(mini: Profile) -> None:
    cfg = ChannelConfig.for_profile(mini, [2, 5, 9, 15], tx=[3, 4])
    text = cfg.to_json()
    back = ChannelConfig.from_json(text)
    assert back == cfg
    assert json.loads(text)["rx_mask"] == cfg.rx_mask
    back.check_profile(mini)


@pytest.mark.parametrize(
    ("rx", "match"),
    [
        ([3], "2..16"),
        ([3, 3], "distinct"),
        ([5, 2], "ascending"),
        ([0, 16], "outside"),
        ([-1, 2], "outside"),
    ],
)
def test_bad_rx_rejected(mini: Profile, rx: list[int], match: str) -> None:
    with pytest.raises(ConfigError, match=match):
        ChannelConfig.for_profile(mini, rx)


def test_bad_tx_rejected(mini: Profile) -> None:
    with pytest.raises(ConfigError, match="outside"):
        ChannelConfig.for_profile(mini, [0, 1], tx=[12])
    with pytest.raises(ConfigError, match="1..12"):
        ChannelConfig.for_profile(mini, [0, 1], tx=[])


def test_check_profile_mismatch(mini: Profile) -> None:
    radial = load_profile("radial")
    cfg = ChannelConfig.for_profile(mini, [0, 1])
    with pytest.raises(ConfigError, match="radial"):
        cfg.check_profile(radial)
    raw = cfg.to_dict() | {"profile_hash": "0" * 16}
    with pytest.raises(ConfigError, match="hash"):
        ChannelConfig.from_dict(raw).check_profile(mini)
    # Chip masks that count right but sit on the wrong chip are caught against the profile.
    wrong = cfg.to_dict() | {"rx_chip_masks": [0, 3, 0, 0]}
    with pytest.raises(ConfigError, match="per-chip"):
        ChannelConfig.from_dict(wrong).check_profile(mini)


@pytest.mark.parametrize(
    ("edit", "match"),
    [
        ({"rx_mask": 7}, "disagrees"),
        ({"schema": "other/9"}, "schema"),
        ({"extra": 1}, "unknown"),
        ({"rx": "0,1"}, "list"),
        ({"rx": [True, 1]}, "integers"),
        ({"profile_id": 0}, "1..255"),
        ({"profile_hash": "xyz"}, "16 hex"),
        ({"rx_chip_masks": [3, 3, 0, 0]}, "enable 4"),
    ],
)
def test_from_json_rejects(mini: Profile, edit: dict[str, object], match: str) -> None:
    raw = ChannelConfig.for_profile(mini, [0, 1]).to_dict() | edit
    with pytest.raises(ConfigError, match=match):
        ChannelConfig.from_json(json.dumps(raw))


def test_from_json_missing_key_and_garbage(mini: Profile) -> None:
    raw = ChannelConfig.for_profile(mini, [0, 1]).to_dict()
    del raw["tx"]
    with pytest.raises(ConfigError, match="missing keys \\['tx'\\]"):
        ChannelConfig.from_dict(raw)
    with pytest.raises(ConfigError, match="not valid JSON"):
        ChannelConfig.from_json("{rx: [")


def test_frozen_and_hashable(mini: Profile) -> None:
    cfg = ChannelConfig.for_profile(mini, [0, 1])
    with pytest.raises(AttributeError):
        cfg.rx = (2, 3)  # type: ignore[misc]
    assert len({cfg, ChannelConfig.for_profile(mini, [0, 1])}) == 1


def test_mask_helpers() -> None:
    assert mask_of([0, 3, 15]) == 0x8009
    assert indices_of(0x8009) == [0, 3, 15]
    with pytest.raises(ConfigError):
        indices_of(-1)
