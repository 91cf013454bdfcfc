"""The export manifest: what an export directory holds and what the runtime must check first.

Written by the exporter as ``DIR/manifest.json`` beside ``DIR/model.onnx`` (and, without the
``onnx.sha256`` field, which a file cannot hold of itself, in the .onnx's
``metadata_props``); read by ``deeperradar-run DIR`` before anything is pushed to the radar.
JSON only, never pickle. Schema version 3 (version 2 calls ``"n_r"`` ``"n_rx"``; version 1
is version 2 without ``"tx"``)::

    {"schema_version": 3,
     "profile": {"name": "mini", "hash": "<16 hex>"},
     "stack": "R+C", "n_r": 3, "active_rx": [0, 5, 9],
     "channels": <hwconfig.channels.ChannelConfig.to_dict()>,
     "tx": {"active_tx": [3, 7, 11], "n_tx": 3, "n_virtual": 3 * n_r, "max_velocity_mps": 15.2},
     "steering": {"shape": [A, 12 * n_r], "full_shape": [A, 12 * 16], "sparsity": 0.81},
     "inputs": [{"name": "radar_adc", "shape": [n_chirp, n_r, n_sample, 2], "dtype": "int16"},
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
``lidar_grid`` iff it has L. ``boxes`` of a model with the velocity head are [K, 10], columns
``VELOCITY_BOX_COLUMNS`` (then ``"vx", "vy"``: each box's velocity over ground, m/s, on the
radar frame's axes); the columns name the layout, so a manifest from before reads as it was.
``tx`` repeats the channels' Tx set at a glance with what it
implies: the virtual array n_T * n_R the graph beamforms over (the steering's column count)
and the unambiguous radial velocity of its DDM code (``hwconfig.ddm_code.max_velocity_mps``),
which `check_profile` recomputes from the profile. ``n_r`` is the kept receivers' count n_R
(the profile's ``n_rx`` is the array's); versions up to 2 wrote it as ``"n_rx"``. A manifest
built with ``max_velocity_mps`` is version 3, without it version 1; this runtime reads 1, 2
and 3 and writes a manifest it read back in its own version (a version 1 export's Tx set is
in its channels all the same). Everything here is pure (no files, no
torch): `Manifest.validate` checks the manifest against itself, `Manifest.check_profile`
against the radar profile and `Manifest.check_onnx` against the bytes of the model file.
"""

from __future__ import annotations

import hashlib
import json
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from deeperradar.hwconfig.channels import MAX_RX, MIN_ACTIVE_RX, ChannelConfig
from deeperradar.hwconfig.ddm_code import max_velocity_mps
from deeperradar.hwconfig.errors import ConfigError, ExportError
from deeperradar.hwconfig.profile import Profile

from .manifest_fields import MIN_OPSET as MIN_OPSET
from .manifest_fields import OnnxFile as OnnxFile
from .manifest_fields import Steering as Steering
from .manifest_fields import TensorSpec as TensorSpec
from .manifest_fields import is_int, json_object, plain_json

