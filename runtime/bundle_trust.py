"""Signed export bundles: the format both sides share, and the vehicle's verdict on one.

An export directory may carry ``signature.json``, written by ``deeperradar-export
--sign-key PRIV`` (``export.signing``), in the style of a TUF/Uptane targets role::

    {"schema_version": 2, "algorithm": "ed25519", "key_id": "<16 hex>",
     "public_key": "<64 hex>",
     "signed": {"files": {"channels.json": "<sha256>", "manifest.json": "<sha256>",
                          "model.onnx": "<sha256>"},
                "version": 7, "created": 1766640000, "expires": null,
                "target": {"profile": "mini", "radar": null}},
     "signature": "<128 hex>"}

The Ed25519 signature is over `signed_bytes` (the canonical JSON of ``algorithm``,
``key_id`` and ``signed``): every file of the bundle, the list itself, the bundle's
version (monotonic per signing key), its creation and expiry times (Unix seconds) and its
target (the radar profile, optionally one radar's id). ``public_key`` lets any runtime check
that a present signature is sound even when it trusts no key: a forged or zeroed signature
is refused whatever the configuration.

`parse_signature` is the only reader of the unverified ``signature.json`` (bounded: size,
nesting, exact keys); `verify_signature` checks it against its own public key; `judge`
applies a `TrustPolicy` (trusted and retired keys, ``--allow-unsigned``, the clock, the
highest version accepted so far); `check_files` compares the very bytes that will be parsed
and run with the signed hashes. Nothing of the manifest is parsed before all of that passed.
"""

from __future__ import annotations

import hashlib
import json
import logging
import re
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from cryptography.exceptions import InvalidSignature
from cryptography.hazmat.primitives import serialization
from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PublicKey

from deeperradar.hwconfig.errors import ExportError

from .bundle_io import parse_json
from .manifest import CHANNELS_FILE, MANIFEST_FILE

log = logging.getLogger(__name__)

SIGNATURE_FILE = "signature.json"
SIGNATURE_SCHEMA = 2
ALGORITHM = "ed25519"
_HEX16 = re.compile(r"[0-9a-f]{16}")
_HEX64 = re.compile(r"[0-9a-f]{64}")
_HEX128 = re.compile(r"[0-9a-f]{128}")
_DOC_KEYS = {"schema_version", "algorithm", "key_id", "public_key", "signed", "signature"}
_SIGNED_KEYS = {"files", "version", "created", "expires", "target"}


def key_id(public: Ed25519PublicKey) -> str:
    """16 hex digits naming a public key (a hash of its raw 32 bytes)."""
    raw = public.public_bytes(serialization.Encoding.Raw, serialization.PublicFormat.Raw)
    return hashlib.sha256(b"deeperradar signing key\0" + raw).hexdigest()[:16]


def raw_public(public: Ed25519PublicKey) -> str:
    """The key's raw 32 bytes as 64 hex digits (``public_key`` of signature.json)."""
    return public.public_bytes(serialization.Encoding.Raw, serialization.PublicFormat.Raw).hex()


@dataclass(frozen=True)
class BundleMeta:
    """What a signature says about its bundle (TUF/Uptane targets metadata)."""

    files: Mapping[str, str]  # file name -> sha256 hex
    version: int  # >= 1; monotonic per signing key
    created: int  # Unix seconds
    expires: int | None = None  # Unix seconds; None: no expiry
    profile: str = ""  # the radar profile the bundle is for
    radar: str | None = None  # one radar's id, or None: any radar of the profile

    def to_dict(self) -> dict[str, Any]:
        return {
            "files": dict(sorted(self.files.items())),
            "version": self.version,
            "created": self.created,
            "expires": self.expires,
            "target": {"profile": self.profile, "radar": self.radar},
        }


def signed_bytes(algorithm: str, key: str, meta: BundleMeta) -> bytes:
    """The canonical bytes a bundle signature covers."""
    doc = {"algorithm": algorithm, "key_id": key, "signed": meta.to_dict()}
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
    return public_key_from_pem(data, str(path))


def public_key_from_pem(data: bytes, where: str) -> Ed25519PublicKey:
    try:
        key = serialization.load_pem_public_key(data)
    except ValueError as err:
        raise ExportError(
            f"trust key {where} is not a PEM public key (deeperradar-keys signing writes one)"
        ) from err
    if not isinstance(key, Ed25519PublicKey):
        raise ExportError(f"trust key {where} is a {type(key).__name__}, expected Ed25519")
    return key


