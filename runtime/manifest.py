"""The export manifest: what an export directory holds and what the runtime must check first.

Written by the exporter as ``DIR/manifest.json`` beside ``DIR/model.onnx`` (and, without the
``onnx.sha256`` field, which a file cannot hold of itself, in the .onnx's
``metadata_props``); read by ``deeperradar-run DIR`` before anything is pushed to the radar.
JSON only, never pickle. Schema version 1::

    {"schema_version": 1,
     "profile": {"name": "mini", "hash": "<16 hex>"},
     "stack": "R+C", "n_rx": 3, "active_rx": [0, 5, 9],
     "channels": <hwconfig.channels.ChannelConfig.to_dict()>,
     "steering": {"shape": [A, 12 * n_rx], "full_shape": [A, 12 * 16], "sparsity": 0.81},
     "inputs": [{"name": "radar_adc", "shape": [n_chirp, n_rx, n_sample, 2], "dtype": "int16"},
                {"name": "image", "shape": [H, W, 3], "dtype": "uint8"},
                {"name": "lidar_grid", "shape": [4, A, N], "dtype": "float32"}],
     "outputs": [{"name": "boxes", "shape": [K, 8], "dtype": "float32",
                  "columns": ["score", "x", "y", "z", "w", "l", "h", "yaw"]}],
     "onnx": {"file": "model.onnx", "sha256": "<64 hex>", "opset": 18},
     "precision": "fp32",
     "source": {"checkpoint": "ckpt.pt", "step": 200, "metrics": {...}},
     "exported_metrics": {...}}

``radar_adc`` is the ``hwconfig.adc`` wire layout (chirp, rx, sample, I/Q) of the active Rx
exactly as reassembled, with no batch axis; ``image`` is present iff the stack has C,
``lidar_grid`` iff it has L. Everything here is pure (no files, no torch): `Manifest.validate`
checks the manifest against itself, `Manifest.check_profile` against the radar profile and
`Manifest.check_onnx` against the bytes of the model file.
"""

from __future__ import annotations

import hashlib
import json
import math
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

from deeperradar.hwconfig.channels import MAX_RX, MIN_ACTIVE_RX, ChannelConfig
from deeperradar.hwconfig.errors import ConfigError, ExportError
from deeperradar.hwconfig.profile import Profile

SCHEMA_VERSION = 1
STACKS = ("R", "C", "L", "R+C", "R+L", "R+C+L")
PRECISIONS = ("fp32", "int8")
MIN_OPSET = 18
BOX_COLUMNS = ("score", "x", "y", "z", "w", "l", "h", "yaw")
RADAR_INPUT = "radar_adc"
IMAGE_INPUT = "image"
LIDAR_INPUT = "lidar_grid"
BOXES_OUTPUT = "boxes"
MANIFEST_FILE = "manifest.json"
CHANNELS_FILE = "channels.json"
LIDAR_CHANNELS = 4  # polar pillar features per (azimuth, range) cell
_SHA256 = re.compile(r"[0-9a-f]{64}")
_KEYS = (
    "schema_version",
    "profile",
    "stack",
    "n_rx",
    "active_rx",
    "channels",
    "steering",
    "inputs",
    "outputs",
    "onnx",
    "precision",
    "source",
    "exported_metrics",
)


def _is_int(value: object) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def _object(raw: object, what: str, keys: Sequence[str], optional: Sequence[str] = ()) -> None:
    """Raise ExportError unless ``raw`` is a JSON object with exactly ``keys`` (+ optional)."""
    if not isinstance(raw, Mapping):
        raise ExportError(f"manifest {what} must be a JSON object, got {raw!r}")
    missing = [k for k in keys if k not in raw]
    extra = sorted(set(raw) - set(keys) - set(optional))
    if missing or extra:
        raise ExportError(f"manifest {what}: missing keys {missing}, unknown keys {extra}")


def _plain_json(value: object, what: str) -> None:
    """Raise ExportError unless ``value`` is strict JSON (no NaN/inf, string keys)."""
    try:
        json.dumps(value, allow_nan=False)
    except (TypeError, ValueError) as err:
        raise ExportError(f"manifest {what} must be plain JSON without NaN: {err}") from err


def uses(stack: str, modality: str) -> bool:
    """Whether ``stack`` (e.g. "R+C") includes ``modality`` ("R", "C" or "L")."""
    return modality in stack.split("+")


