"""The export manifest: round trip, and every inconsistency refused with a clear error."""

from __future__ import annotations

import json
from typing import Any

import pytest

from deeperradar.hwconfig import load_profile
from deeperradar.hwconfig.channels import ChannelConfig
from deeperradar.hwconfig.errors import ExportError
from deeperradar.runtime.manifest import (
    IMAGE_INPUT,
    Manifest,
    OnnxFile,
    TensorSpec,
    boxes_output,
    radar_input,
    sha256_hex,
    steering_for,
)

MINI = load_profile("mini")
RADIAL = load_profile("radial")
ONNX_BYTES = b"not really a graph, but bytes with a fingerprint"


def make(profile: Any = MINI, rx: tuple[int, ...] = (0, 5, 9), stack: str = "R+C") -> Manifest:
    channels = ChannelConfig.for_profile(profile, rx)
    inputs = [radar_input(profile, len(rx))] if "R" in stack else []
    if "C" in stack:
        inputs.append(TensorSpec(IMAGE_INPUT, (96, 160, 3), "uint8"))
    if "L" in stack:
        inputs.append(TensorSpec("lidar_grid", (4, profile.n_angle, profile.n_range), "float32"))
    return Manifest(
        profile.name,
        profile.hash,
        stack,
        channels,
        steering_for(profile, channels),
        tuple(inputs),
        (boxes_output(20),),
        OnnxFile("model.onnx", sha256_hex(ONNX_BYTES), 18),
        source={"checkpoint": "run/ckpt.pt", "step": 2, "metrics": {"ap3d_50": 0.25}},
        exported_metrics={"ap3d_50": 0.24, "range_bins": {"0-50": 0.3, "50-100": None}},
    )


def raw(manifest: Manifest | None = None) -> dict[str, Any]:
    result: dict[str, Any] = json.loads((manifest or make()).to_json())
    return result


@pytest.mark.parametrize("stack", ["R", "C", "L", "R+C", "R+L", "R+C+L"])
def test_round_trip_every_stack(stack: str) -> None:
    m = make(stack=stack)
    again = Manifest.from_json(m.to_json())
    assert again == m
    assert again.to_json() == m.to_json()
    assert [s.name for s in again.inputs] == [
        n for k, n in (("R", "radar_adc"), ("C", "image"), ("L", "lidar_grid")) if k in stack
    ]


def test_json_form_is_the_documented_schema() -> None:
    d = raw()
    assert d["schema_version"] == 1
    assert d["profile"] == {"name": "mini", "hash": MINI.hash}
    assert (d["n_rx"], d["active_rx"]) == (3, [0, 5, 9])
    assert d["channels"]["rx_mask"] == (1 << 0) | (1 << 5) | (1 << 9)
    assert d["inputs"][0] == {
        "name": "radar_adc",
        "shape": [MINI.n_chirp, 3, MINI.n_sample, 2],
        "dtype": "int16",
    }
    assert d["outputs"][0]["columns"] == ["score", "x", "y", "z", "w", "l", "h", "yaw"]
    assert d["steering"] == {
        "shape": [MINI.n_angle, 36],
        "full_shape": [MINI.n_angle, 192],
        "sparsity": 1 - 36 / 192,
    }
    # The copy inside the .onnx cannot hold the file's own hash.
    assert "sha256" not in json.loads(make().to_json(with_sha256=False))["onnx"]


def test_check_profile_and_onnx_accept_the_right_ones() -> None:
    m = make()
    m.check_profile(MINI)
    m.check_onnx(ONNX_BYTES)


def test_tampered_onnx_refused() -> None:
    with pytest.raises(ExportError, match="changed or replaced after export"):
        make().check_onnx(ONNX_BYTES + b"\0")


def test_manifest_for_another_profile_refused() -> None:
    with pytest.raises(ExportError, match="export is for profile 'mini'.*runs 'radial'"):
        make().check_profile(RADIAL)