@dataclass(frozen=True)
class Signature:
    """A parsed ``signature.json``: not yet verified."""

    key_id: str
    public: Ed25519PublicKey
    meta: BundleMeta
    signature: bytes


def _is_time(value: object) -> bool:
    return isinstance(value, int) and not isinstance(value, bool) and 0 <= value < 1 << 40


def parse_signature(data: bytes, where: str) -> Signature:
    """The fields of ``signature.json`` bytes, shape-checked (ExportError otherwise)."""
    raw = parse_json(data, where)
    if not isinstance(raw, dict) or set(raw) != _DOC_KEYS:
        version = raw.get("schema_version") if isinstance(raw, dict) else None
        if version == 1:
            raise ExportError(
                f"{where} is a schema 1 signature (no version, expiry or target): re-sign the "
                "bundle with this deeperradar-export"
            )
        raise ExportError(
            f"{where} must be a JSON object with exactly the keys {sorted(_DOC_KEYS)}"
        )
    if raw["schema_version"] != SIGNATURE_SCHEMA or raw["algorithm"] != ALGORITHM:
        raise ExportError(
            f"{where}: schema {raw['schema_version']!r} / algorithm {raw['algorithm']!r}; this "
            f"runtime verifies schema {SIGNATURE_SCHEMA} {ALGORITHM}"
        )
    kid, pub, sig, signed = raw["key_id"], raw["public_key"], raw["signature"], raw["signed"]
    if not (isinstance(kid, str) and _HEX16.fullmatch(kid)):
        raise ExportError(f"{where}: key_id must be 16 hex digits")
    if not (isinstance(pub, str) and _HEX64.fullmatch(pub)):
        raise ExportError(f"{where}: public_key must be 64 hex digits (raw Ed25519)")
    if not (isinstance(sig, str) and _HEX128.fullmatch(sig)):
        raise ExportError(f"{where}: signature must be 128 hex digits (Ed25519)")
    if not isinstance(signed, dict) or set(signed) != _SIGNED_KEYS:
        raise ExportError(f"{where}: signed must hold exactly {sorted(_SIGNED_KEYS)}")
    files, version, target = signed["files"], signed["version"], signed["target"]
    if not isinstance(files, dict) or not all(
        isinstance(k, str) and isinstance(v, str) and _HEX64.fullmatch(v) for k, v in files.items()
    ):
        raise ExportError(f"{where}: files must map file names to sha256 hex digests")
    if not (isinstance(version, int) and not isinstance(version, bool) and version >= 1):
        raise ExportError(f"{where}: version must be an integer >= 1, got {version!r}")
    expires = signed["expires"]
    if not _is_time(signed["created"]) or not (expires is None or _is_time(expires)):
        raise ExportError(f"{where}: created and expires must be Unix seconds (expires or null)")
    if (
        not isinstance(target, dict)
        or set(target) != {"profile", "radar"}
        or not isinstance(target["profile"], str)
        or not (target["radar"] is None or isinstance(target["radar"], str))
    ):
        raise ExportError(f"{where}: target must be {{'profile': name, 'radar': id or null}}")
    meta = BundleMeta(
        files, version, signed["created"], expires, target["profile"], target["radar"]
    )
    try:
        public = Ed25519PublicKey.from_public_bytes(bytes.fromhex(pub))
    except ValueError as err:
        raise ExportError(f"{where}: public_key is not an Ed25519 key") from err
    return Signature(kid, public, meta, bytes.fromhex(sig))


def verify_signature(sig: Signature, where: str) -> None:
    """ExportError unless the signature verifies under the public key it names."""
    if key_id(sig.public) != sig.key_id:
        raise ExportError(f"{where}: key_id {sig.key_id} is not the id of its public_key")
    try:
        sig.public.verify(sig.signature, signed_bytes(ALGORITHM, sig.key_id, sig.meta))
    except InvalidSignature as err:
        raise ExportError(
            f"the signature in {where} does not verify (key {sig.key_id}): {SIGNATURE_FILE} "
            "was altered or forged"
        ) from err


