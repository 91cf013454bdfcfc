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
from .detector.targets import encode_targets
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


def _compute(
    dataset: FrameDataset, indices: Sequence[int], profile: Profile, grid: PolarGrid
) -> dict[str, Any]:
    frontend = RadarFrontend(profile)
    out: dict[str, list[Any]] = {k: [] for k in ("rd", "image", "lidar", "heat", "reg", "regmask")}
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
    stacked: dict[str, Any] = {k: np.stack(v) for k, v in out.items()}
    stacked["boxes"] = boxes
    stacked["ignore"] = ignore
    stacked["n_flagged"] = n_flagged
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
    return FrameSet(
        boxes=[flat[s] for s in spans], meta=meta, ignore=[flags[s] for s in spans], **arrays
    )


def build_frames(
    dataset: FrameDataset,
    profile: Profile,
    grid: PolarGrid,
    description: dict[str, Any],
    cache_dir: Path | None,
    workers: int = 1,
) -> FrameSet:
    """The frame set of ``dataset``, from ``cache_dir`` when a matching cache exists.

    ``description`` names everything the frames depend on; its hash names the cache entry,
    together with a fingerprint of the first frame (its ADC, image and boxes), so a changed
    simulator or dataset with the same settings never reuses stale frames.
    ``workers`` > 1 simulates in that many processes (the simulator is numpy, single-threaded).
    """
    if len(dataset) == 0:
        raise DataError("the dataset has no frames")
    first = dataset[0]
    description = {
        **description,
        "fingerprint": fingerprint(first),
        "ignore_flags": ignore_of(first) is not None,  # False: the data has none (RADIal)
    }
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
    parts = _simulate(dataset, profile, grid, workers)
    arrays: dict[str, Any] = {
        k: np.concatenate([p[k] for p in parts])
        for k in ("rd", "image", "lidar", "heat", "reg", "regmask")
    }
    arrays["boxes"] = [b for p in parts for b in p["boxes"]]
    arrays["ignore"] = [f for p in parts for f in p["ignore"]]
    if sum(p["n_flagged"] for p in parts) not in (0, len(dataset)):
        raise DataError("some frames carry ignore flags and others do not")
    if cache_dir is None:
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
    dataset: FrameDataset, profile: Profile, grid: PolarGrid, workers: int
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
        return [report(_compute(dataset, c, profile, grid)) for c in chunks]
    import multiprocessing as mp

    ctx = mp.get_context("spawn")  # a fork after torch started its threads can hang
    # Workers ignore the terminal's SIGINT: the parent's KeyboardInterrupt ends the pool,
    # and no worker prints a traceback of its own.
    with ctx.Pool(min(workers, len(chunks)), initializer=_ignore_sigint) as pool:
        tasks = [(dataset, c, profile, grid) for c in chunks]
        return [report(p) for p in pool.imap(_compute_task, tasks)]


def _compute_task(task: tuple[Any, Sequence[int], Profile, PolarGrid]) -> dict[str, Any]:
    return _compute(*task)


def _ignore_sigint() -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def _size_text(directory: Path) -> str:
    """The disk size of a cache directory, e.g. ``312 MB``."""
    size = sum(f.stat().st_size for f in directory.iterdir() if f.is_file())
    return f"{size / 1e6:.0f} MB" if size >= 1e6 else f"{size / 1e3:.0f} kB"
