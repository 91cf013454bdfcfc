"""Radar profiles: the frozen, validated description of one radar and its chirp.

A profile is loaded from a TOML file (``hwconfig/profiles/<name>.toml`` or any path) and
is the single source of truth for radar numbers; every derived quantity (range bin,
bandwidth, velocity resolution and ambiguity, the angle grid, DDM offsets) is a property
computed here, never a default elsewhere.
"""

from __future__ import annotations

import hashlib
import json
import math
import tomllib
from dataclasses import asdict, dataclass
from functools import cached_property
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from .errors import ConfigError

SPEED_OF_LIGHT = 299_792_458.0  # m/s
PROFILE_DIR = Path(__file__).with_name("profiles")
DEFAULT_PROFILE = "mini"  # the embedded default every command starts from
WINDOWS = ("hann", "hamming", "rect")

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]


@dataclass(frozen=True)
class Profile:
    """One radar: chirp, DDM scheme, angle grid and antenna array (see the TOML files)."""

    name: str
    profile_id: int
    description: str
    # chirp
    carrier_hz: float
    design_freq_hz: float
    n_sample: int
    n_chirp: int
    max_range_m: float
    sample_rate_hz: float
    chirp_period_s: float
    frame_rate_hz: float
    # DDM
    n_slots: int
    tx_slots: tuple[int, ...]
    # angle grid and DSP
    fov_deg: float
    n_angle: int
    window: str
    # array
    n_chips: int
    tx_az: tuple[int, ...]
    tx_el: tuple[int, ...]
    rx_az: tuple[int, ...]
    rx_el: tuple[int, ...]
    rx_chip: tuple[int, ...]
    rx_bit: tuple[int, ...]
    tx_chip: tuple[int, ...]
    tx_bit: tuple[int, ...]
    # ADC
    full_scale: int

    def __post_init__(self) -> None:
        _validate(self)

    # ----------------------------------------------------------------- sizes
    @property
    def n_tx(self) -> int:
        return len(self.tx_az)

    @property
    def n_rx(self) -> int:
        return len(self.rx_az)

    @property
    def n_virtual(self) -> int:
        return self.n_tx * self.n_rx

    @property
    def n_range(self) -> int:
        """Range bins of the RA map (complex sampling: one bin per sample)."""
        return self.n_sample

    # ----------------------------------------------------------------- chirp
    @property
    def wavelength_m(self) -> float:
        return SPEED_OF_LIGHT / self.carrier_hz

    @property
    def design_wavelength_m(self) -> float:
        return SPEED_OF_LIGHT / self.design_freq_hz

    @property
    def range_bin_m(self) -> float:
        """Range bin size dR in metres."""
        return self.max_range_m / self.n_sample

    @property
    def bandwidth_hz(self) -> float:
        """Swept bandwidth during sampling: dR = c / (2 B)."""
        return SPEED_OF_LIGHT / (2.0 * self.range_bin_m)

    @property
    def ramp_time_s(self) -> float:
        """Sampling window of one chirp."""
        return self.n_sample / self.sample_rate_hz

    @property
    def slope_hz_per_s(self) -> float:
        return self.bandwidth_hz / self.ramp_time_s

    @property
    def start_freq_hz(self) -> float:
        """Sweep start, so that the carrier sits mid-sweep."""
        return self.carrier_hz - self.bandwidth_hz / 2.0

    @property
    def frame_period_s(self) -> float:
        return 1.0 / self.frame_rate_hz

    @property
    def velocity_bin_mps(self) -> float:
        """Doppler bin size: dv = lambda / (2 N_chirp T_chirp)."""
        return self.wavelength_m / (2.0 * self.n_chirp * self.chirp_period_s)

    @property
    def max_velocity_mps(self) -> float:
        """Unambiguous radial velocity once the empty slots identify Tx0: +-n_chirp/2 bins.

        The gap decoding finds Tx0's absolute Doppler bin over all n_chirp bins, so DDM costs
        no velocity range as long as that identification holds.
        """
        return self.velocity_bin_mps * self.n_chirp / 2.0

    @property
    def slot_velocity_mps(self) -> float:
        """Velocity span of one DDM slot, +-slot_width/2 bins: the bound without the gap."""
        return self.velocity_bin_mps * self.slot_width / 2.0

    # ----------------------------------------------------------------- DDM
    @property
    def slot_width(self) -> int:
        """Doppler bins per DDM slot."""
        return self.n_chirp // self.n_slots

    @cached_property
    def tx_offsets(self) -> IntArray:
        """DDM Doppler offset o_t of each Tx, in Doppler bins, shape (n_tx,)."""
        return np.asarray(self.tx_slots, dtype=np.int64) * self.slot_width

    @cached_property
    def empty_slots(self) -> tuple[int, ...]:
        """Slots that no Tx uses (relative to Tx0's slot): the gap that identifies Tx0."""
        used = set(self.tx_slots)
        return tuple(s for s in range(self.n_slots) if s not in used)

    # ----------------------------------------------------------------- grids
    @cached_property
    def angles(self) -> FloatArray:
        """Azimuth grid in radians, ascending, uniform in sin(theta) over +-fov."""
        s = math.sin(math.radians(self.fov_deg))
        return np.arcsin(np.linspace(-s, s, self.n_angle))

    @cached_property
    def range_bins(self) -> FloatArray:
        """Range of each RA-map range bin in metres, shape (n_range,)."""
        return np.arange(self.n_range, dtype=np.float64) * self.range_bin_m

    # ----------------------------------------------------------------- identity
    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @cached_property
    def hash(self) -> str:
        """sha256 (hex, 16 chars) of the canonical JSON of every field but the description."""
        fields = {k: v for k, v in self.to_dict().items() if k != "description"}
        blob = json.dumps(fields, sort_keys=True, separators=(",", ":")).encode()
        return hashlib.sha256(blob).hexdigest()[:16]


