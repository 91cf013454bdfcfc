"""Training checkpoints: written atomically, carrying their own config, loaded weights-only.

A checkpoint is a ``torch.save`` dict of tensors and plain values only, so it loads with
``torch.load(weights_only=True)`` (no code runs from the file): the training config as JSON,
the profile's name and hash, model weights, the optimizer state, the RNG state, the step and
the metrics so far. ``save_checkpoint`` writes a temp file, fsyncs it, keeps the previous
checkpoint as ``<name>.prev`` and renames the new one into place, so a kill at any moment leaves a
complete checkpoint behind.
"""

from __future__ import annotations

import json
import os
import pickle
import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch

from deeperradar.hwconfig.errors import CheckpointError
from deeperradar.hwconfig.files import atomic_path
from deeperradar.hwconfig.profile import Profile, load_profile

from .config import TrainConfig
from .model import DeeperRadarModel

FORMAT = "deeperradar-checkpoint"
FORMAT_VERSION = 1
REQUIRED = ("format", "version", "config", "profile", "model", "step")


def previous_path(path: Path) -> Path:
    return path.with_name(path.name + ".prev")


def save_checkpoint(path: Path, payload: dict[str, Any]) -> Path:
    """Write ``payload`` (plus format tags) to ``path`` atomically; the old file becomes .prev."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    full = {"format": FORMAT, "version": FORMAT_VERSION, **payload}
    try:
        with atomic_path(path, fsync=True) as tmp:
            torch.save(full, tmp)
            if path.exists():
                os.replace(path, previous_path(path))
    except OSError as err:
        raise CheckpointError(f"could not write checkpoint {path}: {err}") from err
    return path


def _first_line(err: BaseException) -> str:
    text = str(err).strip()
    return text.splitlines()[0] if text else type(err).__name__


def read_payload(path: Path) -> dict[str, Any]:
    """The raw checkpoint dict, validated for format and keys (weights-only load)."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"checkpoint {path} does not exist or is not a file")
    try:
        raw = torch.load(path, map_location="cpu", weights_only=True)
    except (
        RuntimeError,
        EOFError,
        OSError,
        ValueError,
        KeyError,
        IndexError,
        zipfile.BadZipFile,
    ) as err:
        raise CheckpointError(
            f"{path} is not a readable checkpoint (corrupt, truncated or another format): "
            f"{_first_line(err)}"
        ) from err
    except pickle.UnpicklingError as err:  # also what weights_only raises for pickled code
        raise CheckpointError(
            f"{path} is not a readable checkpoint (not a torch.save file, or it holds objects "
            f"a weights-only load refuses): {_first_line(err)}"
        ) from err
    if not isinstance(raw, dict) or raw.get("format") != FORMAT:
        raise CheckpointError(f"{path} is not a {FORMAT} file")
    missing = [k for k in REQUIRED if k not in raw]
    if missing:
        raise CheckpointError(f"checkpoint {path} lacks {missing}")
    if raw["version"] != FORMAT_VERSION:
        raise CheckpointError(
            f"checkpoint {path} has format version {raw['version']}, expected {FORMAT_VERSION}"
        )
    return raw


@dataclass
class Checkpoint:
    """A loaded checkpoint: its config, the rebuilt model with its weights, and the rest."""

    path: Path
    config: TrainConfig
    profile: Profile
    model: DeeperRadarModel
    step: int
    metrics: dict[str, Any]
    payload: dict[str, Any]


def check_profile(raw: dict[str, Any], profile: Profile, source: Path) -> None:
    """Refuse a checkpoint whose profile hash differs from ``profile``'s."""
    got = raw["profile"].get("hash")
    if got != profile.hash:
        raise CheckpointError(
            f"checkpoint {source} was trained for profile {raw['profile'].get('name')!r} "
            f"(hash {got}), not {profile.name!r} (hash {profile.hash})"
        )


def load_checkpoint(path: str | Path, profile: Profile | str | None = None) -> Checkpoint:
    """Rebuild the model of a checkpoint; ``profile`` (if given) must match its hash.

    A ``Profile`` given is the checkpoint's profile as the caller loaded it: used as it is,
    not loaded again."""
    path = Path(path)
    raw = read_payload(path)
    try:
        config = TrainConfig.from_json(raw["config"])
    except (ValueError, TypeError) as err:
        raise CheckpointError(f"checkpoint {path} has an invalid config: {err}") from err
    own = profile if isinstance(profile, Profile) else load_profile(config.profile)
    check_profile(raw, own, path)
    if isinstance(profile, str):
        check_profile(raw, load_profile(profile), path)
    model = DeeperRadarModel(own, config.model)
    try:
        model.load_state_dict(raw["model"])
    except (RuntimeError, KeyError) as err:
        raise CheckpointError(f"checkpoint {path}: weights do not fit its config: {err}") from err
    model.eval()
    metrics = json.loads(raw.get("metrics", "{}"))
    return Checkpoint(path, config, own, model, int(raw["step"]), metrics, raw)
