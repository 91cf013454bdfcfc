"""The parts of the export manifest: graph tensors, steering shape, the model file.

Pure, JSON-shaped value types that ``runtime.manifest.Manifest`` is built from; each
validates itself on construction and raises ``ExportError`` naming the bad field.
"""

from __future__ import annotations

import json
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from deeperradar.hwconfig.errors import ExportError

MIN_OPSET = 18
_SHA256 = re.compile(r"[0-9a-f]{64}")


def is_int(value: object) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def json_object(raw: object, what: str, keys: Sequence[str], optional: Sequence[str] = ()) -> None:
    """Raise ExportError unless ``raw`` is a JSON object with exactly ``keys`` (+ optional)."""
    if not isinstance(raw, Mapping):
        raise ExportError(f"manifest {what} must be a JSON object, got {raw!r}")
    missing = [k for k in keys if k not in raw]
    extra = sorted(set(raw) - set(keys) - set(optional))
    if missing or extra:
        raise ExportError(f"manifest {what}: missing keys {missing}, unknown keys {extra}")


def plain_json(value: object, what: str) -> None:
    """Raise ExportError unless ``value`` is strict JSON (no NaN/inf, string keys)."""
    try:
        json.dumps(value, allow_nan=False)
    except (TypeError, ValueError) as err:
        raise ExportError(f"manifest {what} must be plain JSON without NaN: {err}") from err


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
        if not self.shape or not all(is_int(d) and d > 0 for d in self.shape):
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
        json_object(raw, what, ("name", "shape", "dtype"), optional=("columns",))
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
            if len(value) != 2 or not all(is_int(d) and d > 0 for d in value):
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
        if not is_int(self.opset) or self.opset < MIN_OPSET:
            raise ExportError(f"onnx opset must be an integer >= {MIN_OPSET}, got {self.opset!r}")