SCHEMA_VERSION = 3  # the newest this runtime writes
READABLE_SCHEMAS = (1, 2, 3)
STACKS = ("R", "C", "L", "R+C", "R+L", "R+C+L")
PRECISIONS = ("fp32", "int8")
BOX_COLUMNS = ("score", "x", "y", "z", "w", "l", "h", "yaw")
# a model with the velocity head: each box's velocity over ground (m/s, radar frame axes)
VELOCITY_BOX_COLUMNS = (*BOX_COLUMNS, "vx", "vy")
RADAR_INPUT = "radar_adc"
IMAGE_INPUT = "image"
LIDAR_INPUT = "lidar_grid"
BOXES_OUTPUT = "boxes"
MANIFEST_FILE = "manifest.json"
CHANNELS_FILE = "channels.json"
LIDAR_CHANNELS = 4  # polar pillar features per (azimuth, range) cell
_KEYS = (
    "schema_version",
    "profile",
    "stack",
    "n_r",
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


def n_r_key(version: object) -> str:
    """The key of the kept Rx count in a manifest of schema ``version`` (``"n_rx"`` up to 2)."""
    return "n_rx" if version in (1, 2) else "n_r"


def _keys(version: object) -> tuple[str, ...]:
    """The top-level keys of a manifest of schema ``version``."""
    keys = tuple(n_r_key(version) if k == "n_r" else k for k in _KEYS)
    return keys + (() if version == 1 else ("tx",))


def uses(stack: str, modality: str) -> bool:
    """Whether ``stack`` (e.g. "R+C") includes ``modality`` ("R", "C" or "L")."""
    return modality in stack.split("+")


def sha256_hex(data: bytes | bytearray | memoryview) -> str:
    """Lower-case hex SHA-256 of ``data`` (the manifest's fingerprint of the .onnx)."""
    return hashlib.sha256(data).hexdigest()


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
    max_velocity_mps: float | None = None  # of the Tx set's DDM code; None: a version 1 manifest
    schema_version: int | None = None  # None: the newest with max_velocity_mps, else 1

    def __post_init__(self) -> None:
        if self.schema_version is None:
            version = 1 if self.max_velocity_mps is None else SCHEMA_VERSION
            object.__setattr__(self, "schema_version", version)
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
    def n_r(self) -> int:
        """n_R, the count of the kept receivers (the profile's ``n_rx`` is the array's)."""
        return len(self.channels.rx)

    @property
    def active_tx(self) -> tuple[int, ...]:
        """The Tx the radar must transmit with (``TX_EN_MASK``), ascending."""
        return self.channels.tx

    @property
    def n_virtual(self) -> int:
        """Virtual channels the graph beamforms over: n_T * n_R."""
        return len(self.channels.tx) * self.n_r

    @property
    def top_k(self) -> int:
        return self.outputs[0].shape[0]

    def input(self, name: str) -> TensorSpec | None:
        """The input called ``name``, or None when the stack does not use it."""
        return next((spec for spec in self.inputs if spec.name == name), None)

    # ------------------------------------------------------------------ checks
    def validate(self) -> None:
        """Raise ExportError unless the manifest is consistent with itself."""
        if self.schema_version not in READABLE_SCHEMAS:
            raise ExportError(
                f"manifest schema_version {self.schema_version!r}: this runtime reads "
                f"versions {list(READABLE_SCHEMAS)}"
            )
        self._validate_tx()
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
        if not MIN_ACTIVE_RX <= self.n_r <= MAX_RX:
            raise ExportError(f"n_R must be in {MIN_ACTIVE_RX}..{MAX_RX}, got {self.n_r}")
        self._validate_signature()
        n_virtual = len(self.channels.tx) * self.n_r
        if (
            self.steering.shape[1] != n_virtual
            or self.steering.shape[0] != (self.steering.full_shape[0])
        ):
            raise ExportError(
                f"steering shape {list(self.steering.shape)} must be [A, {n_virtual}] "
                f"({len(self.channels.tx)} Tx x {self.n_r} Rx) with A as in full_shape "
                f"{list(self.steering.full_shape)}"
            )
        sparsity = 1.0 - self.steering.shape[1] / self.steering.full_shape[1]
        if not math.isclose(self.steering.sparsity, sparsity, abs_tol=1e-9):
            raise ExportError(
                f"steering sparsity {self.steering.sparsity} does not match its shapes "
                f"({self.steering.shape[1]} of {self.steering.full_shape[1]} columns kept: "
                f"{sparsity:.6f})"
            )
        json_object(self.source, "source", ("checkpoint", "step", "metrics"))
        if not isinstance(self.source["checkpoint"], str):
            raise ExportError(
                f"source checkpoint must be a string, got {self.source['checkpoint']!r}"
            )
        step = self.source["step"]
        if not is_int(step) or step < 0:
            raise ExportError(f"source step must be a non-negative integer, got {step!r}")
        if not isinstance(self.source["metrics"], Mapping):
            raise ExportError(f"source metrics must be an object, got {self.source['metrics']!r}")
        plain_json(self.source, "source")
        plain_json(self.exported_metrics, "exported_metrics")

    def _validate_tx(self) -> None:
        v = self.max_velocity_mps
        if self.schema_version == 1:
            if v is not None:
                raise ExportError("a schema_version 1 manifest has no max_velocity_mps (use 2)")
            return
        if not isinstance(v, int | float) or isinstance(v, bool) or not 0.0 < v < math.inf:
            raise ExportError(
                f"manifest tx max_velocity_mps must be a positive number (schema_version "
                f"{self.schema_version}), got {v!r}"
            )

    def tx_dict(self) -> dict[str, Any]:
        """The ``"tx"`` block of a version 2 or 3 manifest: the Tx set and what it implies."""
        return {
            "active_tx": list(self.active_tx),
            "n_tx": len(self.active_tx),
            "n_virtual": self.n_virtual,
            "max_velocity_mps": self.max_velocity_mps,
        }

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
        if radar is not None and (radar.shape[1] != self.n_r or radar.shape[3] != 2):
            raise ExportError(
                f"input {RADAR_INPUT!r} must be [n_chirp, {self.n_r}, n_sample, 2] "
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
        layouts = (BOX_COLUMNS, VELOCITY_BOX_COLUMNS)
        if (
            boxes.name != BOXES_OUTPUT
            or boxes.dtype != "float32"
            or len(boxes.shape) != 2
            or boxes.columns not in layouts
            or boxes.shape[1] != len(boxes.columns or ())
        ):
            raise ExportError(
                f"output must be {BOXES_OUTPUT!r} float32 [K, 8] with columns "
                f"{list(BOX_COLUMNS)} (or [K, 10], then vx, vy), got {boxes.to_dict()}"
            )

    @property
    def has_velocity(self) -> bool:
        """Whether the boxes carry vx, vy (a model with the velocity head)."""
        return self.outputs[0].columns == VELOCITY_BOX_COLUMNS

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
        want = [profile.n_chirp, self.n_r, profile.n_sample, 2]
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
        v, want_v = self.max_velocity_mps, velocity_for(profile, self.channels)
        if v is not None and not math.isclose(v, want_v, rel_tol=1e-9):
            raise ExportError(
                f"manifest tx max_velocity_mps {v} is not what Tx {list(self.active_tx)} give on "
                f"profile {profile.name!r}: {want_v:.6g} m/s"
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
        out: dict[str, Any] = {
            "schema_version": self.schema_version,
            "profile": {"name": self.profile_name, "hash": self.profile_hash},
            "stack": self.stack,
            n_r_key(self.schema_version): self.n_r,
            "active_rx": list(self.active_rx),
            "channels": self.channels.to_dict(),
        }
        if self.max_velocity_mps is not None:
            out["tx"] = self.tx_dict()
        return out | {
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
        if not isinstance(raw, Mapping) or "schema_version" not in raw:
            json_object(raw, "", _KEYS)  # raises: not an object, or keys missing
        assert isinstance(raw, Mapping)
        version = raw.get("schema_version")
        if version not in READABLE_SCHEMAS:
            raise ExportError(
                f"manifest schema_version {version!r}: this runtime reads versions "
                f"{list(READABLE_SCHEMAS)}"
            )
        json_object(raw, "", _keys(version))
        tx_block = raw.get("tx")
        if tx_block is not None:
            json_object(tx_block, "tx", ("active_tx", "n_tx", "n_virtual", "max_velocity_mps"))
        json_object(raw["profile"], "profile", ("name", "hash"))
        json_object(raw["steering"], "steering", ("shape", "full_shape", "sparsity"))
        json_object(raw["onnx"], "onnx", ("file", "sha256", "opset"))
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
            max_velocity_mps=None if tx_block is None else tx_block["max_velocity_mps"],
            schema_version=version,
        )
        # n_r and active_rx are redundant with the channels on purpose (a reader sees them
        # at a glance); a hand edit of one but not the others must not go unnoticed.
        key = n_r_key(version)
        if raw[key] != manifest.n_r or raw["active_rx"] != list(manifest.active_rx):
            raise ExportError(
                f"manifest {key}={raw[key]!r} active_rx={raw['active_rx']!r} disagree with "
                f"its channels (rx={list(manifest.active_rx)})"
            )
        if tx_block is not None and dict(tx_block) != manifest.tx_dict():
            raise ExportError(
                f"manifest tx {dict(tx_block)} disagrees with its channels "
                f"(tx={list(manifest.active_tx)}: {manifest.tx_dict()})"
            )
        return manifest

    @classmethod
    def from_json(cls, text: str | bytes) -> Manifest:
        try:
            raw = json.loads(text, parse_constant=_refuse_constant)
        except (json.JSONDecodeError, UnicodeDecodeError, ValueError, RecursionError) as err:
            raise ExportError(f"manifest is not valid JSON: {err}") from err
        return cls.from_dict(raw)


def _refuse_constant(name: str) -> float:
    raise ValueError(f"{name} is not JSON")


def radar_input(profile: Profile, n_r: int) -> TensorSpec:
    """The radar input an export of ``profile`` with ``n_r`` active Rx must declare."""
    return TensorSpec(RADAR_INPUT, (profile.n_chirp, n_r, profile.n_sample, 2), "int16")


def boxes_output(top_k: int, velocity: bool = False) -> TensorSpec:
    """The one output of every export: ``top_k`` rows of `BOX_COLUMNS` (of
    `VELOCITY_BOX_COLUMNS` for a model with the velocity head)."""
    columns = VELOCITY_BOX_COLUMNS if velocity else BOX_COLUMNS
    return TensorSpec(BOXES_OUTPUT, (top_k, len(columns)), "float32", columns)


def steering_for(profile: Profile, channels: ChannelConfig) -> Steering:
    """Folded vs full steering shape; sparsity is the fraction of virtual channels removed."""
    n_virtual = len(channels.tx) * len(channels.rx)
    return Steering(
        (profile.n_angle, n_virtual),
        (profile.n_angle, profile.n_virtual),
        1.0 - n_virtual / profile.n_virtual,
    )


def velocity_for(profile: Profile, channels: ChannelConfig) -> float:
    """Unambiguous radial velocity (m/s) of the channels' Tx set: the manifest's
    ``max_velocity_mps`` (pass it to `Manifest` to write a version 2 manifest)."""
    return max_velocity_mps(profile, channels.tx)


def finite(value: float) -> float | None:
    """A metric as JSON can hold it: None for NaN or infinity."""
    return value if math.isfinite(value) else None
