"""Where the emulated radar's ADC frames come from: the point-scatterer simulator or a replay.

A source hands the streamer one frame at a time as wire-layout bytes (``hwconfig.adc``) of
exactly the Rx it is asked for: ``frame(index, rx, tx) -> bytes``, and says which Tx those
bytes were transmitted by: ``transmitters(tx)``. The simulator synthesises only the enabled
Tx (``hwconfig.physics``), so it is ``tx``; a replay holds what was recorded, whatever the
radar is told now, and the streamer's frame headers carry that, so a receiver configured for
another Tx set refuses the frames (``wrong_tx``) instead of decoding them with the wrong gap.

Replay directory format (``deeperradar-adc-replay``, version 1)::

    <dir>/index.json            {"format": "deeperradar-adc-replay", "version": 1,
                                 "profile": "mini", "profile_hash": "<16 hex>",
                                 "rx": [0, 2, 5], "tx": [0, ..., 11],
                                 "frames": ["frame_000000.bin", ...],
                                 "timestamps_s": [0.0, 0.1, ...]}      (optional)
    <dir>/frame_000000.bin      one frame of len(rx) receivers, wire layout of hwconfig.adc
                                (int16 LE, order chirp, rx, sample, I/Q), exactly
                                adc.frame_nbytes(profile, len(rx)) bytes

Frame entries are plain file names in ``<dir>`` (an index naming a file elsewhere is
refused). ``ReplayWriter`` writes every file under a temporary name and renames it when
complete, so a full disk never leaves a partial frame or index under its real name.

Replaying with an Rx set that is a subset of the recorded one streams only those Rx (what a
radar does when told to disable receivers); any other Rx set is an error. A replay cannot
switch transmitters (the Tx signals are summed in every sample): asked for another Tx set it
streams the recorded one, says so in every frame header, and logs a warning once.
"""

from __future__ import annotations

import json
import logging
import math
from collections import OrderedDict
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from ..adc import IqArray, frame_nbytes, pack_frame, unpack_frame
from ..errors import ConfigError, FrameError
from ..files import write_atomic
from ..geometry import validate_rx, validate_tx
from ..physics import Scatterers, simulate_frame_int16
from ..profile import Profile, load_profile

log = logging.getLogger(__name__)

REPLAY_FORMAT = "deeperradar-adc-replay"
REPLAY_VERSION = 1
INDEX_NAME = "index.json"


class AdcSource(Protocol):
    """Anything that yields wire-layout ADC frames of a requested Rx set."""

    @property
    def profile(self) -> Profile: ...

    def frame(self, index: int, rx: tuple[int, ...], tx: tuple[int, ...]) -> bytes:
        """Wire bytes of frame ``index`` for Rx ``rx`` (ascending) with Tx ``tx`` enabled."""
        ...

    def transmitters(self, tx: tuple[int, ...]) -> tuple[int, ...]:
        """The Tx whose signal ``frame(..., tx)`` holds (what the frame header must say)."""
        ...


def default_scene(profile: Profile) -> Scatterers:
    """Three point targets placed relative to the profile's range, field of view and velocity."""
    fov = math.radians(profile.fov_deg)
    amp = profile.full_scale / 64.0  # 12 Tx x 3 targets stay below full scale
    return Scatterers(
        range_m=np.array([0.2, 0.45, 0.7]) * profile.max_range_m,
        azimuth_rad=np.array([-0.5, 0.0, 0.4]) * fov,
        velocity_mps=np.array([0.3, -0.2, 0.1]) * profile.slot_velocity_mps,
        amplitude=np.array([amp, 0.7 * amp, 0.5 * amp]),
    )


