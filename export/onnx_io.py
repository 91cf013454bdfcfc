"""ONNX in and out: the dynamo export, the structural checks, metadata, and the atomic write.

An export directory is written into a temporary sibling and renamed into place, so a failure
at any point leaves either nothing or the previous directory (with ``--force``) -- never a
half-written one.
"""

from __future__ import annotations

import io
import logging
import os
import shutil
import tempfile
import warnings
from collections.abc import Mapping
from pathlib import Path

import numpy as np
import onnx
import torch

from deeperradar.hwconfig.errors import ConfigError, ExportError
from deeperradar.runtime.config import probe_writable
from deeperradar.runtime.manifest import RADAR_INPUT, Manifest
from deeperradar.runtime.model_binding import METADATA_KEY

from .graph import DeployModel

log = logging.getLogger(__name__)

OPSET = 18
# Operators a deploy graph must not hold: the design module samples (random ops) and its
# relaxed top-K lives on parameters named after it; neither may survive the strip.
RANDOM_OPS = frozenset(
    {
        "Bernoulli",
        "Dropout",
        "Multinomial",
        "RandomNormal",
        "RandomNormalLike",
        "RandomUniform",
        "RandomUniformLike",
    }
)
DESIGN_PREFIX = "mimo."


def export_onnx(deploy: DeployModel, feeds: Mapping[str, np.ndarray]) -> onnx.ModelProto:
    """Trace ``deploy`` on one frame's feeds with the dynamo exporter; the ONNX model in memory."""
    kwargs = {name: torch.from_numpy(np.ascontiguousarray(feeds[name])) for name in feeds}
    if tuple(kwargs) != deploy.input_names:
        raise ExportError(f"feeds {list(kwargs)} must be {list(deploy.input_names)} in order")
    deploy.eval()
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # the exporter's deprecation chatter
            program = torch.onnx.export(
                deploy,
                (),
                kwargs=kwargs,
                output_names=["boxes"],
                opset_version=OPSET,
                dynamo=True,
                verbose=False,
            )
    except Exception as err:  # the exporter raises many kinds; all mean "no graph"
        raise ExportError(f"torch.onnx.export (dynamo) failed: {err}") from err
    if program is None:
        raise ExportError("torch.onnx.export returned no program")
    model: onnx.ModelProto = program.model_proto
    return model


def to_bytes(model: onnx.ModelProto) -> bytes:
    """Serialise (the graph stays one file: initializers inline, well under 2 GB)."""
    buf = io.BytesIO()
    onnx.save_model(model, buf)
    return buf.getvalue()


def check_model(model: onnx.ModelProto) -> None:
    """``onnx.checker`` full check (with shape inference); ExportError on any finding."""
    try:
        onnx.checker.check_model(model, full_check=True)
    except (onnx.checker.ValidationError, onnx.shape_inference.InferenceError) as err:
        raise ExportError(f"the exported graph fails onnx.checker: {err}") from err


def opset_of(model: onnx.ModelProto) -> int:
    """The default-domain opset the graph was written for."""
    for imp in model.opset_import:
        if imp.domain in ("", "ai.onnx"):
            return int(imp.version)
    raise ExportError("the graph imports no default-domain opset")


def op_types(model: onnx.ModelProto) -> set[str]:
    """Every operator type in the graph, subgraphs and local functions included."""
    found: set[str] = set()

    def walk(graph: onnx.GraphProto) -> None:
        for node in graph.node:
            found.add(node.op_type)
            for attr in node.attribute:
                if attr.type == onnx.AttributeProto.GRAPH:
                    walk(attr.g)
                for sub in attr.graphs:
                    walk(sub)

    walk(model.graph)
    for fn in model.functions:
        found.update(node.op_type for node in fn.node)
    return found


def _input_shape(model: onnx.ModelProto, name: str) -> tuple[int, ...] | None:
    for inp in model.graph.input:
        if inp.name == name:
            dims = inp.type.tensor_type.shape.dim
            return tuple(int(d.dim_value) if d.HasField("dim_value") else -1 for d in dims)
    return None


