"""Known answers for the DDM code of a Tx subset (hwconfig.ddm_code)."""

from __future__ import annotations

import dataclasses
import itertools

import pytest

from deeperradar.hwconfig import ddm_code as ddm
from deeperradar.hwconfig import load_profile
from deeperradar.hwconfig.errors import ConfigError
from deeperradar.hwconfig.profile import Profile


@pytest.fixture(scope="module")
def mini() -> Profile:
    return load_profile("mini")


def test_all_tx_keep_the_profile_gap_and_full_velocity(mini: Profile) -> None:
    assert ddm.empty_slots(mini) == mini.empty_slots == (1, 2, 3, 4)
    assert ddm.period_slots(mini) == 16
    assert ddm.unambiguous_bins(mini) == mini.n_chirp
    assert ddm.max_velocity_mps(mini) == pytest.approx(mini.max_velocity_mps)


def test_a_disabled_tx_leaves_its_slot_empty(mini: Profile) -> None:
    # Tx0 sits in slot 0, Tx t >= 1 in slot t + 4 (offsets [0, 80, 96, ...] of RADIal)
    assert ddm.occupied_slots(mini, [0, 3, 11]) == (0, 7, 15)
    assert ddm.empty_slots(mini, [1, 2]) == tuple(s for s in range(16) if s not in (5, 6))


def test_velocity_ambiguity_of_a_repeating_pair(mini: Profile) -> None:
    # slots 0 and 8 repeat every 8 slots: half the Doppler span, half the velocity
    assert ddm.period_slots(mini, [0, 4]) == 8
    assert ddm.unambiguous_bins(mini, [0, 4]) == 8 * mini.slot_width
    dv = mini.wavelength_m / (2 * mini.n_chirp * mini.chirp_period_s)
    assert ddm.max_velocity_mps(mini, [0, 4]) == pytest.approx(dv * 8 * mini.slot_width / 2)
    assert ddm.max_velocity_mps(mini, [0, 4]) == pytest.approx(mini.max_velocity_mps / 2)
    # four slots 4 apart repeat every 4: a quarter
    assert ddm.occupied_slots(mini, [0, 4, 8]) == (0, 8, 12)
    assert ddm.period_slots(mini, [1, 5, 9]) == 16  # slots 5, 9, 13 do not repeat
    assert ddm.period_slots(mini, [0, 1, 4, 9]) == 8  # slots 0, 5, 8, 13


def test_which_subsets_repeat(mini: Profile) -> None:
    pairs = [c for c in itertools.combinations(range(12), 2) if not ddm.is_decodable(mini, c)]
    assert pairs == [(0, 4), (1, 9), (2, 10), (3, 11)]  # slot pairs 8 apart
    # an odd count never repeats in 16 slots (a period divides 16, so it needs an even count)
    for k in (1, 3, 5, 7, 9, 11):
        assert all(ddm.is_decodable(mini, c) for c in itertools.combinations(range(12), k))


def test_check_decodable_refuses_a_repeating_set(mini: Profile) -> None:
    assert ddm.check_decodable(mini, [0, 5]) == [0, 5]
    with pytest.raises(ConfigError, match="repeats every 8 of 16 slots"):
        ddm.check_decodable(mini, [0, 4])
    with pytest.raises(ConfigError, match="ascending"):
        ddm.check_decodable(mini, [5, 0])
    with pytest.raises(ConfigError, match="empty"):
        ddm.check_decodable(mini, [])


def test_a_decodable_tx_is_the_checked_list(mini: Profile) -> None:
    checked = ddm.DecodableTx(mini, [0, 5])
    assert checked.tx == (0, 5) and tuple(checked) == (0, 5) and list(checked) == [0, 5]
    assert len(checked) == 2 and checked[1] == 5 and checked.profile_hash == mini.hash
    assert ddm.DecodableTx(mini).tx == tuple(range(mini.n_tx))  # None: every Tx
    # made only by the check, with its messages
    with pytest.raises(ConfigError, match="repeats every 8 of 16 slots"):
        ddm.DecodableTx(mini, [0, 4])
    with pytest.raises(ConfigError, match="ascending"):
        ddm.DecodableTx(mini, [5, 0])
    with pytest.raises(TypeError):
        dataclasses.replace(checked, tx=(0, 4))  # no way round the check
    with pytest.raises(dataclasses.FrozenInstanceError):
        checked.tx = (0, 4)  # type: ignore[misc]


def test_as_decodable_checks_once(mini: Profile, monkeypatch: pytest.MonkeyPatch) -> None:
    calls: list[object] = []
    real = ddm.check_decodable

    def counting(profile: Profile, tx: ddm.TxList = None) -> list[int]:
        calls.append(tx)
        return real(profile, tx)

    monkeypatch.setattr(ddm, "check_decodable", counting)
    checked = ddm.as_decodable(mini, (0, 5))
    assert calls == [(0, 5)]
    assert ddm.as_decodable(mini, checked) is checked and len(calls) == 1  # not again
    with pytest.raises(ConfigError, match="repeats"):
        ddm.as_decodable(mini, [0, 4])
    assert len(calls) == 2


def test_a_tx_list_checked_for_another_profile_is_refused(mini: Profile) -> None:
    checked = ddm.DecodableTx(load_profile("radial"), [0, 5])
    with pytest.raises(ConfigError, match="checked for the profile with hash"):
        ddm.as_decodable(mini, checked)