def _validate(p: Profile) -> None:
    def bad(field: str, expected: str, got: object) -> ConfigError:
        return ConfigError(f"profile {p.name!r}: field {field!r} must be {expected}, got {got!r}")

    if not p.name or not p.name.replace("_", "").replace("-", "").isalnum():
        raise bad("name", "a non-empty identifier", p.name)
    if not 0 < p.profile_id < 256:
        raise bad("profile_id", "in 1..255 (it travels in one CAN byte)", p.profile_id)
    for field in (
        "carrier_hz",
        "design_freq_hz",
        "max_range_m",
        "sample_rate_hz",
        "chirp_period_s",
        "frame_rate_hz",
        "fov_deg",
    ):
        value = getattr(p, field)
        if not (isinstance(value, float) and math.isfinite(value) and value > 0):
            raise bad(field, "a positive finite number", value)
    if p.fov_deg >= 90.0:
        raise bad("fov_deg", "below 90", p.fov_deg)
    for field in ("n_sample", "n_chirp", "n_angle", "n_slots", "n_chips"):
        value = getattr(p, field)
        if not (isinstance(value, int) and value >= 2):
            raise bad(field, "an integer >= 2", value)
    if p.n_chirp % p.n_slots:
        raise bad("n_chirp", f"a multiple of n_slots={p.n_slots}", p.n_chirp)
    if p.ramp_time_s > p.chirp_period_s:
        raise bad("chirp_period_s", f">= the sampling time {p.ramp_time_s:.3g} s", p.chirp_period_s)
    if p.frame_period_s < p.n_chirp * p.chirp_period_s:
        raise bad(
            "frame_rate_hz", "low enough that a frame's chirps fit its period", p.frame_rate_hz
        )
    if p.window not in WINDOWS:
        raise bad("window", f"one of {WINDOWS}", p.window)
    n_tx, n_rx = len(p.tx_az), len(p.rx_az)
    if not (1 <= n_tx <= 16 and 2 <= n_rx <= 16):
        raise bad("tx_az/rx_az", "1..16 Tx and 2..16 Rx (CAN masks are 16 bits)", (n_tx, n_rx))
    for field, n in (
        ("tx_el", n_tx),
        ("tx_chip", n_tx),
        ("tx_bit", n_tx),
        ("tx_slots", n_tx),
        ("rx_el", n_rx),
        ("rx_chip", n_rx),
        ("rx_bit", n_rx),
    ):
        if len(getattr(p, field)) != n:
            raise bad(field, f"{n} entries", len(getattr(p, field)))
    if len(set(p.tx_slots)) != n_tx or not all(0 <= s < p.n_slots for s in p.tx_slots):
        raise bad("tx_slots", f"distinct slots in 0..{p.n_slots - 1}", p.tx_slots)
    if p.tx_slots[0] != 0:
        raise bad("tx_slots", "Tx0 in slot 0 (offsets are relative to Tx0)", p.tx_slots)
    if not p.empty_slots:
        raise bad("tx_slots", "at least one empty slot (the gap identifies Tx0)", p.tx_slots)
    for kind, chips, bits in (("rx", p.rx_chip, p.rx_bit), ("tx", p.tx_chip, p.tx_bit)):
        if not all(0 <= c < p.n_chips for c in chips):
            raise bad(f"{kind}_chip", f"chips in 0..{p.n_chips - 1}", chips)
        if len(set(zip(chips, bits, strict=True))) != len(chips) or min(bits) < 0 or max(bits) > 7:
            raise bad(f"{kind}_bit", "distinct (chip, bit) pairs with bits in 0..7", bits)
    if not 0 < p.full_scale <= 32767:
        raise bad("full_scale", "in 1..32767 (int16 I/Q)", p.full_scale)


