"""The model bound to its manifest: what the .onnx says it was built for must be the manifest.

The exporter writes the manifest (without the sha256, which a file cannot hold of itself)
into the model's ``metadata_props`` under `METADATA_KEY`: active Rx, Tx mask, profile name
and hash, stack, precision, opset, steering shape and sparsity, input layout, source. The
manifest's sha256 binds the manifest to the file; this binds the file to the manifest, so a
manifest and channels.json rewritten for other receivers, or another export's model dropped
in with its sha256 fixed up, are refused: the model still says what it was built for.

Read with ONNX Runtime only (``session.get_modelmeta().custom_metadata_map`` and the graph's
inputs), never the ``onnx`` package: the runtime does not carry it.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from typing import Any

from deeperradar.hwconfig.errors import ExportError

from .manifest import Manifest

METADATA_KEY = "deeperradar.manifest"
# The fields named when they differ, in the order a reader looks for them.
_FIELDS = (
    "active_rx",
    "channels",
    "tx",
    "profile",
    "stack",
    "precision",
    "onnx",
    "steering",
    "inputs",
    "outputs",
    "n_r",
    "n_rx",  # schema 1 and 2: the n_r of schema 3
    "source",
    "exported_metrics",
    "schema_version",
)


def embedded_manifest(metadata: Mapping[str, str], model_file: str) -> dict[str, Any]:
    """The manifest the model file carries (ExportError when it carries none or junk)."""
    text = metadata.get(METADATA_KEY)
    if text is None:
        raise ExportError(
            f"{model_file} does not say what it was built for (no {METADATA_KEY!r} in its "
            "metadata): re-export it with deeperradar-export"
        )
    try:
        raw = json.loads(text)
    except ValueError as err:
        raise ExportError(f"{model_file}: its {METADATA_KEY!r} metadata is not JSON") from err
    if not isinstance(raw, dict):
        raise ExportError(f"{model_file}: its {METADATA_KEY!r} metadata is not a JSON object")
    return raw


def check_binding(manifest: Manifest, metadata: Mapping[str, str]) -> None:
    """Raise ExportError unless the model's embedded manifest is ``manifest`` (bar the sha256)."""
    embedded = embedded_manifest(metadata, manifest.onnx.file)
    want = json.loads(manifest.to_json(indent=None, with_sha256=False))
    differ = [f for f in _FIELDS if embedded.get(f) != want.get(f)]
    differ += sorted(set(embedded) - set(want) - set(_FIELDS))
    if differ:
        first = differ[0]
        raise ExportError(
            f"{manifest.onnx.file} was built for another configuration than its manifest: "
            f"{first} is {_short(embedded.get(first))} in the model, {_short(want.get(first))} "
            f"in manifest.json (differ: {', '.join(differ)})"
        )


def _short(value: object, limit: int = 80) -> str:
    text = json.dumps(value, sort_keys=True)
    return text if len(text) <= limit else text[: limit - 3] + "..."
