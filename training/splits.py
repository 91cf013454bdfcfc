"""The train / validation / test splits of an experiment, and the seal on the test split.

The splits are disjoint by construction: a synthetic frame of split ``s`` and index ``i`` is
drawn from ``SeedSequence([data_seed, split_id(s), i])`` (``training.data.synthetic``), so
the three splits live in distinct seed spaces, and the frame cache of each split is keyed by
its name. :func:`split_manifest` records that seed space per split and checks it on the
frames themselves: no frame's content hash (boxes and image) appears in two splits.

Every read of a split by an experiment goes through :func:`load_split`, which names its
purpose (``train``, ``select``: validation for a choice, ``report``: validation or training AP
of a reported run, ``final``: the one test evaluation) and appends one line to an access log,
so the order of reads can be checked afterwards. The test split is sealed: it loads only for
purpose ``final`` and only after :func:`unseal_test` in this process, which the experiment
calls once every choice has been written down.
"""

from __future__ import annotations

import hashlib
import json
import os
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from deeperradar.hwconfig.errors import ConfigError, DataError
from deeperradar.hwconfig.profile import Profile

from .choices import DATA_CONDITIONS
from .config import TrainConfig
from .frames import FrameSet

SPLITS = ("train", "val", "test")
PURPOSES = ("train", "select", "report", "final")
SPLIT_IDS = {"train": 0, "val": 1, "test": 2}  # as training.data.synthetic draws them

_state: dict[str, Any] = {"test_open": False, "log": None}


@dataclass(frozen=True)
class SplitPlan:
    """Sizes, data seed and simulated condition of the three splits (validation >= 1 frame,
    test >= 1 frame; ``condition``: ``training.data.conditions`` or ``mixed``, the same for all
    three)."""

    n_train: int
    n_val: int
    n_test: int
    data_seed: int = 0
    condition: str = "clear"

    def __post_init__(self) -> None:
        if self.n_train < 1 or self.n_val < 1 or self.n_test < 1:
            raise ConfigError(
                f"every split needs frames, got train {self.n_train}, val {self.n_val}, "
                f"test {self.n_test}"
            )
        if self.condition not in DATA_CONDITIONS:
            raise ConfigError(
                f"unknown condition {self.condition!r}; known: {', '.join(DATA_CONDITIONS)}"
            )

    def seed_space(self, split: str) -> list[int]:
        """The entropy prefix every frame of ``split`` is drawn from (frame i appends i)."""
        return [self.data_seed, SPLIT_IDS[split]]


def set_access_log(path: Path | None) -> None:
    """Where this process appends its split reads (None: no log)."""
    _state["log"] = None if path is None else Path(path)


def unseal_test() -> None:
    """Open the test split in this process: call only when every choice is written down."""
    _state["test_open"] = True
    record_event("unseal-test")


def seal_test() -> None:
    _state["test_open"] = False


def event_line(event: str, **fields: Any) -> str:
    """One access-log event as its JSON line (time, process, event, fields)."""
    return json.dumps({"t": time.time(), "pid": os.getpid(), "event": event, **fields})


def record_event(event: str, **fields: Any) -> None:
    """Append one event to the access log (one short line: atomic under O_APPEND)."""
    path = _state["log"]
    if path is None:
        return
    line = event_line(event, **fields)
    fd = os.open(path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
    try:
        os.write(fd, (line + "\n").encode())
    finally:
        os.close(fd)


def access_log() -> Path | None:
    """Where this process logs its split reads now (None: nowhere)."""
    log: Path | None = _state["log"]
    return log


def read_test_outside_experiment(
    config: TrainConfig,
    profile: Profile,
    cache_dir: Path | None,
    run: str,
    log_path: Path,
    why: str,
    workers: int = 1,
    tx: Sequence[int] | None = None,
) -> FrameSet:
    """One read of the test split that a user asked for outside an experiment (the end of a
    plain ``deeperradar-train`` run, ``deeperradar-eval --split test``): unsealed for this read
    alone and logged with its reason, in this process's access log or else ``log_path``."""
    own = _state["log"] is None
    if own:
        set_access_log(log_path)
    was_open = _state["test_open"]
    record_event("unseal-test", run=run, why=why)
    _state["test_open"] = True
    try:
        return load_split(config, profile, "test", "final", cache_dir, run, workers, tx)
    finally:
        _state["test_open"] = was_open
        if own:
            set_access_log(None)


def read_access_log(path: Path) -> list[dict[str, Any]]:
    """The events of an access log, in the order they were written."""
    if not path.exists():
        return []
    return [json.loads(ln) for ln in path.read_text().splitlines() if ln.strip()]


def load_split(
    config: TrainConfig,
    profile: Profile,
    split: str,
    purpose: str,
    cache_dir: Path | None,
    run: str = "",
    workers: int = 1,
    tx: Sequence[int] | None = None,
) -> FrameSet:
    """The cached frames of ``split`` for ``purpose`` (the test split only when unsealed);
    ``tx``: frames where only those Tx transmitted (``selection.frames_for``)."""
    from .selection import frames_for

    if split not in SPLITS or purpose not in PURPOSES:
        raise ConfigError(f"split must be one of {SPLITS} and purpose one of {PURPOSES}")
    if split == "test" and (purpose != "final" or not _state["test_open"]):
        raise ConfigError(
            f"the test split is sealed until the final evaluation (asked for {purpose!r} by "
            f"run {run!r})"
        )
    if purpose == "final" and split != "test":
        raise ConfigError(f"purpose 'final' reads the test split, not {split!r}")
    extra = {} if tx is None else {"tx": [int(t) for t in tx]}
    record_event("read", split=split, purpose=purpose, run=run, **extra)
    return frames_for(config, profile, split, cache_dir, workers, tx)


def frame_hashes(frames: FrameSet) -> list[str]:
    """A content hash per frame (its boxes and camera image)."""
    out = []
    for i in range(len(frames)):
        h = hashlib.sha256(np.ascontiguousarray(frames.boxes[i]).tobytes())
        h.update(np.ascontiguousarray(frames.image[i]).tobytes())
        out.append(h.hexdigest()[:16])
    return out


def split_manifest(plan: SplitPlan, frames: dict[str, FrameSet]) -> dict[str, Any]:
    """What each split is (size, seed space, cache key, content digest); raises DataError
    when a frame appears in two splits."""
    seen: dict[str, str] = {}
    out: dict[str, Any] = {"data_seed": plan.data_seed}
    if plan.condition != "clear":  # clear: the manifest of the splits made before conditions
        out["condition"] = plan.condition
    for split, fs in frames.items():
        hashes = frame_hashes(fs)
        for h in hashes:
            if h in seen and seen[h] != split:
                raise DataError(f"a frame of split {split!r} also appears in {seen[h]!r}")
            seen[h] = split
        out[split] = {
            "n_frames": len(fs),
            "seed_space": plan.seed_space(split),
            "cache_key": fs.meta.get("key"),
            "n_boxes": int(sum(len(b) for b in fs.boxes)),
            "digest": hashlib.sha256("".join(hashes).encode()).hexdigest()[:16],
        }
    out["disjoint"] = True
    return out
