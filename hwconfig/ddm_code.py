"""The DDM code of a Tx subset: which slots carry a Tx, which stay empty, what velocity follows.

Under Doppler-division MIMO every enabled Tx t transmits at once, shifted by its fixed
offset ``o_t = tx_slots[t] * W`` Doppler bins (W = slot width). Disabling a Tx silences it and
changes nothing else: the remaining Tx keep their offsets (the radar's phase code per Tx is
fixed, so ``TX_EN_MASK`` is all the radar needs), and the disabled Tx's slot joins the empty
ones. Offsets stay measured from slot 0, Tx0's slot, whether Tx0 transmits or not: the decoder's
"Tx0 bin" k is a reference bin, and Tx t is read at ``(k + o_t) mod n_chirp``.

The gap test (``runtime.dsp.ddm``) picks, per range bin and reduced bin q, the slot s whose
empty slots ``s + e`` hold the least energy. With the enabled slots O and the empty ones
E = complement(O), a wrong slot ``s0 + d`` passes the test as well as the true ``s0`` exactly
when ``E + d = E`` (mod n_slots), i.e. when O repeats every d slots. So:

* the Tx0 bin, hence the target's Doppler, is unambiguous over ``P * W`` bins, where P is the
  smallest cyclic period of O (n_slots when O does not repeat): ``+- P * W / 2`` bins of
  ``profile.velocity_bin_mps``;
* a set with P < n_slots decodes some targets with their Tx copies permuted (a wrong virtual
  array, a wrong angle), so `check_decodable` refuses it rather than let the radar run it.

A Tx list is checked once, where it enters (an export's choice, a CLI flag): `DecodableTx` is
the checked list, made only by that check, and every later stage handed one for the same
profile uses it as it is (`as_decodable`) instead of checking it again.

The full 12-Tx code of the shipped profiles (slots 0, 5..15) does not repeat: P = 16, the full
``+- n_chirp / 2`` bins of ``profile.max_velocity_mps``.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from typing import overload

from .errors import ConfigError
from .geometry import TxList, validate_tx
from .profile import Profile


def occupied_slots(profile: Profile, tx: TxList = None) -> tuple[int, ...]:
    """Slots (ascending) that carry an enabled Tx."""
    return tuple(sorted(profile.tx_slots[t] for t in validate_tx(profile, tx)))


def empty_slots(profile: Profile, tx: TxList = None) -> tuple[int, ...]:
    """Slots (relative to slot 0) that no enabled Tx uses: the gap the decoder tests.

    For all Tx this is ``profile.empty_slots``; every disabled Tx adds its slot.
    """
    used = set(occupied_slots(profile, tx))
    return tuple(s for s in range(profile.n_slots) if s not in used)


def period_slots(profile: Profile, tx: TxList = None) -> int:
    """Smallest d in 1..n_slots with (occupied + d) mod n_slots == occupied."""
    used = set(occupied_slots(profile, tx))
    n = profile.n_slots
    for d in range(1, n):
        if n % d == 0 and {(s + d) % n for s in used} == used:
            return d
    return n


def unambiguous_bins(profile: Profile, tx: TxList = None) -> int:
    """Doppler span (bins) over which the gap test identifies the Tx0 bin: period * W."""
    return period_slots(profile, tx) * profile.slot_width


def max_velocity_mps(profile: Profile, tx: TxList = None) -> float:
    """Unambiguous radial velocity of the Tx subset: +- unambiguous_bins / 2 Doppler bins."""
    return profile.velocity_bin_mps * unambiguous_bins(profile, tx) / 2.0


def is_decodable(profile: Profile, tx: TxList = None) -> bool:
    """True when the gap test identifies the Tx0 bin over all n_chirp bins (no repeat)."""
    return period_slots(profile, tx) == profile.n_slots and bool(empty_slots(profile, tx))


def check_decodable(profile: Profile, tx: TxList = None) -> list[int]:
    """Validate ``tx`` and refuse a subset whose slot pattern repeats; returns the Tx list."""
    tx_idx = validate_tx(profile, tx)
    period = period_slots(profile, tx_idx)
    if period < profile.n_slots:
        v = max_velocity_mps(profile, tx_idx)
        raise ConfigError(
            f"Tx {tx_idx} occupy DDM slots {list(occupied_slots(profile, tx_idx))}, a pattern "
            f"that repeats every {period} of {profile.n_slots} slots: the gap test cannot tell "
            f"which copy is which Tx beyond +-{v:.2f} m/s; choose a subset that does not repeat"
        )
    return tx_idx


@dataclass(frozen=True, init=False)
class DecodableTx(Sequence[int]):
    """A Tx list checked once for one profile: known, distinct, ascending, decodable.

    ``DecodableTx(profile, tx)`` runs `check_decodable` (``tx`` None: every Tx) and is the
    only way to make one, so holding one means the check passed; it reads as the ascending
    tuple of Tx indices. ``profile_hash`` names the profile it was checked for.
    """

    tx: tuple[int, ...]
    profile_hash: str

    def __init__(self, profile: Profile, tx: TxList = None) -> None:
        object.__setattr__(self, "tx", tuple(check_decodable(profile, tx)))
        object.__setattr__(self, "profile_hash", profile.hash)

    @overload
    def __getitem__(self, index: int) -> int: ...

    @overload
    def __getitem__(self, index: slice) -> tuple[int, ...]: ...

    def __getitem__(self, index: int | slice) -> int | tuple[int, ...]:
        return self.tx[index]

    def __len__(self) -> int:
        return len(self.tx)

    def __iter__(self) -> Iterator[int]:
        return iter(self.tx)


def as_decodable(profile: Profile, tx: DecodableTx | TxList = None) -> DecodableTx:
    """``tx`` as a checked Tx list of ``profile``: as it is when already checked for it,
    else checked now (`check_decodable`'s ConfigError when it is not decodable)."""
    if isinstance(tx, DecodableTx):
        if tx.profile_hash != profile.hash:
            raise ConfigError(
                f"Tx {list(tx.tx)} were checked for the profile with hash {tx.profile_hash}, "
                f"not for profile {profile.name!r} ({profile.hash})"
            )
        return tx
    return DecodableTx(profile, tx)
