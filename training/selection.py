"""Which frames a run reads: the dataset of a split, its frame cache, and each step's batch.

``dataset_for`` picks the simulator or the RADIal recordings for a configuration's split,
``frames_for`` caches every sensor of it once (so every stack shares one cache),
``batch_order`` is the frames of one step (a pure function of the seed and the step, so a
resumed run reads the same order), and ``to_tensors`` hands them to the model.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import Tensor

from deeperradar.hwconfig.ddm_code import as_decodable
from deeperradar.hwconfig.errors import ConfigError, DataError
from deeperradar.hwconfig.profile import Profile

from .config import TrainConfig
from .data import SceneConfig, SyntheticDataset
from .data.conditions import CLEAR_NAME, Condition, condition
from .data.mixed import MIXED_NAME, MixedConditions, describe_mix
from .detector.grid import PolarGrid
from .frames import FrameSet, build_frames
from .model import DeeperRadarModel


def dataset_for(
    config: TrainConfig, profile: Profile, split: str, tx: Sequence[int] | None = None
) -> Any:
    """The map-style dataset of a split: the simulator, or RADIal recordings.

    ``tx``: the Tx that transmit in the simulated radar (None: all); recordings cannot be
    transmitted again with other Tx, so RADIal refuses a Tx subset.
    """
    data = config.data
    size = {"train": data.n_train, "val": data.n_val, "test": data.n_test}[split]
    if data.source == "synthetic":

        def simulator(cond: Condition) -> SyntheticDataset:
            scene = SceneConfig(use_radial_labels=data.radial_layouts, condition=cond)
            return SyntheticDataset(
                profile, split, seed=data.data_seed, size=size, config=scene, tx=tx
            )

        if data.condition == MIXED_NAME:
            return MixedConditions(simulator)
        return simulator(condition(data.condition))
    if tx is not None:
        raise ConfigError(
            f"frames with Tx {list(tx)} transmitting need the simulator: RADIal's recordings "
            "had every Tx transmitting and cannot be recorded again with a Tx subset"
        )
    from .data.radial import RadialDataset  # the real recordings, read on demand

    assert data.radial_root is not None and data.radial_labels is not None  # DataConfig checks
    return FirstFrames(
        RadialDataset(data.radial_root, data.radial_labels, profile, split=split), size
    )


class FirstFrames:
    """The first ``size`` frames of a dataset (all of them when it has fewer)."""

    def __init__(self, dataset: Any, size: int) -> None:
        self.dataset = dataset
        self.size = min(int(size), len(dataset))
        self.modalities = dataset_modalities(dataset)

    def __len__(self) -> int:
        return self.size

    def __getitem__(self, index: int) -> Any:
        if not 0 <= index < self.size:
            raise IndexError(f"index {index} out of range for {self.size} frames")
        return self.dataset[index]


def dataset_modalities(ds: Any) -> tuple[str, ...]:
    """The sensors a dataset really records (RADIal recordings may lack some)."""
    own = getattr(ds, "modalities", None)
    if own is None:
        own = getattr(getattr(ds, "config", None), "modalities", None)
    return tuple(own) if own is not None else ("radar", "camera", "lidar")


def frames_for(
    config: TrainConfig,
    profile: Profile,
    split: str,
    cache_dir: Path | None,
    workers: int = 1,
    tx: Sequence[int] | None = None,
) -> FrameSet:
    """Cached frames of a split (every sensor, so every stack shares one cache).

    ``tx``: the Tx that transmit (ascending, a DDM-decodable set; None: all, the training
    data). Frames of a subset are what a deployed radar running only those Tx delivers, the
    data to evaluate a Tx-subset model on; their description, hence cache key, and
    ``meta["tx"]`` name the list (absent for all Tx, so the caches of all-Tx frames stay).
    A condition other than clear is named in the description with its parameters (clear is
    absent from it, so the caches made before conditions existed stay valid).
    """
    tx_list = None if tx is None else list(as_decodable(profile, tx))
    if tx_list == list(range(profile.n_tx)):
        tx_list = None  # every Tx transmitting is the all-Tx radar: the same frames
    ds = dataset_for(config, profile, split, tx_list)
    if len(ds) == 0:
        raise DataError(f"split {split!r} has no frames")
    description = {
        "profile": profile.hash,
        "split": split,
        "size": len(ds),
        "data": data_description(config),
        "scene": repr(getattr(ds, "config", None)),
        "bev_stride": config.model.detector.bev_stride,
        "modalities": list(dataset_modalities(ds)),
    }
    if tx_list is not None:
        description["tx"] = tx_list
    if config.data.condition == MIXED_NAME:
        description["condition"] = describe_mix()
    elif config.data.condition != CLEAR_NAME:
        description["condition"] = repr(condition(config.data.condition))
    grid = PolarGrid.for_profile(profile, config.model.detector.bev_stride)
    velocity = config.model.detector.velocity  # its labels: cached, and keyed, only if asked
    return build_frames(ds, profile, grid, description, cache_dir, workers, velocity)


def data_description(config: TrainConfig) -> dict[str, Any]:
    """The data config's fields as the frame cache's description names them: all of them,
    except the condition where it is clear (the key of the frames made before it existed)."""
    fields = dict(vars(config.data))
    if fields["condition"] == CLEAR_NAME:
        del fields["condition"]
    return fields


def check_stack_data(config: TrainConfig, frames: FrameSet) -> None:
    """A stack the data cannot feed (e.g. C on frames without images) is a clear error."""
    det = config.model.detector
    needs = {"camera": det.has_camera, "lidar": det.has_lidar, "radar": det.has_radar}
    present = frames.meta.get("modalities")
    if present is None:
        return
    missing = [m for m, need in needs.items() if need and m not in present]
    if missing:
        raise ConfigError(f"stack {det.stack!r} needs {missing}, which these frames lack")


def batch_order(seed: int, step: int, batch: int, n_frames: int) -> np.ndarray:
    """Global frame indices of one step: epochs of a seeded permutation, dropping the tail."""
    per_epoch = n_frames // batch
    epoch, pos = divmod(step, per_epoch)
    perm = np.random.default_rng([seed, 7919, epoch]).permutation(n_frames)
    return perm[pos * batch : (pos + 1) * batch]


def to_tensors(
    frames: FrameSet,
    idx: Sequence[int] | np.ndarray,
    model: DeeperRadarModel,
    device: torch.device,
    with_rd: bool = True,
) -> dict[str, Tensor | None]:
    """The model inputs and targets of frames ``idx`` in ascending frame order (None for
    sensors the stack skips; no range-Doppler cubes with ``with_rd=False``)."""
    idx = np.sort(np.asarray(idx))  # memory-mapped reads in order
    det = model.config.detector

    def t(a: np.ndarray) -> Tensor:
        return torch.from_numpy(np.ascontiguousarray(a[idx])).to(device)

    return {
        "rd": t(frames.rd) if det.has_radar and with_rd else None,
        "image": t(frames.image) if det.has_camera else None,
        "lidar": t(frames.lidar) if det.has_lidar else None,
        "heat": t(frames.heat)[:, None],
        "reg": t(frames.reg),
        "regmask": t(frames.regmask),
        "vreg": t(frames.vreg) if det.velocity and frames.vreg is not None else None,
    }
