"""Which receivers and transmitters an export keeps: the learned budget, the top-N by learned
score, or a list.

The choice is made once, from the design modules of a checkpoint, and validated here so that
every later stage (folding, graph, manifest, CAN) sees a checked, ascending tuple of profile
Rx indices with ``MIN_ACTIVE_RX <= n_R <= n_rx``, and of Tx indices that the radar's DDM code
can decode (``hwconfig.ddm_code.check_decodable``: the slots they occupy do not repeat). The
Tx list is checked here, once: the choice carries it as a ``DecodableTx``, which the later
stages take as checked.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from functools import partial

import torch

from deeperradar.hwconfig.channels import MIN_ACTIVE_RX
from deeperradar.hwconfig.ddm_code import DecodableTx, is_decodable, max_velocity_mps
from deeperradar.hwconfig.errors import ConfigError
from deeperradar.hwconfig.profile import Profile
from deeperradar.training.mimo import MimoDesign, admissible_topk

HOW = ("budget", "top-n", "explicit")
TX_HOW = ("all", "budget", "top-n", "explicit")  # "all": the checkpoint has no Tx design


@dataclass(frozen=True)
class RxChoice:
    """The kept receivers (ascending profile indices) and how they were chosen.

    ``scores`` are the design module's learned scores ``log alpha`` of every physical Rx
    (None for a heuristic layout, which has none).
    """

    rx: tuple[int, ...]
    how: str
    scores: tuple[float, ...] | None

    @property
    def n_r(self) -> int:
        """n_R, the count of the kept receivers."""
        return len(self.rx)


def _sorted_indices(values: Sequence[int], limit: int, kind: str, noun: str) -> tuple[int, ...]:
    """An explicit index list (any order) checked for integers, repeats and range, ascending."""
    out = list(values)
    if not all(isinstance(v, int) and not isinstance(v, bool) for v in out):
        raise ConfigError(f"{kind} indices must be integers, got {out}")
    dup = sorted({v for v in out if out.count(v) > 1})
    if dup:
        raise ConfigError(f"{kind} {dup} listed more than once in {out}")
    unknown = [v for v in out if not 0 <= v < limit]
    if unknown:
        raise ConfigError(f"unknown {kind} {unknown}: the profile's {noun} are 0..{limit - 1}")
    return tuple(sorted(out))


def check_rx_list(rx: Sequence[int], n_rx: int) -> tuple[int, ...]:
    """Validate an explicit Rx list (any order) and return it ascending; ConfigError if bad."""
    chosen = _sorted_indices(rx, n_rx, "Rx", "receivers")
    check_count(len(chosen), n_rx)
    return chosen


def check_count(n: int, n_rx: int) -> None:
    """ConfigError unless ``MIN_ACTIVE_RX <= n <= n_rx``."""
    if not MIN_ACTIVE_RX <= n <= n_rx:
        raise ConfigError(f"n_R must be in {MIN_ACTIVE_RX}..{n_rx}, got {n}")


def parse_rx_list(text: str, flag: str = "--rx") -> list[int]:
    """``"0,3,7"`` -> ``[0, 3, 7]`` (the CLI's ``--rx``, ``--tx``); ConfigError otherwise."""
    parts = [s.strip() for s in text.split(",")]
    try:
        return [int(s) for s in parts]
    except ValueError as err:
        raise ConfigError(
            f"{flag} must be comma-separated integers like 0,3,7, got {text!r}"
        ) from err


def choose_rx(
    mimo: MimoDesign, n_r: int | None = None, rx: Sequence[int] | None = None
) -> RxChoice:
    """Pick the receivers: ``rx`` as given, the top ``n_r`` by learned score, or the budget.

    Default (both None): the design module's deploy mask, top-round(kappa) by ``log alpha``
    (or its fixed layout in heuristic mode). Top-N ranks by ``log alpha`` (ties to the lower
    index) and needs learned scores: a heuristic checkpoint has none, so it is refused.
    """
    total = mimo.n_rx
    scores = None if not mimo.learned else tuple(float(v) for v in mimo.log_alpha.detach())
    if n_r is not None and rx is not None:
        raise ConfigError("give the number of receivers or their list, not both")
    if rx is not None:
        return RxChoice(check_rx_list(rx, total), "explicit", scores)
    if n_r is not None:
        if isinstance(n_r, bool) or not isinstance(n_r, int):
            raise ConfigError(f"n_R must be an integer, got {n_r!r}")
        check_count(n_r, total)
        if scores is None:
            raise ConfigError(
                "this checkpoint's design module is a fixed heuristic layout "
                f"{list(mimo.layout or ())} with no learned scores to rank: pass the Rx list"
            )
        # stable descending order: equal scores keep the lower index first
        order = torch.argsort(-mimo.log_alpha.detach(), stable=True)[:n_r]
        return RxChoice(tuple(sorted(int(i) for i in order)), "top-n", scores)
    chosen = tuple(mimo.selected_rx())
    check_count(len(chosen), total)
    return RxChoice(chosen, "budget", scores)


@dataclass(frozen=True)
class TxChoice:
    """The kept transmitters (checked once), how they were chosen, what follows.

    ``checked``: the kept Tx as checked for the profile (``tx``: the same, ascending profile
    indices); ``scores``: the Tx design module's learned ``log alpha`` of every Tx (None
    without a learned Tx design); ``max_velocity_mps``: the unambiguous radial velocity of
    their DDM code (``hwconfig.ddm_code.max_velocity_mps``).
    """

    checked: DecodableTx
    how: str
    scores: tuple[float, ...] | None
    max_velocity_mps: float

    @property
    def tx(self) -> tuple[int, ...]:
        return self.checked.tx

    @property
    def n_tx(self) -> int:
        return len(self.tx)

    def to_dict(self) -> dict[str, object]:
        """The summary's and manifest metrics' record of the choice (JSON-ready)."""
        return {
            "tx": list(self.tx),
            "n_tx": self.n_tx,
            "how": self.how,
            "max_velocity_mps": self.max_velocity_mps,
            "scores": None if self.scores is None else list(self.scores),
        }


def check_tx_list(profile: Profile, tx: Sequence[int]) -> DecodableTx:
    """Validate an explicit Tx list (any order): known, distinct, decodable; ascending."""
    return DecodableTx(profile, _sorted_indices(tx, profile.n_tx, "Tx", "transmitters"))


def choose_tx(
    mimo_tx: MimoDesign | None,
    profile: Profile,
    n_tx: int | None = None,
    tx: Sequence[int] | None = None,
) -> TxChoice:
    """Pick the transmitters: ``tx`` as given, the top ``n_tx`` by learned score, or the design.

    Default (both None): the Tx design module's deploy mask (its learned budget, its top-K or
    its heuristic layout), every Tx for a checkpoint without a Tx design. Top-N ranks by
    ``log alpha`` and keeps a decodable set (a repeating one swaps its lowest-ranked Tx for
    the next, as the design module's own hard mask does); it needs learned scores. Every
    choice is refused with ``check_decodable``'s message when its DDM slots repeat.
    """
    learned = mimo_tx is not None and mimo_tx.learned
    scores = None if mimo_tx is None or not learned else _scores(mimo_tx)
    if n_tx is not None and tx is not None:
        raise ConfigError("give the number of transmitters or their list, not both")
    if tx is not None:
        return _tx_choice(profile, check_tx_list(profile, tx), "explicit", scores)
    if n_tx is not None:
        if isinstance(n_tx, bool) or not isinstance(n_tx, int):
            raise ConfigError(f"n_T must be an integer, got {n_tx!r}")
        if not 1 <= n_tx <= profile.n_tx:
            raise ConfigError(f"n_T must be in 1..{profile.n_tx}, got {n_tx}")
        if mimo_tx is None or scores is None:
            what = "no Tx design" if mimo_tx is None else "a fixed heuristic Tx layout"
            raise ConfigError(
                f"this checkpoint has {what}, with no learned Tx scores to rank: pass the Tx list"
            )
        mask = admissible_topk(mimo_tx.log_alpha, n_tx, partial(is_decodable, profile))
        kept = tuple(int(i) for i in torch.nonzero(mask).flatten())
        return _tx_choice(profile, DecodableTx(profile, kept), "top-n", scores)
    if mimo_tx is None:
        return _tx_choice(profile, DecodableTx(profile), "all", None)
    return _tx_choice(profile, DecodableTx(profile, mimo_tx.selected_rx()), "budget", scores)


def _scores(mimo: MimoDesign) -> tuple[float, ...]:
    return tuple(float(v) for v in mimo.log_alpha.detach())


def _tx_choice(
    profile: Profile, tx: DecodableTx, how: str, scores: tuple[float, ...] | None
) -> TxChoice:
    return TxChoice(tx, how, scores, max_velocity_mps(profile, tx))