def sha256_hex(data: bytes | bytearray | memoryview) -> str:
    """Lower-case hex SHA-256 of ``data`` (the manifest's fingerprint of the .onnx)."""
    return hashlib.sha256(data).hexdigest()


@dataclass(frozen=True)
class TensorSpec:
    """Name, shape (no batch axis) and dtype of one graph input or output."""

    name: str
    shape: tuple[int, ...]
    dtype: str
    columns: tuple[str, ...] | None = None

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name:
            raise ExportError(f"tensor name must be a non-empty string, got {self.name!r}")
        if isinstance(self.shape, str) or not isinstance(self.shape, Sequence):
            raise ExportError(f"{self.name}: shape must be a list of integers, got {self.shape!r}")
        object.__setattr__(self, "shape", tuple(self.shape))
        if not self.shape or not all(_is_int(d) and d > 0 for d in self.shape):
            raise ExportError(f"{self.name}: shape must be positive integers, got {self.shape}")
        if self.dtype not in ("int16", "uint8", "float32"):
            raise ExportError(
                f"{self.name}: dtype must be int16, uint8 or float32, got {self.dtype!r}"
            )
        if self.columns is not None:
            if isinstance(self.columns, str) or not isinstance(self.columns, Sequence):
                raise ExportError(f"{self.name}: columns must be a list, got {self.columns!r}")
            object.__setattr__(self, "columns", tuple(self.columns))

    def to_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {"name": self.name, "shape": list(self.shape), "dtype": self.dtype}
        if self.columns is not None:
            out["columns"] = list(self.columns)
        return out

    @classmethod
    def from_dict(cls, raw: object, what: str) -> TensorSpec:
        _object(raw, what, ("name", "shape", "dtype"), optional=("columns",))
        assert isinstance(raw, Mapping)  # narrowed by _object
        return cls(raw["name"], raw["shape"], raw["dtype"], raw.get("columns"))


@dataclass(frozen=True)
class Steering:
    """Shape of the folded (active columns only) and the full steering matrix."""

    shape: tuple[int, int]
    full_shape: tuple[int, int]
    sparsity: float

    def __post_init__(self) -> None:
        for name in ("shape", "full_shape"):
            value = getattr(self, name)
            if isinstance(value, str) or not isinstance(value, Sequence):
                raise ExportError(f"steering {name} must be [rows, cols], got {value!r}")
            value = tuple(value)
            if len(value) != 2 or not all(_is_int(d) and d > 0 for d in value):
                raise ExportError(f"steering {name} must be two positive integers, got {value}")
            object.__setattr__(self, name, value)
        s = self.sparsity
        if not isinstance(s, int | float) or isinstance(s, bool) or not 0.0 <= s <= 1.0:
            raise ExportError(f"steering sparsity must be a number in [0, 1], got {s!r}")

    def to_dict(self) -> dict[str, Any]:
        return {
            "shape": list(self.shape),
            "full_shape": list(self.full_shape),
            "sparsity": self.sparsity,
        }


@dataclass(frozen=True)
class OnnxFile:
    """The model file inside the export directory and its fingerprint."""

    file: str
    sha256: str
    opset: int

    def __post_init__(self) -> None:
        f = self.file
        if not isinstance(f, str) or not f.endswith(".onnx") or "/" in f or "\\" in f:
            raise ExportError(f"onnx file must be a plain file name ending .onnx, got {f!r}")
        if f.startswith("."):
            raise ExportError(f"onnx file must not be hidden or a relative path, got {f!r}")
        if not isinstance(self.sha256, str) or not _SHA256.fullmatch(self.sha256):
            raise ExportError(f"onnx sha256 must be 64 lower-case hex digits, got {self.sha256!r}")
        if not _is_int(self.opset) or self.opset < MIN_OPSET:
            raise ExportError(f"onnx opset must be an integer >= {MIN_OPSET}, got {self.opset!r}")