_SECTIONS = {
    "chirp": (
        "carrier_hz",
        "design_freq_hz",
        "n_sample",
        "n_chirp",
        "max_range_m",
        "sample_rate_hz",
        "chirp_period_s",
        "frame_rate_hz",
    ),
    "ddm": ("n_slots", "tx_slots"),
    "grid": ("fov_deg", "n_angle", "window"),
    "array": (
        "n_chips",
        "tx_az",
        "tx_el",
        "rx_az",
        "rx_el",
        "rx_chip",
        "rx_bit",
        "tx_chip",
        "tx_bit",
    ),
    "adc": ("full_scale",),
}
_FLOAT_FIELDS = {
    "carrier_hz",
    "design_freq_hz",
    "max_range_m",
    "sample_rate_hz",
    "chirp_period_s",
    "frame_rate_hz",
    "fov_deg",
}


def profile_from_dict(raw: dict[str, Any], source: str = "<dict>") -> Profile:
    """Build a profile from the TOML structure; unknown or missing keys are errors."""
    kwargs: dict[str, Any] = {}
    for key in ("name", "profile_id", "description"):
        if key not in raw:
            raise ConfigError(f"{source}: missing top-level key {key!r}")
        kwargs[key] = raw[key]
    extra = set(raw) - {"name", "profile_id", "description", *_SECTIONS}
    if extra:
        raise ConfigError(f"{source}: unknown keys {sorted(extra)}")
    for section, fields in _SECTIONS.items():
        table = raw.get(section)
        if not isinstance(table, dict):
            raise ConfigError(f"{source}: missing section [{section}]")
        unknown = set(table) - set(fields)
        if unknown:
            raise ConfigError(f"{source}: unknown keys in [{section}]: {sorted(unknown)}")
        for field in fields:
            if field not in table:
                raise ConfigError(f"{source}: missing [{section}] {field}")
            value = table[field]
            if isinstance(value, list):
                if not all(isinstance(v, int) and not isinstance(v, bool) for v in value):
                    raise ConfigError(f"{source}: [{section}] {field} must list integers")
                value = tuple(value)
            elif field in _FLOAT_FIELDS and isinstance(value, int) and not isinstance(value, bool):
                value = float(value)
            kwargs[field] = value
    return Profile(**kwargs)


def load_profile(name_or_path: str | Path) -> Profile:
    """Load a shipped profile by name (``"radial"``, ``"mini"``) or a TOML file by path."""
    path = Path(name_or_path)
    if path.suffix != ".toml":
        path = PROFILE_DIR / f"{name_or_path}.toml"
        if not path.is_file():
            shipped = sorted(p.stem for p in PROFILE_DIR.glob("*.toml"))
            raise ConfigError(f"unknown profile {str(name_or_path)!r}; shipped: {shipped}")
    try:
        raw = tomllib.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as err:
        raise ConfigError(f"cannot read profile {path}: {err}") from err
    return profile_from_dict(raw, source=str(path))


def profile_for(name_or_path: str | Path, loaded: Profile | None = None) -> Profile:
    """The profile a configuration names: ``loaded`` where a caller above has loaded it (the
    profile is loaded once and handed down as the object), else loaded now.

    A ``loaded`` profile whose name is not the shipped name configured is a ConfigError.
    """
    if loaded is None:
        return load_profile(name_or_path)
    if Path(name_or_path).suffix != ".toml" and str(name_or_path) != loaded.name:
        raise ConfigError(
            f"the configuration names profile {str(name_or_path)!r}, but the profile handed "
            f"down is {loaded.name!r}"
        )
    return loaded


def shipped_profiles() -> list[str]:
    """Names of the profiles that ship with the package."""
    return sorted(p.stem for p in PROFILE_DIR.glob("*.toml"))
