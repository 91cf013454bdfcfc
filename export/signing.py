"""Signing export bundles (the factory's side; ``runtime.bundle_trust`` verifies on the vehicle).

`write_signing_key` makes an Ed25519 key pair: ``PRIV`` (PKCS#8 PEM, mode 600, created
exclusively: an existing key is never overwritten) and ``PRIV.pub`` (PEM, mode 644), the
only file a vehicle needs. `load_signing_key` refuses a private key that group or others
may read. `sign_files` returns the ``signature.json`` bytes for a bundle's files.
"""

from __future__ import annotations

import hashlib
import json
import os
from collections.abc import Mapping
from pathlib import Path

from cryptography.hazmat.primitives import serialization
from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey

from deeperradar.hwconfig.errors import ConfigError
from deeperradar.hwconfig.files import read_private
from deeperradar.runtime.bundle_trust import (
    ALGORITHM,
    SIGNATURE_SCHEMA,
    key_id,
    signed_bytes,
)


def public_path(private: Path) -> Path:
    """Where the public half of ``private`` is written: beside it, ``.pub`` appended."""
    return private.with_name(private.name + ".pub")


def _write_exclusive(path: Path, data: bytes, mode: int) -> None:
    try:
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, mode)
        with os.fdopen(fd, "wb") as f:
            f.write(data)
    except FileExistsError as err:
        raise ConfigError(f"{path} exists; a key is never overwritten") from err
    except OSError as err:
        raise ConfigError(f"cannot write {path}: {err}") from err


def write_signing_key(private: Path) -> str:
    """A new Ed25519 pair at ``private`` (600) and ``private.pub`` (644); returns its key id."""
    pub = public_path(private)
    if pub.exists():
        raise ConfigError(f"{pub} exists; a key is never overwritten")
    key = Ed25519PrivateKey.generate()
    pem = key.private_bytes(
        serialization.Encoding.PEM,
        serialization.PrivateFormat.PKCS8,
        serialization.NoEncryption(),
    )
    _write_exclusive(private, pem, 0o600)
    public_pem = key.public_key().public_bytes(
        serialization.Encoding.PEM, serialization.PublicFormat.SubjectPublicKeyInfo
    )
    _write_exclusive(pub, public_pem, 0o644)
    return key_id(key.public_key())


def load_signing_key(path: Path) -> Ed25519PrivateKey:
    """The private key at ``path`` (ConfigError if unreadable, not Ed25519, or not mode 600)."""
    data = read_private(path, "the signing key")
    try:
        key = serialization.load_pem_private_key(data, password=None)
    except (ValueError, TypeError) as err:
        raise ConfigError(
            f"signing key {path} is not an unencrypted PEM private key "
            "(deeperradar-keys signing writes one)"
        ) from err
    if not isinstance(key, Ed25519PrivateKey):
        raise ConfigError(f"signing key {path} is a {type(key).__name__}, expected Ed25519")
    return key


def sign_files(key: Ed25519PrivateKey, files: Mapping[str, bytes]) -> bytes:
    """``signature.json`` for a bundle of ``files`` (name -> bytes)."""
    kid = key_id(key.public_key())
    hashes = {name: hashlib.sha256(data).hexdigest() for name, data in sorted(files.items())}
    signature = key.sign(signed_bytes(ALGORITHM, kid, hashes))
    doc = {
        "schema_version": SIGNATURE_SCHEMA,
        "algorithm": ALGORITHM,
        "key_id": kid,
        "files": hashes,
        "signature": signature.hex(),
    }
    return (json.dumps(doc, indent=2) + "\n").encode()
