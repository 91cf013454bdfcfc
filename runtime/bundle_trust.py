"""Signed export bundles: the vehicle's side (verify), the format both sides share.

An export directory may carry ``signature.json``, written by ``deeperradar-export
--sign-key PRIV`` (``export.signing``)::

    {"schema_version": 1, "algorithm": "ed25519", "key_id": "<16 hex>",
     "files": {"channels.json": "<sha256>", "manifest.json": "<sha256>",
               "model.onnx": "<sha256>"},
     "signature": "<128 hex>"}

The Ed25519 signature is over `signed_bytes` (the canonical JSON of ``algorithm``,
``key_id`` and ``files``), so every file of the bundle and the list itself are covered: a
file changed, added to the list, dropped from it or swapped in from another bundle breaks
it. ``deeperradar-run DIR --trust-key PUB`` refuses, in one line and before anything is
pushed to the radar, a bundle without a signature, one signed by another key, one whose
signature does not verify, and one whose files do not hash to what was signed.

Keys are PEM files (``deeperradar-keys signing PRIV`` writes PRIV, mode 600, and
PRIV.pub); the public key is all a vehicle holds.
"""

from __future__ import annotations

import hashlib
import json
import re
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from cryptography.exceptions import InvalidSignature
from cryptography.hazmat.primitives import serialization
from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PublicKey

from deeperradar.hwconfig.errors import ExportError

from .manifest import CHANNELS_FILE, MANIFEST_FILE

SIGNATURE_FILE = "signature.json"
SIGNATURE_SCHEMA = 1
ALGORITHM = "ed25519"
_HEX64 = re.compile(r"[0-9a-f]{64}")
_HEX128 = re.compile(r"[0-9a-f]{128}")


def key_id(public: Ed25519PublicKey) -> str:
    """16 hex digits naming a public key (a hash of its raw 32 bytes)."""
    raw = public.public_bytes(serialization.Encoding.Raw, serialization.PublicFormat.Raw)
    return hashlib.sha256(b"deeperradar signing key\0" + raw).hexdigest()[:16]


def signed_bytes(algorithm: str, key: str, files: Mapping[str, str]) -> bytes:
    """The canonical bytes a bundle signature covers."""
    doc = {"algorithm": algorithm, "key_id": key, "files": dict(sorted(files.items()))}
    return json.dumps(doc, sort_keys=True, separators=(",", ":")).encode()


def bundle_files(manifest_onnx_file: str) -> tuple[str, ...]:
    """The files a signature must cover: the model, its manifest and its channels."""
    return tuple(sorted((manifest_onnx_file, MANIFEST_FILE, CHANNELS_FILE)))


def load_public_key(path: Path) -> Ed25519PublicKey:
    """An Ed25519 public key from a PEM file (ExportError naming the file otherwise)."""
    try:
        data = path.read_bytes()
    except OSError as err:
        raise ExportError(f"cannot read the trust key {path}: {err}") from err
    try:
        key = serialization.load_pem_public_key(data)
    except ValueError as err:
        raise ExportError(
            f"trust key {path} is not a PEM public key (deeperradar-keys signing writes one)"
        ) from err
    if not isinstance(key, Ed25519PublicKey):
        raise ExportError(f"trust key {path} is a {type(key).__name__}, expected Ed25519")
    return key


def _signature_doc(directory: Path) -> dict[str, Any]:
    path = directory / SIGNATURE_FILE
    try:
        raw = json.loads(path.read_bytes())
    except FileNotFoundError as err:
        raise ExportError(
            f"export {directory} is not signed (no {SIGNATURE_FILE}) and --trust-key asks "
            "for a signed bundle: sign it with deeperradar-export --sign-key"
        ) from err
    except (OSError, ValueError) as err:
        raise ExportError(f"{path} is not a readable JSON signature: {err}") from err
    keys = {"schema_version", "algorithm", "key_id", "files", "signature"}
    if not isinstance(raw, dict) or set(raw) != keys:
        raise ExportError(f"{path} must be a JSON object with exactly the keys {sorted(keys)}")
    if raw["schema_version"] != SIGNATURE_SCHEMA or raw["algorithm"] != ALGORITHM:
        raise ExportError(
            f"{path}: schema {raw['schema_version']!r} / algorithm {raw['algorithm']!r}; this "
            f"runtime verifies schema {SIGNATURE_SCHEMA} {ALGORITHM}"
        )
    files = raw["files"]
    if not isinstance(files, dict) or not all(
        isinstance(k, str) and isinstance(v, str) and _HEX64.fullmatch(v) for k, v in files.items()
    ):
        raise ExportError(f"{path}: files must map file names to sha256 hex digests")
    if not isinstance(raw["signature"], str) or not _HEX128.fullmatch(raw["signature"]):
        raise ExportError(f"{path}: signature must be 128 hex digits (Ed25519)")
    return raw


def verify_bundle(directory: Path, public: Ed25519PublicKey, onnx_file: str) -> str:
    """Raise ExportError unless ``directory`` is signed by ``public``; returns the key id."""
    doc = _signature_doc(directory)
    want_id = key_id(public)
    if doc["key_id"] != want_id:
        raise ExportError(
            f"export {directory} is signed by key {doc['key_id']}, not by the trusted key {want_id}"
        )
    try:
        public.verify(
            bytes.fromhex(doc["signature"]),
            signed_bytes(doc["algorithm"], doc["key_id"], doc["files"]),
        )
    except InvalidSignature as err:
        raise ExportError(
            f"the signature of export {directory} does not verify with the trusted key "
            f"{want_id}: {SIGNATURE_FILE} was altered or forged"
        ) from err
    needed = bundle_files(onnx_file)
    if tuple(sorted(doc["files"])) != needed:
        raise ExportError(
            f"export {directory}: the signature covers {sorted(doc['files'])}, the bundle is "
            f"{list(needed)}"
        )
    for name in needed:
        try:
            got = hashlib.sha256((directory / name).read_bytes()).hexdigest()
        except OSError as err:
            raise ExportError(f"cannot read the export's {name}: {err}") from err
        if got != doc["files"][name]:
            raise ExportError(
                f"export {directory}: {name} has sha256 {got[:16]}..., the signed bundle "
                f"records {doc['files'][name][:16]}...: changed after signing"
            )
    return want_id