@dataclass(frozen=True)
class Manifest:
    """One export: profile, stack, receivers, graph signature and the .onnx fingerprint.

    Construction validates the manifest against itself (`validate`), so a `Manifest` that
    exists is consistent; `check_profile` and `check_onnx` compare it to the world.
    """

    profile_name: str
    profile_hash: str
    stack: str
    channels: ChannelConfig
    steering: Steering
    inputs: tuple[TensorSpec, ...]
    outputs: tuple[TensorSpec, ...]
    onnx: OnnxFile
    precision: str = "fp32"
    source: Mapping[str, Any] = field(default_factory=dict)
    exported_metrics: Mapping[str, Any] = field(default_factory=dict)
    schema_version: int = SCHEMA_VERSION

    def __post_init__(self) -> None:
        object.__setattr__(self, "inputs", tuple(self.inputs))
        object.__setattr__(self, "outputs", tuple(self.outputs))
        object.__setattr__(self, "source", dict(self.source))
        object.__setattr__(self, "exported_metrics", dict(self.exported_metrics))
        self.validate()

    # ------------------------------------------------------------------ derived
    @property
    def active_rx(self) -> tuple[int, ...]:
        return self.channels.rx

    @property
    def n_rx(self) -> int:
        return len(self.channels.rx)

    @property
    def top_k(self) -> int:
        return self.outputs[0].shape[0]

    def input(self, name: str) -> TensorSpec | None:
        """The input called ``name``, or None when the stack does not use it."""
        return next((spec for spec in self.inputs if spec.name == name), None)

    # ------------------------------------------------------------------ checks
    def validate(self) -> None:
        """Raise ExportError unless the manifest is consistent with itself."""
        if self.schema_version != SCHEMA_VERSION:
            raise ExportError(
                f"manifest schema_version {self.schema_version!r}: this runtime reads "
                f"version {SCHEMA_VERSION}"
            )
        if self.stack not in STACKS:
            raise ExportError(f"manifest stack must be one of {list(STACKS)}, got {self.stack!r}")
        if self.precision not in PRECISIONS:
            raise ExportError(
                f"manifest precision must be one of {list(PRECISIONS)}, got {self.precision!r}"
            )
        if not isinstance(self.profile_name, str) or not self.profile_name:
            raise ExportError(f"manifest profile name must be a string, got {self.profile_name!r}")
        if (self.channels.profile_name, self.channels.profile_hash) != (
            self.profile_name,
            self.profile_hash,
        ):
            raise ExportError(
                f"manifest is for profile {self.profile_name!r} ({self.profile_hash}) but its "
                f"channels are for {self.channels.profile_name!r} ({self.channels.profile_hash})"
            )
        if not MIN_ACTIVE_RX <= self.n_rx <= MAX_RX:
            raise ExportError(f"n_rx must be in {MIN_ACTIVE_RX}..{MAX_RX}, got {self.n_rx}")
        self._validate_signature()
        n_virtual = len(self.channels.tx) * self.n_rx
        if (
            self.steering.shape[1] != n_virtual
            or self.steering.shape[0] != (self.steering.full_shape[0])
        ):
            raise ExportError(
                f"steering shape {list(self.steering.shape)} must be [A, {n_virtual}] "
                f"({len(self.channels.tx)} Tx x {self.n_rx} Rx) with A as in full_shape "
                f"{list(self.steering.full_shape)}"
            )
        sparsity = 1.0 - self.steering.shape[1] / self.steering.full_shape[1]
        if not math.isclose(self.steering.sparsity, sparsity, abs_tol=1e-9):
            raise ExportError(
                f"steering sparsity {self.steering.sparsity} does not match its shapes "
                f"({self.steering.shape[1]} of {self.steering.full_shape[1]} columns kept: "
                f"{sparsity:.6f})"
            )
        _object(self.source, "source", ("checkpoint", "step", "metrics"))
        if not isinstance(self.source["checkpoint"], str):
            raise ExportError(
                f"source checkpoint must be a string, got {self.source['checkpoint']!r}"
            )
        step = self.source["step"]
        if not _is_int(step) or step < 0:
            raise ExportError(f"source step must be a non-negative integer, got {step!r}")
        if not isinstance(self.source["metrics"], Mapping):
            raise ExportError(f"source metrics must be an object, got {self.source['metrics']!r}")
        _plain_json(self.source, "source")
        _plain_json(self.exported_metrics, "exported_metrics")

    def _validate_signature(self) -> None:
        names = [spec.name for spec in self.inputs]
        want = [
            name
            for modality, name in (("R", RADAR_INPUT), ("C", IMAGE_INPUT), ("L", LIDAR_INPUT))
            if uses(self.stack, modality)
        ]
        if names != want:
            raise ExportError(
                f"stack {self.stack!r} needs inputs {want} in that order, got {names}"
            )
        expected_rank = {RADAR_INPUT: 4, IMAGE_INPUT: 3, LIDAR_INPUT: 3}
        expected_dtype = {RADAR_INPUT: "int16", IMAGE_INPUT: "uint8", LIDAR_INPUT: "float32"}
        for spec in self.inputs:
            if (
                len(spec.shape) != expected_rank[spec.name]
                or spec.dtype != expected_dtype[spec.name]
            ):
                raise ExportError(
                    f"input {spec.name!r} must be {expected_dtype[spec.name]} of rank "
                    f"{expected_rank[spec.name]}, got {spec.dtype} {list(spec.shape)}"
                )
        radar = self.input(RADAR_INPUT)
        if radar is not None and (radar.shape[1] != self.n_rx or radar.shape[3] != 2):
            raise ExportError(
                f"input {RADAR_INPUT!r} must be [n_chirp, {self.n_rx}, n_sample, 2] "
                f"(the wire layout of the active Rx), got {list(radar.shape)}"
            )
        image = self.input(IMAGE_INPUT)
        if image is not None and image.shape[2] != 3:
            raise ExportError(f"input {IMAGE_INPUT!r} must be [H, W, 3], got {list(image.shape)}")
        lidar = self.input(LIDAR_INPUT)
        if lidar is not None and lidar.shape[0] != LIDAR_CHANNELS:
            raise ExportError(
                f"input {LIDAR_INPUT!r} must be [{LIDAR_CHANNELS}, A, N], got {list(lidar.shape)}"
            )
        if len(self.outputs) != 1:
            raise ExportError(
                f"manifest must list one output ({BOXES_OUTPUT!r}), got {self.outputs}"
            )
        boxes = self.outputs[0]
        if (
            boxes.name != BOXES_OUTPUT
            or boxes.dtype != "float32"
            or len(boxes.shape) != 2
            or boxes.shape[1] != len(BOX_COLUMNS)
            or boxes.columns != BOX_COLUMNS
        ):
            raise ExportError(
                f"output must be {BOXES_OUTPUT!r} float32 [K, {len(BOX_COLUMNS)}] with columns "
                f"{list(BOX_COLUMNS)}, got {boxes.to_dict()}"
            )

    def check_profile(self, profile: Profile) -> None:
        """Raise ExportError unless this export was made for exactly ``profile``."""
        if self.profile_name != profile.name:
            raise ExportError(
                f"the export is for profile {self.profile_name!r}, the radar runs {profile.name!r}"
            )
        if self.profile_hash != profile.hash:
            raise ExportError(
                f"the export was made for profile {profile.name!r} with hash {self.profile_hash}, "
                f"the loaded profile hashes to {profile.hash}: the profile changed since export"
            )
        try:
            self.channels.check_profile(profile)
        except ConfigError as err:
            raise ExportError(f"manifest channels: {err}") from err
        radar = self.input(RADAR_INPUT)
        want = [profile.n_chirp, self.n_rx, profile.n_sample, 2]
        if radar is not None and list(radar.shape) != want:
            raise ExportError(
                f"input {RADAR_INPUT!r} shape {list(radar.shape)} does not match profile "
                f"{profile.name!r}: expected {want}"
            )
        full = [profile.n_angle, profile.n_virtual]
        if list(self.steering.full_shape) != full:
            raise ExportError(
                f"steering full_shape {list(self.steering.full_shape)} does not match profile "
                f"{profile.name!r}: expected {full}"
            )

    def check_onnx(self, data: bytes | bytearray | memoryview) -> None:
        """Raise ExportError unless ``data`` (the .onnx file's bytes) has the recorded sha256."""
        got = sha256_hex(data)
        if got != self.onnx.sha256:
            raise ExportError(
                f"{self.onnx.file} has sha256 {got} but the manifest records "
                f"{self.onnx.sha256}: the model file was changed or replaced after export"
            )

    # ------------------------------------------------------------------ JSON
    def to_dict(self, with_sha256: bool = True) -> dict[str, Any]:
        """Plain-JSON form; ``with_sha256=False`` for the copy inside the .onnx itself."""
        onnx: dict[str, Any] = {"file": self.onnx.file, "opset": self.onnx.opset}
        if with_sha256:
            onnx["sha256"] = self.onnx.sha256
        return {
            "schema_version": self.schema_version,
            "profile": {"name": self.profile_name, "hash": self.profile_hash},
            "stack": self.stack,
            "n_rx": self.n_rx,
            "active_rx": list(self.active_rx),
            "channels": self.channels.to_dict(),
            "steering": self.steering.to_dict(),
            "inputs": [spec.to_dict() for spec in self.inputs],
            "outputs": [spec.to_dict() for spec in self.outputs],
            "onnx": onnx,
            "precision": self.precision,
            "source": dict(self.source),
            "exported_metrics": dict(self.exported_metrics),
        }

    def to_json(self, indent: int | None = 2, with_sha256: bool = True) -> str:
        return json.dumps(self.to_dict(with_sha256), indent=indent, allow_nan=False)

    @classmethod
    def from_dict(cls, raw: object) -> Manifest:
        """Rebuild from `to_dict` output; missing, unknown or inconsistent keys are errors."""
        _object(raw, "", _KEYS)
        assert isinstance(raw, Mapping)  # narrowed by _object
        if raw["schema_version"] != SCHEMA_VERSION:
            raise ExportError(
                f"manifest schema_version {raw['schema_version']!r}: this runtime reads "
                f"version {SCHEMA_VERSION}"
            )
        _object(raw["profile"], "profile", ("name", "hash"))
        _object(raw["steering"], "steering", ("shape", "full_shape", "sparsity"))
        _object(raw["onnx"], "onnx", ("file", "sha256", "opset"))
        for key in ("inputs", "outputs"):
            if not isinstance(raw[key], list):
                raise ExportError(f"manifest {key} must be a list, got {raw[key]!r}")
        try:
            channels = ChannelConfig.from_dict(raw["channels"])
        except ConfigError as err:
            raise ExportError(f"manifest channels: {err}") from err
        manifest = cls(
            raw["profile"]["name"],
            raw["profile"]["hash"],
            raw["stack"],
            channels,
            Steering(**raw["steering"]),
            tuple(TensorSpec.from_dict(s, f"inputs[{i}]") for i, s in enumerate(raw["inputs"])),
            tuple(TensorSpec.from_dict(s, f"outputs[{i}]") for i, s in enumerate(raw["outputs"])),
            OnnxFile(**raw["onnx"]),
            precision=raw["precision"],
            source=raw["source"],
            exported_metrics=raw["exported_metrics"],
        )
        # n_rx and active_rx are redundant with the channels on purpose (a reader sees them
        # at a glance); a hand edit of one but not the others must not go unnoticed.
        if raw["n_rx"] != manifest.n_rx or raw["active_rx"] != list(manifest.active_rx):
            raise ExportError(
                f"manifest n_rx={raw['n_rx']!r} active_rx={raw['active_rx']!r} disagree with "
                f"its channels (rx={list(manifest.active_rx)})"
            )
        return manifest

    @classmethod
    def from_json(cls, text: str | bytes) -> Manifest:
        try:
            raw = json.loads(text, parse_constant=_refuse_constant)
        except (json.JSONDecodeError, UnicodeDecodeError, ValueError) as err:
            raise ExportError(f"manifest is not valid JSON: {err}") from err
        return cls.from_dict(raw)


def _refuse_constant(name: str) -> float:
    raise ValueError(f"{name} is not JSON")


def radar_input(profile: Profile, n_rx: int) -> TensorSpec:
    """The radar input an export of ``profile`` with ``n_rx`` active Rx must declare."""
    return TensorSpec(RADAR_INPUT, (profile.n_chirp, n_rx, profile.n_sample, 2), "int16")


def boxes_output(top_k: int) -> TensorSpec:
    """The one output of every export: ``top_k`` rows of `BOX_COLUMNS`."""
    return TensorSpec(BOXES_OUTPUT, (top_k, len(BOX_COLUMNS)), "float32", BOX_COLUMNS)


def steering_for(profile: Profile, channels: ChannelConfig) -> Steering:
    """Folded vs full steering shape; sparsity is the fraction of virtual channels removed."""
    n_virtual = len(channels.tx) * len(channels.rx)
    return Steering(
        (profile.n_angle, n_virtual),
        (profile.n_angle, profile.n_virtual),
        1.0 - n_virtual / profile.n_virtual,
    )


def finite(value: float) -> float | None:
    """A metric as JSON can hold it: None for NaN or infinity."""
    return value if math.isfinite(value) else None