class SimulatedSource:
    """Frames synthesised by ``hwconfig.physics``: point scatterers -> int16, enabled Rx only.

    Synthesis of a large frame (radial, 16 Rx: 8 MiB) costs tens of milliseconds, so each Rx/Tx
    set gets a small ring of precomputed frames (the scene advances by one frame period per
    ring slot) filled lazily, one slot per request; the ring is kept under
    ``ring_budget_bytes`` and at most ``max_sets`` Rx/Tx sets are cached.
    """

    def __init__(
        self,
        profile: Profile,
        seed: int = 0,
        scene: Scatterers | None = None,
        noise_std: float | None = None,
        n_ring: int = 4,
        ring_budget_bytes: int = 32 << 20,
        max_sets: int = 4,
    ) -> None:
        if n_ring < 1 or max_sets < 1 or ring_budget_bytes < 1:
            raise ConfigError("n_ring, max_sets and ring_budget_bytes must be >= 1")
        self._profile = profile
        self._seed = seed
        self._scene = default_scene(profile) if scene is None else scene
        self._noise_std = profile.full_scale / 1000.0 if noise_std is None else noise_std
        self._n_ring = n_ring
        self._budget = ring_budget_bytes
        self._max_sets = max_sets
        self._rings: OrderedDict[tuple[tuple[int, ...], tuple[int, ...]], list[bytes | None]] = (
            OrderedDict()
        )

    @property
    def profile(self) -> Profile:
        return self._profile

    def transmitters(self, tx: tuple[int, ...]) -> tuple[int, ...]:
        """Exactly ``tx``: only the enabled Tx are synthesised."""
        return tuple(validate_tx(self._profile, tx))

    def ring_size(self, n_r: int) -> int:
        """Distinct frames cached for an Rx set of ``n_r`` receivers."""
        return max(1, min(self._n_ring, self._budget // frame_nbytes(self._profile, n_r)))

    def frame(self, index: int, rx: tuple[int, ...], tx: tuple[int, ...]) -> bytes:
        key = (tuple(validate_rx(self._profile, rx)), tuple(tx))
        ring = self._rings.get(key)
        if ring is None:
            ring = [None] * self.ring_size(len(key[0]))
            self._rings[key] = ring
            while len(self._rings) > self._max_sets:
                self._rings.popitem(last=False)
        else:
            self._rings.move_to_end(key)
        slot = index % len(ring)
        cached = ring[slot]
        if cached is None:
            cached = pack_frame(self.synthesise(slot, key[0], key[1]))
            ring[slot] = cached
        return cached

    def synthesise(self, slot: int, rx: Sequence[int], tx: Sequence[int]) -> IqArray:
        """int16 I/Q (n_chirp, n_sample, len(rx), 2) of ring slot ``slot`` (deterministic)."""
        s = self._scene
        dt = slot * self._profile.frame_period_s
        scene = Scatterers(
            range_m=np.maximum(np.asarray(s.range_m) + np.asarray(s.velocity_mps) * dt, 0.0),
            azimuth_rad=s.azimuth_rad,
            velocity_mps=s.velocity_mps,
            amplitude=s.amplitude,
            elevation_rad=s.elevation_rad,
        )
        rng = np.random.default_rng([self._seed, slot])
        return simulate_frame_int16(self._profile, scene, rx, tx, self._noise_std, rng)


def _read_index(directory: Path) -> dict[str, Any]:
    path = directory / INDEX_NAME
    try:
        index = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
        raise FrameError(f"cannot read replay index {path}: {err}") from err
    if not isinstance(index, dict) or index.get("format") != REPLAY_FORMAT:
        raise FrameError(f"{path}: not a {REPLAY_FORMAT!r} index")
    if index.get("version") != REPLAY_VERSION:
        raise FrameError(f"{path}: version must be {REPLAY_VERSION}, got {index.get('version')!r}")
    for key, kind in (("profile", str), ("profile_hash", str), ("rx", list), ("frames", list)):
        if not isinstance(index.get(key), kind):
            raise FrameError(f"{path}: key {key!r} must be a {kind.__name__}")
    if not index["frames"]:
        raise FrameError(f"{path}: lists no frames")
    for name in index["frames"]:
        _check_frame_name(path, name)
    return index


def _check_frame_name(index_path: Path, name: object) -> None:
    """A frame file must be a plain file name inside the replay directory: an index may not
    point at files elsewhere (``../``, absolute paths, sub-directories)."""
    if (
        not isinstance(name, str)
        or not name
        or name in (".", "..")
        or "/" in name
        or "\\" in name
        or "\0" in name
        or Path(name).is_absolute()
    ):
        raise FrameError(
            f"{index_path}: frame entries must be file names inside the replay directory, "
            f"got {name!r}"
        )


class ReplaySource:
    """Frames replayed in a loop from a ``deeperradar-adc-replay`` directory (module doc)."""

    def __init__(self, directory: str | Path, profile: Profile | None = None) -> None:
        self._dir = Path(directory)
        index = _read_index(self._dir)
        self._profile = load_profile(index["profile"]) if profile is None else profile
        if index["profile_hash"] != self._profile.hash:
            raise FrameError(
                f"replay {self._dir} was recorded on profile hash {index['profile_hash']}, "
                f"the profile {self._profile.name!r} here has {self._profile.hash}"
            )
        self.rx: tuple[int, ...] = tuple(validate_rx(self._profile, index["rx"]))
        try:
            self.tx: tuple[int, ...] = tuple(
                validate_tx(self._profile, index.get("tx", range(self._profile.n_tx)))
            )
        except ConfigError as err:
            raise FrameError(f"replay {self._dir}: {err}") from err
        self._warned_tx: tuple[int, ...] | None = None
        self.files = [self._dir / str(name) for name in index["frames"]]
        self._nbytes = frame_nbytes(self._profile, len(self.rx))

    @property
    def profile(self) -> Profile:
        return self._profile

    def __len__(self) -> int:
        return len(self.files)

    def cache_key(self, index: int, rx: tuple[int, ...]) -> tuple[int, tuple[int, ...]]:
        """What identifies the bytes of ``frame(index, rx)``: a recording does not change
        while it is replayed, so the streamer may reuse a frame it has sealed before."""
        return index % len(self.files), tuple(rx)

    def transmitters(self, tx: tuple[int, ...]) -> tuple[int, ...]:
        """The recorded Tx, whatever ``tx`` asks for (warned once per requested set)."""
        want = tuple(tx)
        if want != self.tx and want != self._warned_tx:
            self._warned_tx = want
            log.warning(
                "replay %s was recorded with Tx %s; asked for Tx %s it cannot switch "
                "transmitters: frames go out marked with the recorded Tx",
                self._dir,
                list(self.tx),
                list(want),
            )
        return self.tx

    def frame(self, index: int, rx: tuple[int, ...], tx: tuple[int, ...]) -> bytes:
        """Frame ``index`` (modulo the recording) restricted to ``rx``; it holds the recorded
        Tx whatever ``tx`` asks for (``transmitters`` says so to the streamer)."""
        path = self.files[index % len(self.files)]
        try:
            raw = path.read_bytes()
        except OSError as err:
            raise FrameError(f"cannot read replay frame {path}: {err}") from err
        if len(raw) != self._nbytes:
            raise FrameError(f"{path}: expected {self._nbytes} bytes, got {len(raw)}")
        want = tuple(rx)
        if want == self.rx:
            return raw
        if not set(want) <= set(self.rx):
            raise FrameError(f"replay holds Rx {list(self.rx)}; cannot stream Rx {list(want)}")
        iq = unpack_frame(raw, self._profile, len(self.rx))  # (C, N, R_rec, 2)
        cols = [self.rx.index(r) for r in want]
        return pack_frame(np.ascontiguousarray(iq[:, :, cols, :]))


class ReplayWriter:
    """Records frames into a replay directory; ``close()`` writes the index.

    The directory may exist but must not hold a replay already (an index or frame files):
    a new recording never overwrites an old one.
    """

    def __init__(
        self,
        directory: str | Path,
        profile: Profile,
        rx: Sequence[int] | None = None,
        tx: Sequence[int] | None = None,
    ) -> None:
        self._dir = Path(directory)
        try:
            self._dir.mkdir(parents=True, exist_ok=True)
        except OSError as err:
            raise ConfigError(f"cannot create replay directory {self._dir}: {err}") from err
        if (self._dir / INDEX_NAME).exists() or any(self._dir.glob("frame_*.bin")):
            raise ConfigError(f"{self._dir} already holds a replay; record into a new directory")
        self._profile = profile
        self.rx = validate_rx(profile, rx)
        self.tx = validate_tx(profile, tx)
        self._frames: list[str] = []
        self._stamps: list[float] = []

    def append(self, frame: IqArray | bytes | memoryview, timestamp_s: float | None = None) -> Path:
        """Write one frame (int16 I/Q, or wire bytes of the writer's Rx) as the next file."""
        raw = frame if isinstance(frame, bytes | memoryview) else pack_frame(frame)
        expected = frame_nbytes(self._profile, len(self.rx))
        if len(raw) != expected:
            raise FrameError(f"frame of {len(self.rx)} Rx must be {expected} bytes, got {len(raw)}")
        name = f"frame_{len(self._frames):06d}.bin"
        path = self._dir / name
        _write_atomic(path, bytes(raw), "replay frame")
        self._frames.append(name)
        stamp = len(self._stamps) * self._profile.frame_period_s
        self._stamps.append(stamp if timestamp_s is None else timestamp_s)
        return path

    def close(self) -> Path:
        """Write ``index.json`` and return its path."""
        index = {
            "format": REPLAY_FORMAT,
            "version": REPLAY_VERSION,
            "profile": self._profile.name,
            "profile_hash": self._profile.hash,
            "rx": self.rx,
            "tx": self.tx,
            "frames": self._frames,
            "timestamps_s": self._stamps,
        }
        path = self._dir / INDEX_NAME
        _write_atomic(path, (json.dumps(index, indent=1) + "\n").encode(), "replay index")
        return path


def _write_atomic(path: Path, data: bytes, what: str) -> None:
    """Write ``data`` to a hidden temporary file beside ``path``, then rename it to ``path``:
    a full disk leaves either the whole file or no file by that name, never a partial one."""
    try:
        write_atomic(path, data)
    except OSError as err:
        raise FrameError(f"cannot write {what} {path}: {err}") from err


def write_replay(
    directory: str | Path,
    profile: Profile,
    frames: Iterable[IqArray | bytes],
    rx: Sequence[int] | None = None,
    tx: Sequence[int] | None = None,
) -> Path:
    """Write a whole replay directory from int16 I/Q frames; returns the directory."""
    writer = ReplayWriter(directory, profile, rx, tx)
    for f in frames:
        writer.append(f)
    writer.close()
    return Path(directory)