def check_deploy_graph(model: onnx.ModelProto, deploy: DeployModel) -> None:
    """The graph is a deploy graph: no design module, the declared inputs, n_R receivers in."""
    bad_ops = sorted(op_types(model) & RANDOM_OPS)
    if bad_ops:
        raise ExportError(f"the deploy graph holds sampling operators {bad_ops}")
    names = [init.name for init in model.graph.initializer] + [n.name for n in model.graph.node]
    design = sorted({n for n in names if n.startswith(DESIGN_PREFIX) or ".mimo." in n})
    if design:
        raise ExportError(f"the deploy graph still holds design-module tensors {design[:5]}")
    got = [inp.name for inp in model.graph.input]
    if got != list(deploy.input_names):
        raise ExportError(f"graph inputs {got}, expected {list(deploy.input_names)}")
    for name, shape in deploy.input_shapes().items():
        if _input_shape(model, name) != shape:
            raise ExportError(f"graph input {name!r} is {_input_shape(model, name)}, not {shape}")
    radar = _input_shape(model, RADAR_INPUT)
    if radar is not None and radar[1] != len(deploy.rx):
        raise ExportError(
            f"radar input has {radar[1]} receivers, the export keeps {len(deploy.rx)}"
        )


def with_metadata(model: onnx.ModelProto, manifest: Manifest) -> onnx.ModelProto:
    """A copy of ``model`` carrying the manifest (without its own sha256) in metadata_props."""
    out = onnx.ModelProto()
    out.CopyFrom(model)
    del out.metadata_props[:]
    entry = out.metadata_props.add()
    entry.key = METADATA_KEY
    entry.value = manifest.to_json(indent=None, with_sha256=False)
    out.producer_name = "deeperradar-export"
    return out


def check_out_dir(out: Path, force: bool) -> None:
    """Refuse early (before any work) an output path that would be overwritten, or one whose
    directory cannot be written (the export is made in a sibling and renamed into place)."""
    if out.exists() and not out.is_dir():
        raise ExportError(f"output {out} exists and is not a directory")
    if out.is_dir() and any(out.iterdir()) and not force:
        raise ExportError(f"output directory {out} is not empty: pass --force to replace it")
    parent = out.absolute().parent
    existing = next(p for p in (parent, *parent.parents) if p.exists())  # "/" always exists
    if not existing.is_dir():
        raise ExportError(f"output {out}: {existing} is not a directory")
    try:
        probe_writable(existing, f"output {out}")
    except ConfigError as err:
        raise ExportError(str(err)) from err


def write_dir(out: Path, files: Mapping[str, bytes], force: bool) -> Path:
    """Write ``files`` (name -> bytes) as the directory ``out``, atomically.

    Everything goes into a temporary sibling first (fsynced); then the old directory, if
    any (only with ``force``), is moved aside and the new one renamed into place.
    """
    out = Path(out)
    check_out_dir(out, force)
    parent = out.parent if str(out.parent) else Path(".")
    try:
        parent.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.", suffix=".tmp", dir=parent))
    except OSError as err:
        raise ExportError(f"cannot create the output directory next to {out}: {err}") from err
    old: Path | None = None
    try:
        for name, data in files.items():
            with open(tmp / name, "wb") as fh:
                fh.write(data)
                fh.flush()
                os.fsync(fh.fileno())
        os.chmod(tmp, 0o755)
        if out.exists():
            old = tmp.with_suffix(".old")
            os.replace(out, old)
        os.replace(tmp, out)
    except OSError as err:
        shutil.rmtree(tmp, ignore_errors=True)
        if old is not None and old.exists() and not out.exists():
            os.replace(old, out)  # put the previous export back
        raise ExportError(f"could not write the export to {out}: {err}") from err
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)
    return out