@dataclass(frozen=True)
class TrustPolicy:
    """What this runtime accepts: which keys, whether unsigned bundles may run, and where
    the highest accepted version per key is kept (``runtime.trust_store`` builds one)."""

    keys: Mapping[str, Ed25519PublicKey] = field(default_factory=dict)  # key id -> key
    retired: frozenset[str] = frozenset()
    allow_unsigned: bool = False
    versions: Mapping[str, int] = field(default_factory=dict)  # key id -> highest accepted
    radar_id: str | None = None
    source: str = "no trust store"  # where the keys came from, for messages
    versions_file: Path | None = None  # where an accepted version is recorded (None: nowhere)


@dataclass(frozen=True)
class Verdict:
    """`judge`'s answer: the key a bundle was accepted under (None: run as unsigned)."""

    key_id: str | None
    meta: BundleMeta | None
    note: str | None = None  # the warning an unsigned run prints


def judge(sig: Signature | None, policy: TrustPolicy, now: int, where: str) -> Verdict:
    """Accept or refuse a bundle's (verified) signature under ``policy`` at time ``now``."""
    allow = "pass --allow-unsigned to run it anyway"
    if sig is None:
        if not policy.allow_unsigned:
            raise ExportError(
                f"export {where} is not signed (no {SIGNATURE_FILE}): sign it with "
                f"deeperradar-export --sign-key, or {allow}"
            )
        return Verdict(None, None, f"running the UNSIGNED export {where} (--allow-unsigned)")
    kid = sig.key_id
    if kid in policy.retired:
        raise ExportError(
            f"export {where} is signed by key {kid}, which is retired in {policy.source}: refused"
        )
    trusted = policy.keys.get(kid)
    if trusted is None:
        if policy.allow_unsigned:
            return Verdict(
                None,
                None,
                f"export {where} is signed by key {kid}, which {policy.source} does not trust: "
                "running it as UNSIGNED (--allow-unsigned)",
            )
        keys = ", ".join(sorted(policy.keys)) or "none"
        raise ExportError(
            f"export {where} is signed by key {kid}, not by the trusted key ({keys}; "
            f"{policy.source}): {allow}"
        )
    if raw_public(trusted) != raw_public(sig.public):
        raise ExportError(f"export {where}: key {kid} is not the trusted key of that id")
    meta = sig.meta
    if meta.expires is not None and now >= meta.expires:
        raise ExportError(
            f"export {where} (version {meta.version}, key {kid}) expired at {meta.expires} "
            f"(Unix seconds; now {now}): refused"
        )
    highest = policy.versions.get(kid, 0)
    if meta.version < highest:
        raise ExportError(
            f"export {where} is version {meta.version} of key {kid}, but version {highest} "
            "already ran here: a rollback is refused"
        )
    if meta.radar is not None and meta.radar != policy.radar_id:
        raise ExportError(
            f"export {where} is signed for radar {meta.radar!r}, this runtime is for "
            f"{policy.radar_id!r} (--radar-id): refused"
        )
    return Verdict(kid, meta)


def check_files(meta: BundleMeta, contents: Mapping[str, bytes], where: str) -> None:
    """ExportError unless ``contents`` (name -> the bytes read) are exactly the signed files."""
    if sorted(meta.files) != sorted(contents):
        raise ExportError(
            f"export {where}: the signature covers {sorted(meta.files)}, the bundle is "
            f"{sorted(contents)}"
        )
    for name, data in sorted(contents.items()):
        got = hashlib.sha256(data).hexdigest()
        if got != meta.files[name]:
            raise ExportError(
                f"export {where}: {name} has sha256 {got[:16]}..., the signed bundle "
                f"records {meta.files[name][:16]}...: changed after signing"
            )


def model_file(meta: BundleMeta, where: str) -> str:
    """The model's file name as the signature lists it (the one that is not JSON metadata)."""
    others = sorted(set(meta.files) - {MANIFEST_FILE, CHANNELS_FILE})
    if len(others) != 1 or not {MANIFEST_FILE, CHANNELS_FILE} <= set(meta.files):
        raise ExportError(
            f"export {where}: the signature must cover {MANIFEST_FILE}, {CHANNELS_FILE} and one "
            f"model file, it covers {sorted(meta.files)}"
        )
    return others[0]
