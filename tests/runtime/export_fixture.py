"""Test fixture: a small ONNX graph with an export's signature, written as an export directory.

Not the product's model (that is ``deeperradar-export``'s): a hand-built graph whose boxes
are a known function of its inputs, so a test can prove which bytes the runner fed it.
Every row of ``boxes`` (K, 8) is ``BASE[k] + [wr . radar, mean(image), mean(lidar), 0...]``
where ``wr`` is a fixed weight array of the radar input's shape: a transposed or
mis-sliced radar input gives a different sum.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import numpy.typing as npt
import onnx
from onnx import TensorProto, helper, numpy_helper

from deeperradar.hwconfig.channels import ChannelConfig
from deeperradar.hwconfig.profile import Profile
from deeperradar.runtime.manifest import (
    CHANNELS_FILE,
    IMAGE_INPUT,
    LIDAR_INPUT,
    MANIFEST_FILE,
    RADAR_INPUT,
    Manifest,
    OnnxFile,
    TensorSpec,
    boxes_output,
    radar_input,
    sha256_hex,
    steering_for,
    uses,
    velocity_for,
)
from deeperradar.runtime.model_binding import METADATA_KEY

IMAGE_SHAPE = (24, 40, 3)
TOP_K = 6
_ONNX_TYPES = {"int16": TensorProto.INT16, "uint8": TensorProto.UINT8, "float32": TensorProto.FLOAT}


def radar_weights(shape: tuple[int, ...]) -> npt.NDArray[np.float32]:
    """The fixed weights (same shape as the radar input) of the radar sum."""
    rng = np.random.default_rng(7)
    return rng.uniform(-1e-6, 1e-6, size=shape).astype(np.float32)


def base_boxes(k: int = TOP_K) -> npt.NDArray[np.float32]:
    """Boxes the graph adds the input sums to: descending scores, cars ahead."""
    rows = [[0.9 - 0.1 * i, 10.0 + 5 * i, -2.0 + i, 0.8, 1.9, 4.5, 1.6, 0.1 * i] for i in range(k)]
    return np.asarray(rows, dtype=np.float32)  # (K, 8)


def expected_boxes(
    radar: npt.NDArray[np.int16] | None,
    image: npt.NDArray[np.uint8] | None = None,
    lidar: npt.NDArray[np.float32] | None = None,
) -> npt.NDArray[np.float32]:
    """What the fixture graph returns for these inputs (numpy, float64 then float32)."""
    add = np.zeros(8)
    if radar is not None:
        add[0] = float((radar.astype(np.float64) * radar_weights(radar.shape)).sum())
    if image is not None:
        add[1] = float(image.astype(np.float64).mean())
    if lidar is not None:
        add[2] = float(lidar.astype(np.float64).mean())
    return (base_boxes() + add).astype(np.float32)


def fixture_graph(inputs: tuple[TensorSpec, ...], k: int = TOP_K, opset: int = 18) -> bytes:
    """The serialised fixture model for these inputs (see the module doc)."""
    nodes, inits, parts = [], [numpy_helper.from_array(base_boxes(k), "base")], []
    zero = numpy_helper.from_array(np.zeros(1, np.float32), "zero")
    inits.append(zero)
    for spec in inputs:
        f = f"{spec.name}_f"
        nodes.append(helper.make_node("Cast", [spec.name], [f], to=TensorProto.FLOAT))
        if spec.name == RADAR_INPUT:
            inits.append(numpy_helper.from_array(radar_weights(spec.shape), "wr"))
            nodes.append(helper.make_node("Mul", [f, "wr"], [f"{f}_w"]))
            nodes.append(helper.make_node("ReduceSum", [f"{f}_w"], [f"{f}_s"], keepdims=0))
        else:
            nodes.append(helper.make_node("ReduceMean", [f], [f"{f}_s"], keepdims=0))
        nodes.append(helper.make_node("Reshape", [f"{f}_s", "one"], [f"{spec.name}_v"]))
        parts.append(spec.name)
    inits.append(numpy_helper.from_array(np.array([1], np.int64), "one"))
    order = [RADAR_INPUT, IMAGE_INPUT, LIDAR_INPUT]
    cols = [f"{n}_v" if n in parts else "zero" for n in order] + ["zero"] * 5
    nodes.append(helper.make_node("Concat", cols, ["add"], axis=0))
    nodes.append(helper.make_node("Add", ["base", "add"], ["boxes"]))
    graph = helper.make_graph(
        nodes,
        "export_fixture",
        [helper.make_tensor_value_info(s.name, _ONNX_TYPES[s.dtype], s.shape) for s in inputs],
        [helper.make_tensor_value_info("boxes", TensorProto.FLOAT, [k, 8])],
        initializer=inits,
    )
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", opset)])
    onnx.checker.check_model(model, full_check=True)
    return model.SerializeToString()


def fixture_inputs(profile: Profile, stack: str, n_r: int) -> tuple[TensorSpec, ...]:
    inputs = [radar_input(profile, n_r)] if uses(stack, "R") else []
    if uses(stack, "C"):
        inputs.append(TensorSpec(IMAGE_INPUT, IMAGE_SHAPE, "uint8"))
    if uses(stack, "L"):
        inputs.append(TensorSpec(LIDAR_INPUT, (4, profile.n_angle, profile.n_range), "float32"))
    return tuple(inputs)


def with_manifest(model: bytes, manifest: Manifest) -> bytes:
    """``model`` with ``manifest`` (less its sha256) in its metadata, as the exporter writes."""
    proto = onnx.load_from_string(model)
    del proto.metadata_props[:]
    entry = proto.metadata_props.add()
    entry.key, entry.value = METADATA_KEY, manifest.to_json(indent=None, with_sha256=False)
    return bytes(proto.SerializeToString())


def write_fixture_export(
    directory: Path,
    profile: Profile,
    rx: tuple[int, ...],
    stack: str = "R",
    tx: tuple[int, ...] | None = None,
) -> Manifest:
    """An export directory (model.onnx, manifest.json, channels.json) of the fixture graph,
    for the Rx ``rx`` and the Tx ``tx`` (all when None); a schema 2 manifest (its Tx block)."""
    channels = ChannelConfig.for_profile(profile, rx, tx)
    inputs = fixture_inputs(profile, stack, len(rx))
    draft = Manifest(
        profile.name,
        profile.hash,
        stack,
        channels,
        steering_for(profile, channels),
        inputs,
        (boxes_output(TOP_K),),
        OnnxFile("model.onnx", "0" * 64, 18),
        source={"checkpoint": "fixture", "step": 0, "metrics": {}},
        exported_metrics={},
        max_velocity_mps=velocity_for(profile, channels),
    )
    # Like the exporter: the model carries the manifest (less its sha256) in its metadata.
    model = with_manifest(fixture_graph(inputs), draft)
    manifest = dataclasses.replace(draft, onnx=OnnxFile("model.onnx", sha256_hex(model), 18))
    directory.mkdir(parents=True, exist_ok=True)
    (directory / "model.onnx").write_bytes(model)
    (directory / MANIFEST_FILE).write_text(manifest.to_json())
    (directory / CHANNELS_FILE).write_text(channels.to_json(indent=1))
    return manifest


def make_real_export(
    work: Path,
    profile: str = "mini",
    stack: str = "R",
    n_r: int = 3,
    extra: tuple[str, ...] = (),
) -> Path:
    """A real export: a tiny checkpoint from ``training.loop.train`` (1 step on 2 frames)
    through ``deeperradar-export`` in its own process (``extra``: more export flags).
    Returns the export directory."""
    import subprocess
    import sys

    from deeperradar.training.config import DataConfig, TrainConfig
    from deeperradar.training.detector.config import DetectorConfig
    from deeperradar.training.loop import train
    from deeperradar.training.model import ModelConfig

    config = TrainConfig(
        profile=profile,
        model=ModelConfig(detector=DetectorConfig(stack=stack)),
        data=DataConfig(n_train=2, n_test=2),
        steps=1,
        batch_size=2,
        checkpoint_every=1,
        log_every=1,
    )
    train(config, work / "run", cache_dir=work / "cache", evaluate_at_end=False)
    out = work / "export"
    cmd = [
        sys.executable, "-m", "deeperradar.export.cli", str(work / "run" / "checkpoint.pt"),
        "--out", str(out), "--n-r", str(n_r), "--verify-frames", "1", "--ap-frames", "2",
        "--quiet", *extra,
    ]  # fmt: skip
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return out


def sign_fixture_export(
    directory: Path,
    key: Path,
    *,
    version: int | None = None,
    expires_s: float | None = None,
    radar: str | None = None,
    now: float | None = None,
) -> dict[str, object]:
    """Sign an export directory's three files with the private key ``key`` (as
    ``deeperradar-export --sign-key`` does); returns the signed metadata."""
    import json

    from deeperradar.export.signing import SigningConfig, sign_bundle

    names = ("model.onnx", MANIFEST_FILE, CHANNELS_FILE)
    files = {name: (directory / name).read_bytes() for name in names}
    profile = json.loads(files[MANIFEST_FILE])["profile"]["name"]
    doc = sign_bundle(
        SigningConfig(key=key).open(),
        files,
        profile,
        version=version,
        expires_s=expires_s,
        radar=radar,
        now=now,
    )
    (directory / "signature.json").write_bytes(doc)
    signed: dict[str, object] = json.loads(doc)["signed"]
    return signed
