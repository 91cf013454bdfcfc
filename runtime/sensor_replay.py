"""Camera and LiDAR beside a radar replay: the sidecar the fusion stacks read per frame.

A replay directory (``hwconfig.emu.adc_sources``, ``deeperradar-adc-replay``) may carry, beside
its ``frame_<i>.bin`` ADC files, the synchronised camera image and LiDAR grid of each frame
exactly as the model takes them (sidecar format ``deeperradar-sensor-replay``, version 1)::

    <dir>/sensors.json        {"format": "deeperradar-sensor-replay", "version": 1,
                               "frames": 40,
                               "image": {"shape": [H, W, 3], "dtype": "uint8"},       (or null)
                               "lidar_grid": {"shape": [4, A, N], "dtype": "float32"}} (or null)
    <dir>/image_<i>.npy       uint8 (H, W, 3), RGB, row 0 at the top        (numpy .npy, no pickle)
    <dir>/lidar_grid_<i>.npy  float32 (4, A, N) polar pillar grid of frame i

``i`` is the replay's frame index (six digits, like the ADC files). The emulator streams a
replay in a loop with frame counter = frames sent, so a streamed frame with counter ``c``
is matched to sidecar frame ``c mod frames``. `SensorReplayWriter` is what training and demo
code call to write one (plain numpy, no torch); `SensorReplay` reads it with
``allow_pickle=False`` and checks every array against the index.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from deeperradar.hwconfig.errors import ConfigError, DataError, FrameError

SENSOR_FORMAT = "deeperradar-sensor-replay"
SENSOR_VERSION = 1
SENSOR_INDEX = "sensors.json"
MODALITIES = ("image", "lidar_grid")  # the graph input names (runtime.manifest)
_DTYPES = {"image": "uint8", "lidar_grid": "float32"}
_RANKS = {"image": 3, "lidar_grid": 3}

Array = npt.NDArray[np.generic]


def _file(directory: Path, name: str, index: int) -> Path:
    return directory / f"{name}_{index:06d}.npy"


def _check_array(name: str, value: Array, shape: tuple[int, ...] | None) -> None:
    want_dtype = np.dtype(_DTYPES[name])
    if value.dtype != want_dtype or value.ndim != _RANKS[name]:
        raise FrameError(
            f"{name} must be {want_dtype} of rank {_RANKS[name]}, got {value.dtype} "
            f"{list(value.shape)}"
        )
    if name == "image" and value.shape[2] != 3:
        raise FrameError(f"image must be (H, W, 3), got {list(value.shape)}")
    if shape is not None and value.shape != shape:
        raise FrameError(
            f"{name} must be {list(shape)} like the frames before, got {list(value.shape)}"
        )


class SensorReplayWriter:
    """Writes the sidecar frame by frame; ``close()`` writes ``sensors.json``.

    ``append`` takes the modalities by input name; every frame must give the same ones
    with the same shapes. A directory that already holds a sidecar is refused.
    """

    def __init__(self, directory: str | Path) -> None:
        self.directory = Path(directory)
        try:
            self.directory.mkdir(parents=True, exist_ok=True)
        except OSError as err:
            raise ConfigError(
                f"cannot create sensor replay directory {self.directory}: {err}"
            ) from err
        if (self.directory / SENSOR_INDEX).exists() or any(
            any(self.directory.glob(f"{m}_*.npy")) for m in MODALITIES
        ):
            raise ConfigError(f"{self.directory} already holds a sensor replay")
        self.frames = 0
        self._shapes: dict[str, tuple[int, ...]] | None = None

    def append(self, arrays: Mapping[str, Array]) -> None:
        """Write one frame's ``image`` and/or ``lidar_grid``."""
        unknown = sorted(set(arrays) - set(MODALITIES))
        if unknown or not arrays:
            raise ConfigError(f"sensor replay takes {list(MODALITIES)}, got {sorted(arrays)}")
        if self._shapes is not None and set(arrays) != set(self._shapes):
            raise ConfigError(
                f"frame {self.frames} gives {sorted(arrays)}, earlier frames {sorted(self._shapes)}"
            )
        for name, value in arrays.items():
            _check_array(name, value, None if self._shapes is None else self._shapes[name])
        for name, value in arrays.items():
            try:
                np.save(_file(self.directory, name, self.frames), value, allow_pickle=False)
            except OSError as err:
                raise ConfigError(f"cannot write sensor replay frame {self.frames}: {err}") from err
        if self._shapes is None:
            self._shapes = {name: tuple(value.shape) for name, value in arrays.items()}
        self.frames += 1

    def close(self) -> Path:
        """Write ``sensors.json``; returns its path."""
        shapes = self._shapes or {}
        index: dict[str, Any] = {"format": SENSOR_FORMAT, "version": SENSOR_VERSION}
        index["frames"] = self.frames
        for name in MODALITIES:
            index[name] = (
                {"shape": list(shapes[name]), "dtype": _DTYPES[name]} if name in shapes else None
            )
        path = self.directory / SENSOR_INDEX
        try:
            path.write_text(json.dumps(index, indent=1) + "\n")
        except OSError as err:
            raise ConfigError(f"cannot write sensor replay index {path}: {err}") from err
        return path


