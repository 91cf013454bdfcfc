"""Radar channel configuration: which Rx and Tx the radar must run, for which profile.

A `ChannelConfig` is what the export manifest embeds and what the runtime pushes over CAN
(`RADAR_CFG_CHANNELS`). It is frozen and validated on construction; the per-chip enable
masks are stored (not only derived) so that the JSON is self-describing for an integration
engineer, and `check_profile` proves they agree with the profile's chip mapping.

JSON form (``to_dict``)::

    {"schema": "deeperradar.channels/1", "profile_name": "mini", "profile_hash": "...",
     "profile_id": 2, "rx": [0, 3, 7], "tx": [0, ..., 11], "rx_mask": 137,
     "tx_mask": 4095, "rx_chip_masks": [9, 8, 0, 0], "tx_chip_masks": [7, 7, 7, 7]}
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

from .ddm_code import DecodableTx, as_decodable
from .errors import ConfigError
from .geometry import rx_chip_bits, tx_chip_bits
from .profile import Profile

SCHEMA = "deeperradar.channels/1"
MAX_RX = 16  # RX_EN_MASK is 16 bits
MAX_TX = 12  # TX_EN_MASK is 12 bits
MIN_ACTIVE_RX = 2  # below two receivers there is no angle to estimate
_KEYS = (
    "schema",
    "profile_name",
    "profile_hash",
    "profile_id",
    "rx",
    "tx",
    "rx_mask",
    "tx_mask",
    "rx_chip_masks",
    "tx_chip_masks",
)


def _check_indices(kind: str, values: tuple[int, ...], limit: int, minimum: int) -> None:
    if not all(isinstance(v, int) and not isinstance(v, bool) for v in values):
        raise ConfigError(f"{kind} indices must be integers, got {list(values)}")
    if not minimum <= len(values) <= limit:
        raise ConfigError(f"{kind}: expected {minimum}..{limit} indices, got {len(values)}")
    if any(v < 0 or v >= limit for v in values):
        raise ConfigError(f"{kind} indices must lie in 0..{limit - 1}, got {list(values)}")
    if len(set(values)) != len(values):
        raise ConfigError(f"{kind} indices must be distinct, got {list(values)}")
    if list(values) != sorted(values):
        raise ConfigError(f"{kind} indices must be ascending, got {list(values)}")


def mask_of(indices: Sequence[int]) -> int:
    """Bit mask with bit i set for every index i."""
    mask = 0
    for i in indices:
        mask |= 1 << i
    return mask


def indices_of(mask: int) -> list[int]:
    """Ascending indices of the set bits of ``mask``."""
    if mask < 0:
        raise ConfigError(f"a mask must be non-negative, got {mask}")
    return [i for i in range(mask.bit_length()) if mask >> i & 1]


@dataclass(frozen=True)
class ChannelConfig:
    """The active receivers and transmitters of one radar profile, with their enable masks.

    Build it with `ChannelConfig.for_profile`; the chip masks are then derived from the
    profile's ``rx_chip``/``rx_bit``/``tx_chip``/``tx_bit`` tables.
    """

    profile_name: str
    profile_hash: str
    rx: tuple[int, ...]
    tx: tuple[int, ...]
    profile_id: int = field(kw_only=True)
    rx_chip_masks: tuple[int, ...] = field(kw_only=True)
    tx_chip_masks: tuple[int, ...] = field(kw_only=True)

    def __post_init__(self) -> None:
        # Accept lists from callers but store tuples, so the object stays hashable.
        for name in ("rx", "tx", "rx_chip_masks", "tx_chip_masks"):
            value = getattr(self, name)
            if isinstance(value, str) or not isinstance(value, Sequence):
                raise ConfigError(f"{name} must be a sequence of integers, got {value!r}")
            object.__setattr__(self, name, tuple(value))
        if not isinstance(self.profile_name, str) or not self.profile_name:
            raise ConfigError(f"profile_name must be a non-empty string, got {self.profile_name!r}")
        if not isinstance(self.profile_hash, str) or len(self.profile_hash) != 16:
            raise ConfigError(f"profile_hash must be 16 hex characters, got {self.profile_hash!r}")
        try:
            int(self.profile_hash, 16)
        except ValueError as err:
            raise ConfigError(f"profile_hash must be hex, got {self.profile_hash!r}") from err
        pid = self.profile_id
        if not isinstance(pid, int) or isinstance(pid, bool) or not 0 < pid < 256:
            raise ConfigError(f"profile_id must be in 1..255 (one CAN byte), got {pid!r}")
        _check_indices("rx", self.rx, MAX_RX, MIN_ACTIVE_RX)
        _check_indices("tx", self.tx, MAX_TX, 1)
        for name, masks, want in (
            ("rx_chip_masks", self.rx_chip_masks, len(self.rx)),
            ("tx_chip_masks", self.tx_chip_masks, len(self.tx)),
        ):
            if not masks or not all(
                isinstance(m, int) and not isinstance(m, bool) and 0 <= m < 256 for m in masks
            ):
                raise ConfigError(f"{name} must be a non-empty list of bytes, got {list(masks)}")
            got = sum(m.bit_count() for m in masks)
            if got != want:
                raise ConfigError(f"{name} enable {got} channels but the list names {want}")

    # ------------------------------------------------------------------ derived
    @property
    def rx_mask(self) -> int:
        """RX_EN_MASK: bit i enables profile Rx i (16 bits)."""
        return mask_of(self.rx)

    @property
    def tx_mask(self) -> int:
        """TX_EN_MASK: bit t enables profile Tx t (12 bits)."""
        return mask_of(self.tx)

    @property
    def n_r(self) -> int:
        return len(self.rx)

    # ------------------------------------------------------------------ building
    @classmethod
    def for_profile(
        cls, profile: Profile, rx: Sequence[int], tx: Sequence[int] | None = None
    ) -> ChannelConfig:
        """Configuration of ``profile`` with the listed Rx (ascending) and Tx (default all).

        A Tx set whose DDM slot pattern repeats is refused (``ddm_code.check_decodable``):
        the decoder could not tell its Tx apart, so no radar should be told to run it."""
        rx_t = tuple(int(r) for r in rx)
        tx_t = tuple(range(profile.n_tx)) if tx is None else tuple(int(t) for t in tx)
        for kind, values, limit in (("rx", rx_t, profile.n_rx), ("tx", tx_t, profile.n_tx)):
            bad = [v for v in values if not 0 <= v < limit]
            if bad:
                raise ConfigError(
                    f"{kind} indices {bad} outside 0..{limit - 1} of profile {profile.name!r}"
                )
        # Validate the index lists before the chip tables are indexed with them.
        _check_indices("rx", rx_t, MAX_RX, MIN_ACTIVE_RX)
        _check_indices("tx", tx_t, MAX_TX, 1)
        as_decodable(profile, tx if isinstance(tx, DecodableTx) else tx_t)
        return cls(
            profile.name,
            profile.hash,
            rx_t,
            tx_t,
            profile_id=profile.profile_id,
            rx_chip_masks=tuple(rx_chip_bits(profile, rx_t)),
            tx_chip_masks=tuple(tx_chip_bits(profile, tx_t)),
        )

    def check_profile(self, profile: Profile) -> None:
        """Raise ConfigError unless this configuration was made for exactly ``profile``."""
        if self.profile_name != profile.name:
            raise ConfigError(
                f"channel configuration is for profile {self.profile_name!r}, "
                f"the radar runs {profile.name!r}"
            )
        if self.profile_hash != profile.hash:
            raise ConfigError(
                f"channel configuration was made for profile {profile.name!r} with hash "
                f"{self.profile_hash}, the loaded profile hashes to {profile.hash}: "
                "the profile changed since export"
            )
        if self.profile_id != profile.profile_id:
            raise ConfigError(
                f"profile_id {self.profile_id} differs from the profile's {profile.profile_id}"
            )
        fresh = ChannelConfig.for_profile(profile, self.rx, self.tx)
        if (fresh.rx_chip_masks, fresh.tx_chip_masks) != (self.rx_chip_masks, self.tx_chip_masks):
            raise ConfigError(
                f"per-chip masks rx={list(self.rx_chip_masks)} tx={list(self.tx_chip_masks)} do "
                f"not match profile {profile.name!r}: expected rx={list(fresh.rx_chip_masks)} "
                f"tx={list(fresh.tx_chip_masks)}"
            )

    # ------------------------------------------------------------------ JSON
    def to_dict(self) -> dict[str, Any]:
        """Plain-JSON form (the masks are included so a reader need not recompute them)."""
        return {
            "schema": SCHEMA,
            "profile_name": self.profile_name,
            "profile_hash": self.profile_hash,
            "profile_id": self.profile_id,
            "rx": list(self.rx),
            "tx": list(self.tx),
            "rx_mask": self.rx_mask,
            "tx_mask": self.tx_mask,
            "rx_chip_masks": list(self.rx_chip_masks),
            "tx_chip_masks": list(self.tx_chip_masks),
        }

    def to_json(self, indent: int | None = None) -> str:
        return json.dumps(self.to_dict(), indent=indent)

    @classmethod
    def from_dict(cls, raw: Mapping[str, Any]) -> ChannelConfig:
        """Rebuild from `to_dict` output; unknown, missing or inconsistent keys are errors."""
        if not isinstance(raw, Mapping):
            raise ConfigError(f"channel configuration must be a JSON object, got {type(raw)}")
        missing = [k for k in _KEYS if k not in raw]
        extra = sorted(set(raw) - set(_KEYS))
        if missing or extra:
            raise ConfigError(f"channel configuration: missing keys {missing}, unknown {extra}")
        if raw["schema"] != SCHEMA:
            raise ConfigError(f"channel configuration schema {raw['schema']!r}, expected {SCHEMA}")
        for key in ("rx", "tx", "rx_chip_masks", "tx_chip_masks"):
            if not isinstance(raw[key], list):
                raise ConfigError(f"channel configuration {key!r} must be a list, got {raw[key]!r}")
        config = cls(
            raw["profile_name"],
            raw["profile_hash"],
            tuple(raw["rx"]),
            tuple(raw["tx"]),
            profile_id=raw["profile_id"],
            rx_chip_masks=tuple(raw["rx_chip_masks"]),
            tx_chip_masks=tuple(raw["tx_chip_masks"]),
        )
        # The stored masks are redundant on purpose: a hand edit that changes one but not
        # the other must not go unnoticed.
        for key, derived in (("rx_mask", config.rx_mask), ("tx_mask", config.tx_mask)):
            if raw[key] != derived:
                raise ConfigError(
                    f"channel configuration {key}={raw[key]!r} disagrees with its index list "
                    f"(expected {derived})"
                )
        return config

    @classmethod
    def from_json(cls, text: str) -> ChannelConfig:
        try:
            raw = json.loads(text)
        except json.JSONDecodeError as err:
            raise ConfigError(f"channel configuration is not valid JSON: {err}") from err
        return cls.from_dict(raw)
