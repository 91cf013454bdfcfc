"""Ignore flags for a prediction dump of simulated frames that was written without them.

A dump written before the frames carried ignore flags (``Sample.ignore``) scores every car as
a miss. The flags are a deterministic function of the simulator's (profile, seed, split,
index, scene preset), so they can be regenerated: :func:`attach_ignore` draws each dumped
frame's scene and LiDAR scan again (no radar, no camera rendering), checks that the
regenerated boxes are the dump's ground truth (same count, each coordinate within ``tol``:
dumps may round boxes to millimetres), and returns the frames with their flags. A dump of
other frames (another seed, preset or simulator version) is refused, never relabelled.

The dataset is a :class:`DumpDataset`, read by :func:`dataset_from_json` from one of:

- its own fields: ``{"profile": "mini", "split": "test", "seed": 0, "preset": "realistic"}``
  (optional ``radial_layouts``, ``start``: the dataset index of frame id 0, ``condition``:
  ``training.data.conditions`` or ``mixed``, default clear);
- ``{"dataset": {...}}`` with those fields (the metrics JSON of ``deeperradar-eval``);
- a run record or checkpoint config ``{"config": {"profile": ..., "data": {...}}}`` (a
  training config: ``data.data_seed``, ``data.radial_layouts``; synthetic source only),
  which names no split (pass it) and no preset (training uses the default, ``realistic``).

Frame ids must be integers: frame id ``k`` is dataset index ``start + k``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from deeperradar.hwconfig.errors import ConfigError, DataError
from deeperradar.training.data.conditions import CLEAR_NAME, condition
from deeperradar.training.data.mixed import MIXED_NAME, MixedConditions
from deeperradar.training.data.radar_scene import PRESETS
from deeperradar.training.data.scenes import SPLITS
from deeperradar.training.eval.preds import FramePredictions

DEFAULT_TOL = 1e-3  # dumps round boxes to 3 decimals; a float32 box is far closer than this


@dataclass(frozen=True)
class DumpDataset:
    """Which simulated frames a dump holds: frame id k is index ``start + k`` of this split."""

    profile: str
    split: str
    seed: int
    preset: str = "realistic"
    radial_layouts: bool = False
    start: int = 0
    condition: str = CLEAR_NAME

    def __post_init__(self) -> None:
        if self.condition != MIXED_NAME:
            condition(self.condition)  # an unknown name: ConfigError
        if self.split not in SPLITS:
            raise ConfigError(f"split must be one of {SPLITS}, got {self.split!r}")
        if self.preset not in PRESETS:
            raise ConfigError(f"scene preset must be one of {PRESETS}, got {self.preset!r}")
        for name in ("seed", "start"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or (name == "start" and v < 0):
                raise ConfigError(f"dataset {name} must be a non-negative integer, got {v!r}")

    def to_json(self) -> dict[str, Any]:
        out: dict[str, Any] = {
            "profile": self.profile,
            "split": self.split,
            "seed": self.seed,
            "preset": self.preset,
            "radial_layouts": self.radial_layouts,
            "start": self.start,
        }
        if self.condition != CLEAR_NAME:  # clear: the spec of a dump made before conditions
            out["condition"] = self.condition
        return out


def dataset_from_json(obj: Any, split: str | None = None) -> DumpDataset:
    """The dataset a JSON object names (see the module doc); ``split`` overrides or supplies
    the split."""
    if not isinstance(obj, dict):
        raise ConfigError(f"a dataset spec must be a JSON object, got {type(obj).__name__}")
    if isinstance(obj.get("dataset"), dict):
        obj = obj["dataset"]
    elif isinstance(obj.get("config"), dict):
        cfg = obj["config"]
        data = cfg.get("data") if isinstance(cfg.get("data"), dict) else {}
        if data.get("source", "synthetic") != "synthetic":
            raise ConfigError(f"frames of source {data.get('source')!r} have no simulator flags")
        if "data_seed" not in data or "profile" not in cfg:
            raise ConfigError('a training config needs "profile" and "data.data_seed"')
        obj = {
            "profile": cfg["profile"],
            "seed": data["data_seed"],
            "radial_layouts": bool(data.get("radial_layouts", False)),
            "condition": data.get("condition", CLEAR_NAME),
        }
    fields = {**obj, **({"split": split} if split is not None else {})}
    missing = [k for k in ("profile", "split", "seed") if k not in fields]
    if missing:
        raise ConfigError(f"the dataset spec lacks {missing} (pass the split if it is missing)")
    known = set(DumpDataset.__dataclass_fields__)
    unknown = sorted(set(fields) - known)
    if unknown:
        raise ConfigError(f"unknown dataset spec fields {unknown}; known: {sorted(known)}")
    return DumpDataset(**fields)


def dataset_spec(config: Any, split: str) -> DumpDataset | None:
    """The spec of a training config's split (``training.config.TrainConfig``; the frames
    ``training.selection.dataset_for`` builds), or None where they are not simulated."""
    if config.data.source != "synthetic":
        return None
    return dataset_from_json(
        {"config": {"profile": config.profile, "data": vars(config.data)}}, split=split
    )


def _simulator(spec: DumpDataset, size: int) -> Any:
    from deeperradar.training.data import SceneConfig, SyntheticDataset

    def simulator(cond: Any) -> Any:
        scene = SceneConfig.preset(
            spec.preset, use_radial_labels=spec.radial_layouts, condition=cond
        )
        return SyntheticDataset(spec.profile, spec.split, seed=spec.seed, size=size, config=scene)

    if spec.condition == MIXED_NAME:
        return MixedConditions(simulator)
    return simulator(condition(spec.condition))


def regenerate_labels(
    spec: DumpDataset, frame_ids: Sequence[int]
) -> list[tuple[np.ndarray, np.ndarray]]:
    """Boxes (M, 7) and ignore flags (M,) of each frame id, drawn again by the simulator."""
    ids = [int(k) for k in frame_ids]
    if not ids:
        return []
    ds = _simulator(spec, spec.start + max(ids) + 1)
    return [ds.labels(spec.start + k) for k in ids]


def attach_ignore(
    frames: Sequence[FramePredictions], spec: DumpDataset, tol: float = DEFAULT_TOL
) -> list[FramePredictions]:
    """The dump's frames with the simulator's ignore flags; raises ``DataError`` where a
    frame's ground truth is not the regenerated one (another dataset or simulator)."""
    for f in frames:
        if isinstance(f.frame, str) or f.frame < 0:
            raise DataError(f"frame id {f.frame!r}: rescoring needs dataset indices (ints >= 0)")
    labels = regenerate_labels(spec, [int(f.frame) for f in frames])
    out = []
    for f, (boxes, flags) in zip(frames, labels, strict=True):
        if boxes.shape != f.gt.shape or not np.allclose(boxes, f.gt, rtol=0.0, atol=tol):
            raise DataError(
                f"frame {f.frame}: the dump's {len(f.gt)} ground-truth boxes are not the "
                f"{len(boxes)} the simulator draws for {spec.to_json()}: wrong dataset spec, "
                "or the simulator changed since the dump was written"
            )
        out.append(replace(f, ignore=flags))
    return out