def test_changed_profile_hash_refused() -> None:
    d = raw()
    other = "0123456789abcdef"
    d["profile"]["hash"] = other
    d["channels"]["profile_hash"] = other
    m = Manifest.from_dict(d)
    with pytest.raises(ExportError, match="profile changed since export"):
        m.check_profile(MINI)


def _edit(path: str, value: Any) -> dict[str, Any]:
    d = raw()
    keys = path.split(".")
    node: Any = d
    for k in keys[:-1]:
        node = node[int(k)] if k.isdigit() else node[k]
    last = keys[-1]
    if value is _DELETE:
        del node[last]
    else:
        node[int(last) if last.isdigit() else last] = value
    return d


_DELETE = object()


@pytest.mark.parametrize(
    ("path", "value", "match"),
    [
        ("schema_version", 4, "schema_version 4"),
        ("stack", "R+X", "stack must be one of"),
        ("precision", "fp16", "precision must be one of"),
        ("n_rx", 4, "disagree with its channels"),  # schema 1: n_R as "n_rx"
        ("active_rx", [0, 5, 10], "disagree with its channels"),
        ("profile.name", "radial", "channels are for 'mini'"),
        ("inputs.0.shape", [64, 4, 128, 2], "the wire layout of the active Rx"),
        ("inputs.0.dtype", "float32", "must be int16 of rank 4"),
        ("inputs.1.shape", [96, 160, 4], r"must be \[H, W, 3\]"),
        ("inputs.1.name", "camera", "needs inputs"),
        ("outputs.0.shape", [20, 7], "float32 \\[K, 8\\]"),
        ("outputs.0.columns", ["score", "x", "y", "z", "w", "l", "h", "heading"], "columns"),
        ("onnx.sha256", "ABC", "64 lower-case hex"),
        ("onnx.file", "../model.onnx", "plain file name"),
        ("onnx.opset", 17, "opset must be an integer >= 18"),
        ("steering.shape", [64, 48], "steering shape"),
        ("steering.sparsity", 1.5, "sparsity"),
        ("steering.sparsity", 0.5, "does not match its shapes"),
        ("source.step", -1, "non-negative"),
        ("channels.rx_mask", 7, "disagrees with its index list"),
        ("exported_metrics", {"ap": float("nan")}, "without NaN"),
        ("source.checkpoint", _DELETE, "missing keys \\['checkpoint'\\]"),
        ("onnx.extra", 1, "unknown keys \\['extra'\\]"),
    ],
)
def test_inconsistent_manifest_refused(path: str, value: Any, match: str) -> None:
    d = _edit(path, value)
    with pytest.raises(ExportError, match=match):
        Manifest.from_dict(d)


def test_missing_image_input_for_camera_stack_refused() -> None:
    d = raw()
    del d["inputs"][1]
    with pytest.raises(ExportError, match=r"needs inputs \['radar_adc', 'image'\]"):
        Manifest.from_dict(d)


def test_not_json_refused() -> None:
    with pytest.raises(ExportError, match="not valid JSON"):
        Manifest.from_json("{")
    with pytest.raises(ExportError, match="not valid JSON"):
        Manifest.from_json(raw_text_with_nan())
    with pytest.raises(ExportError, match="must be a JSON object"):
        Manifest.from_json("[1, 2]")


def raw_text_with_nan() -> str:
    return make().to_json().replace('"ap3d_50": 0.24', '"ap3d_50": NaN')


def test_radar_input_shape_must_match_profile() -> None:
    # A radial-sized radar input under a mini profile label is refused against the profile.
    d = raw()
    d["inputs"][0]["shape"] = [RADIAL.n_chirp, 3, RADIAL.n_sample, 2]
    m = Manifest.from_dict(d)
    with pytest.raises(ExportError, match="does not match profile 'mini'"):
        m.check_profile(MINI)
