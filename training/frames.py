"""Frames the detector trains on, computed once and cached on disk.

A ``FrameSet`` holds, per frame, what the model consumes and what the loss compares with:
range-Doppler cubes (the deterministic part of the radar front-end: DC removal, windows, both
FFTs; the mask acts after it, so cubes serve every layout and n_R), camera images, LiDAR pillar
grids, boxes, each box's ignore flag (``Sample.ignore``: no sensor could observe the car; all
False for data without flags, such as RADIal's recordings, and ``meta["ignore_flags"]`` then
False) and the head's targets. Building one costs the simulator's time per frame; training
then reads the cache (memory-mapped ``.npy``), so a sweep over n_R and layouts pays it once.

On disk: ``DIR/{rd,image,lidar,heat,reg,regmask}.npy``, ``DIR/boxes.npz`` (concatenated boxes,
their ignore flags and per-frame offsets) and ``DIR/meta.json`` (what made it, so a stale
cache is never reused).

Velocity labels (the velocity head's) are cached only for the runs that ask for them
(``velocity=True``: ``DIR/vreg.npy``, its targets, and ``DIR/velocity.npz``, each box's
velocity over ground and radial velocity, and each frame's ego speed), and the request is
part of the cache's description: a cache is written once by one writer and never grows
files afterwards, and every cache made without velocity keeps its key and its contents.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import shutil
import signal
import tempfile
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import numpy as np
import numpy.typing as npt
import torch

from deeperradar.hwconfig.errors import DataError
from deeperradar.hwconfig.profile import Profile

from .detector.grid import PolarGrid
from .detector.targets import encode_targets, encode_velocity_targets
from .frontend import RadarFrontend

log = logging.getLogger(__name__)

# 2: RD cubes in the (Doppler, range, Rx) layout of docs/frontend.md; 3: boxes.npz also holds
# each box's ignore flag
CACHE_VERSION = 3


class FrameSample(Protocol):
    """What a dataset item must carry (``training.data.synthetic.Sample`` and RADIal's)."""

    adc: npt.NDArray[np.complex64]
    image: npt.NDArray[np.uint8]
    lidar_grid: npt.NDArray[np.float32]
    boxes: npt.NDArray[np.float32]
    # optional: (M,) bool, the boxes no sensor could observe; absent or None: none flagged


class FrameDataset(Protocol):
    def __len__(self) -> int: ...
    def __getitem__(self, index: int) -> FrameSample: ...


@dataclass(frozen=True)
class FrameSet:
    """Cached frames of one split: arrays indexed by frame along axis 0."""

    rd: np.ndarray  # (F, C, N, R) complex64
    image: np.ndarray  # (F, H, W, 3) uint8
    lidar: np.ndarray  # (F, 4, A, N) float32
    heat: np.ndarray  # (F, A', N') float32
    reg: np.ndarray  # (F, 8, A', N') float32
    regmask: np.ndarray  # (F, A', N') float32
    boxes: list[np.ndarray]  # F x (M, 7) float32
    meta: dict[str, Any]
    ignore: list[np.ndarray] = field(default_factory=list)  # F x (M,) bool; [] = none flagged
    vreg: np.ndarray | None = None  # (F, 2, A', N') velocity targets; None: no velocity labels
    velocity: list[np.ndarray] | None = None  # F x (M, 2) float32 velocity over ground, m/s
    radial: list[np.ndarray] | None = None  # F x (M,) float32 radial velocity (Doppler), m/s
    ego_speed: np.ndarray | None = None  # (F,) float32 the radar's speed along +x, m/s

    def __post_init__(self) -> None:
        if not self.ignore and self.boxes:
            flags = [np.zeros(len(b), dtype=bool) for b in self.boxes]
            object.__setattr__(self, "ignore", flags)

    def __len__(self) -> int:
        return len(self.boxes)


def cache_key(description: dict[str, Any]) -> str:
    """A short hash of what makes a frame set (profile hash, split, size, seed, scene config)."""
    blob = json.dumps({"v": CACHE_VERSION, **description}, sort_keys=True, default=str)
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


def ignore_of(sample: FrameSample) -> np.ndarray | None:
    """The sample's ignore flags (M,) bool, or None where the dataset has none (RADIal)."""
    flags = getattr(sample, "ignore", None)
    if flags is None:
        return None
    out = np.asarray(flags, dtype=bool).reshape(-1)
    if len(out) != len(np.asarray(sample.boxes).reshape(-1, 7)):
        raise DataError(f"{len(out)} ignore flags for {len(sample.boxes)} boxes")
    return out


def fingerprint(sample: FrameSample) -> str:
    """A short hash of one frame's content (ADC, image, LiDAR grid, boxes, ignore flags)."""
    h = hashlib.sha256()
    flags = ignore_of(sample)
    for a in (sample.adc, sample.image, sample.lidar_grid, sample.boxes):
        h.update(np.ascontiguousarray(a).tobytes())
    h.update(b"no flags" if flags is None else flags.tobytes())
    return h.hexdigest()[:16]


def velocity_of(sample: FrameSample) -> tuple[np.ndarray, np.ndarray, float]:
    """A sample's velocity labels: over ground (M, 2), radial (M,) float32 and the ego speed;
    a DataError for data without them (RADIal's recordings have no 2D velocity)."""
    ground = getattr(sample, "ground_velocity", None)
    n = len(np.asarray(sample.boxes).reshape(-1, 7))
    if ground is None:
        raise DataError("the velocity head needs frames with velocity labels (the simulator's)")
    g = np.asarray(ground, np.float32).reshape(-1, 2)
    radial = np.asarray(getattr(sample, "velocity", np.zeros(0)), np.float32).reshape(-1)
    if len(g) != n or len(radial) != n:
        raise DataError(f"{len(g)} velocities and {len(radial)} radial ones for {n} boxes")
    return g, radial, float(getattr(sample, "ego_speed_mps", 0.0))


def _compute(
    dataset: FrameDataset,
    indices: Sequence[int],
    profile: Profile,
    grid: PolarGrid,
    velocity: bool = False,
) -> dict[str, Any]:
    frontend = RadarFrontend(profile)
    names = ["rd", "image", "lidar", "heat", "reg", "regmask"] + (["vreg"] if velocity else [])
    out: dict[str, list[Any]] = {k: [] for k in names}
    vel: dict[str, list[Any]] = {"velocity": [], "radial": [], "ego_speed": []}
    boxes: list[np.ndarray] = []
    ignore: list[np.ndarray] = []
    n_flagged = 0  # samples that carried flags
    with torch.no_grad():
        for i in indices:
            s = dataset[int(i)]
            adc = torch.from_numpy(np.ascontiguousarray(s.adc))[None]
            out["rd"].append(frontend.range_doppler(adc)[0].numpy())  # (C, N, R)
            out["image"].append(np.asarray(s.image, np.uint8))
            out["lidar"].append(np.asarray(s.lidar_grid, np.float32))
            heat, reg, regmask = encode_targets(s.boxes, grid)
            out["heat"].append(heat)
            out["reg"].append(reg)
            out["regmask"].append(regmask)
            boxes.append(np.asarray(s.boxes, np.float32).reshape(-1, 7))
            flags = ignore_of(s)
            n_flagged += flags is not None
            ignore.append(np.zeros(len(boxes[-1]), bool) if flags is None else flags)
            if velocity:
                for key, value in zip(vel, velocity_of(s), strict=True):
                    vel[key].append(value)
                out["vreg"].append(encode_velocity_targets(s.boxes, vel["velocity"][-1], grid))
    stacked: dict[str, Any] = {k: np.stack(v) for k, v in out.items()}
    stacked["boxes"] = boxes
    stacked["ignore"] = ignore
    stacked["n_flagged"] = n_flagged
    if velocity:
        stacked.update(vel)
    return stacked


def _write(directory: Path, arrays: dict[str, Any], meta: dict[str, Any]) -> None:
    """Write the cache into a fresh temp dir beside ``directory``, then rename it into place."""
    directory.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{directory.name}.", dir=directory.parent))
    try:
        for k in ("rd", "image", "lidar", "heat", "reg", "regmask"):
            np.save(tmp / f"{k}.npy", arrays[k])
        boxes = arrays["boxes"]
        offsets = np.cumsum([0] + [len(b) for b in boxes])
        flat = np.concatenate(boxes) if boxes else np.zeros((0, 7), np.float32)
        flags = np.concatenate(arrays["ignore"]) if boxes else np.zeros(0, bool)
        np.savez(tmp / "boxes.npz", boxes=flat.reshape(-1, 7), offsets=offsets, ignore=flags)
        if "vreg" in arrays:
            np.save(tmp / "vreg.npy", arrays["vreg"])
            np.savez(
                tmp / "velocity.npz",
                velocity=np.concatenate(arrays["velocity"] + [np.zeros((0, 2), np.float32)]),
                radial=np.concatenate(arrays["radial"] + [np.zeros(0, np.float32)]),
                ego_speed=np.asarray(arrays["ego_speed"], np.float32),
            )
        (tmp / "meta.json").write_text(json.dumps(meta, indent=1, default=str))
        if directory.exists():
            shutil.rmtree(directory)
        os.replace(tmp, directory)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


def load_frames(directory: Path) -> FrameSet:
    """Open a cache directory (arrays memory-mapped)."""
    try:
        meta = json.loads((directory / "meta.json").read_text())
        arrays = {
            k: np.load(directory / f"{k}.npy", mmap_mode="r")
            for k in ("rd", "image", "lidar", "heat", "reg", "regmask")
        }
        with np.load(directory / "boxes.npz") as z:
            flat, offsets, flags = z["boxes"], z["offsets"], z["ignore"]
    except (OSError, ValueError, KeyError, json.JSONDecodeError) as err:
        raise DataError(f"frame cache {directory} is unreadable: {err}") from err
    if flags.shape != (len(flat),) or flags.dtype != np.bool_:
        raise DataError(f"frame cache {directory}: {flags.shape} ignore flags, {len(flat)} boxes")
    spans = [slice(offsets[i], offsets[i + 1]) for i in range(len(offsets) - 1)]
    vel = _load_velocity(directory, spans) if (directory / "vreg.npy").exists() else {}
    return FrameSet(
        boxes=[flat[s] for s in spans], meta=meta, ignore=[flags[s] for s in spans], **arrays, **vel
    )


def _load_velocity(directory: Path, spans: list[slice]) -> dict[str, Any]:
    """The velocity labels of a cache made with ``velocity=True``."""
    try:
        vreg = np.load(directory / "vreg.npy", mmap_mode="r")
        with np.load(directory / "velocity.npz") as z:
            ground, radial, ego = z["velocity"], z["radial"], z["ego_speed"]
    except (OSError, ValueError, KeyError) as err:
        raise DataError(f"frame cache {directory}: velocity labels unreadable: {err}") from err
    n_box = spans[-1].stop if spans else 0
    if ground.shape != (n_box, 2) or radial.shape != (n_box,) or ego.shape != (len(spans),):
        raise DataError(f"frame cache {directory}: velocity labels do not match its boxes")
    return {
        "vreg": vreg,
        "velocity": [ground[s] for s in spans],
        "radial": [radial[s] for s in spans],
        "ego_speed": ego,
    }


def build_frames(
    dataset: FrameDataset,
    profile: Profile,
    grid: PolarGrid,
    description: dict[str, Any],
    cache_dir: Path | None,
    workers: int = 1,
    velocity: bool = False,
) -> FrameSet:
    """The frame set of ``dataset``, from ``cache_dir`` when a matching cache exists.

    ``description`` names everything the frames depend on; its hash names the cache entry,
    together with a fingerprint of the first frame (its ADC, image and boxes), so a changed
    simulator or dataset with the same settings never reuses stale frames.
    ``workers`` > 1 simulates in that many processes (the simulator is numpy, single-threaded).
    ``velocity``: also the velocity labels (named in the description, so in the key, only
    then: every cache without them keeps its key).
    """
    if len(dataset) == 0:
        raise DataError("the dataset has no frames")
    first = dataset[0]
    description = {
        **description,
        "fingerprint": fingerprint(first),
        "ignore_flags": ignore_of(first) is not None,  # False: the data has none (RADIal)
    }
    if velocity:
        velocity_of(first)  # data without velocity labels fails here, before any simulation
        description["velocity"] = True
    key = cache_key(description)
    meta = {"key": key, "n_frames": len(dataset), **description}
    if cache_dir is not None:
        directory = cache_dir / f"frames-{key}"
        if (directory / "meta.json").exists():
            frames = load_frames(directory)
            if frames.meta.get("key") == key:
                log.info(
                    "frame cache reused: %s (%d frames, %s)",
                    directory, len(frames), _size_text(directory),
                )  # fmt: skip
                return frames
    parts = _simulate(dataset, profile, grid, workers, velocity)
    stacked = ["rd", "image", "lidar", "heat", "reg", "regmask"] + (["vreg"] if velocity else [])
    arrays: dict[str, Any] = {k: np.concatenate([p[k] for p in parts]) for k in stacked}
    listed = ["boxes", "ignore"] + (["velocity", "radial", "ego_speed"] if velocity else [])
    for k in listed:
        arrays[k] = [b for p in parts for b in p[k]]
    if sum(p["n_flagged"] for p in parts) not in (0, len(dataset)):
        raise DataError("some frames carry ignore flags and others do not")
    if cache_dir is None:
        if velocity:
            arrays["ego_speed"] = np.asarray(arrays["ego_speed"], np.float32)
        return FrameSet(meta=meta, **arrays)
    directory = cache_dir / f"frames-{key}"
    _write(directory, arrays, meta)
    size = _size_text(directory)
    log.info("frame cache built: %s (%d frames, %s)", directory, len(dataset), size)
    return load_frames(directory)


# A progress line about every this many frames, and at the end: the cache build takes a
# minute or more on 2 cores, and a silent minute looks like a hang.
PROGRESS_CHUNK = 16


def _simulate(
    dataset: FrameDataset, profile: Profile, grid: PolarGrid, workers: int, velocity: bool
) -> list[dict[str, Any]]:
    """Compute every frame in chunks (in ``workers`` processes when > 1), logging progress."""
    n = len(dataset)
    chunks = [list(c) for c in np.array_split(np.arange(n), -(-n // PROGRESS_CHUNK)) if len(c)]
    t0 = time.perf_counter()
    done = 0

    def report(part: dict[str, Any]) -> dict[str, Any]:
        nonlocal done
        done += len(part["boxes"])
        log.info(
            "frame cache: %d/%d frames simulated (%d%%), %.0f s",
            done, n, 100 * done // n, time.perf_counter() - t0,
        )  # fmt: skip
        return part

    if workers <= 1 or len(chunks) == 1:
        return [report(_compute(dataset, c, profile, grid, velocity)) for c in chunks]
    import multiprocessing as mp

    ctx = mp.get_context("spawn")  # a fork after torch started its threads can hang
    # Workers ignore the terminal's SIGINT: the parent's KeyboardInterrupt ends the pool,
    # and no worker prints a traceback of its own.
    with ctx.Pool(min(workers, len(chunks)), initializer=_ignore_sigint) as pool:
        tasks = [(dataset, c, profile, grid, velocity) for c in chunks]
        return [report(p) for p in pool.imap(_compute_task, tasks)]


def _compute_task(task: tuple[Any, Sequence[int], Profile, PolarGrid, bool]) -> dict[str, Any]:
    return _compute(*task)


def _ignore_sigint() -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def _size_text(directory: Path) -> str:
    """The disk size of a cache directory, e.g. ``312 MB``."""
    size = sum(f.stat().st_size for f in directory.iterdir() if f.is_file())
    return f"{size / 1e6:.0f} MB" if size >= 1e6 else f"{size / 1e3:.0f} kB"