class SensorReplay:
    """Reads a sidecar; ``for_frame(counter)`` gives that frame's arrays by input name."""

    def __init__(self, directory: str | Path) -> None:
        self.directory = Path(directory)
        path = self.directory / SENSOR_INDEX
        try:
            index = json.loads(path.read_text())
        except FileNotFoundError as err:
            raise DataError(
                f"{self.directory} holds no camera/LiDAR sidecar ({SENSOR_INDEX} missing)"
            ) from err
        except (OSError, json.JSONDecodeError, UnicodeDecodeError) as err:
            raise DataError(f"cannot read {path}: {err}") from err
        if not isinstance(index, dict) or index.get("format") != SENSOR_FORMAT:
            raise DataError(f"{path} is not a {SENSOR_FORMAT} index")
        if index.get("version") != SENSOR_VERSION:
            raise DataError(f"{path}: version {index.get('version')!r}, expected {SENSOR_VERSION}")
        frames = index.get("frames")
        if not isinstance(frames, int) or isinstance(frames, bool) or frames < 1:
            raise DataError(f"{path}: frames must be a positive integer, got {frames!r}")
        self.frames = frames
        self.shapes: dict[str, tuple[int, ...]] = {}
        for name in MODALITIES:
            spec = index.get(name)
            if spec is None:
                continue
            if (
                not isinstance(spec, dict)
                or spec.get("dtype") != _DTYPES[name]
                or not isinstance(spec.get("shape"), list)
                or not all(isinstance(d, int) and d > 0 for d in spec["shape"])
            ):
                raise DataError(
                    f"{path}: {name} must be {{shape, dtype={_DTYPES[name]}}}, got {spec!r}"
                )
            self.shapes[name] = tuple(spec["shape"])
        if not self.shapes:
            raise DataError(f"{path} lists neither image nor lidar_grid")

    def has(self, name: str) -> bool:
        return name in self.shapes

    def require(self, names: list[str]) -> None:
        """Raise ConfigError unless every input in ``names`` is in the sidecar, shaped alike."""
        missing = [n for n in names if n not in self.shapes]
        if missing:
            raise ConfigError(
                f"the model needs {missing} but the sensor replay {self.directory} holds only "
                f"{sorted(self.shapes)}"
            )

    def index_of(self, frame_counter: int) -> int:
        return frame_counter % self.frames

    def for_frame(self, frame_counter: int) -> dict[str, Array]:
        """The sidecar arrays of radar frame ``frame_counter`` (FrameError when unreadable)."""
        i = self.index_of(frame_counter)
        out: dict[str, Array] = {}
        for name, shape in self.shapes.items():
            path = _file(self.directory, name, i)
            try:
                value = np.load(path, allow_pickle=False)
            except (OSError, ValueError) as err:
                raise FrameError(f"cannot read sensor replay {path}: {err}") from err
            _check_array(name, value, shape)
            out[name] = value
        return out
