"""Signing export bundles (the factory's side; ``runtime.bundle_trust`` verifies on the vehicle).

`write_signing_key` makes an Ed25519 key pair: ``PRIV`` (PKCS#8 PEM, mode 600, created
exclusively: an existing key is never overwritten; encrypted under a passphrase when one is
given) and ``PRIV.pub`` (PEM, mode 644), the only file a vehicle needs. `load_signing_key`
refuses a private key that group or others may read, and an encrypted one without its
passphrase. A `Signer` is either such a key (`LocalSigner`) or an external command that
holds the key elsewhere, an HSM or a signing service (`ExternalSigner`: the bytes to sign on
its stdin, the signature as hex on its stdout, checked against its public key here).

Each bundle's metadata (``runtime.bundle_trust.BundleMeta``) carries a version: by default
one more than the last this key signed, kept in a counter file beside the key
(``PRIV.version``, or ``PUB.version`` for an external signer); ``--bundle-version N``
overrides it (the counter then holds the larger of the two). `sign_bundle` returns the
``signature.json`` bytes.
"""

from __future__ import annotations

import hashlib
import json
import os
import subprocess
import time
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

from cryptography.hazmat.primitives import serialization
from cryptography.hazmat.primitives.asymmetric.ed25519 import (
    Ed25519PrivateKey,
    Ed25519PublicKey,
)

from deeperradar.hwconfig.errors import ConfigError, ExportError
from deeperradar.hwconfig.files import read_private, write_atomic
from deeperradar.runtime.bundle_trust import (
    ALGORITHM,
    SIGNATURE_SCHEMA,
    BundleMeta,
    key_id,
    load_public_key,
    raw_public,
    signed_bytes,
)

SIGNER_TIMEOUT_S = 60.0


def public_path(private: Path) -> Path:
    """Where the public half of ``private`` is written: beside it, ``.pub`` appended."""
    return private.with_name(private.name + ".pub")


def counter_path(key_file: Path) -> Path:
    """The version counter kept beside a signing key (or an external signer's public key)."""
    return key_file.with_name(key_file.name + ".version")


def _write_exclusive(path: Path, data: bytes, mode: int) -> None:
    try:
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, mode)
        with os.fdopen(fd, "wb") as f:
            f.write(data)
    except FileExistsError as err:
        raise ConfigError(f"{path} exists; a key is never overwritten") from err
    except OSError as err:
        raise ConfigError(f"cannot write {path}: {err}") from err


def write_signing_key(private: Path, passphrase: bytes | None = None) -> str:
    """A new Ed25519 pair at ``private`` (600; encrypted under ``passphrase`` if given) and
    ``private.pub`` (644); returns its key id."""
    pub = public_path(private)
    if pub.exists():
        raise ConfigError(f"{pub} exists; a key is never overwritten")
    if passphrase is not None and not passphrase:
        raise ConfigError("an empty passphrase protects nothing: give one, or none at all")
    key = Ed25519PrivateKey.generate()
    encryption: serialization.KeySerializationEncryption = (
        serialization.NoEncryption()
        if passphrase is None
        else serialization.BestAvailableEncryption(passphrase)
    )
    pem = key.private_bytes(
        serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8, encryption
    )
    _write_exclusive(private, pem, 0o600)
    public_pem = key.public_key().public_bytes(
        serialization.Encoding.PEM, serialization.PublicFormat.SubjectPublicKeyInfo
    )
    _write_exclusive(pub, public_pem, 0o644)
    return key_id(key.public_key())


def is_encrypted(path: Path) -> bool:
    """Whether the PEM private key at ``path`` is encrypted (readable only with a passphrase)."""
    return b"ENCRYPTED" in read_private(path, "the signing key")[:64]


def load_signing_key(path: Path, passphrase: bytes | None = None) -> Ed25519PrivateKey:
    """The private key at ``path`` (ConfigError if unreadable, not Ed25519, not mode 600, or
    encrypted and ``passphrase`` is missing or wrong)."""
    data = read_private(path, "the signing key")
    encrypted = b"ENCRYPTED" in data[:64]
    if encrypted and passphrase is None:
        raise ConfigError(
            f"signing key {path} is encrypted: give its passphrase (--sign-passphrase-file, "
            "--sign-passphrase-env, or a terminal to be asked on)"
        )
    try:
        key = serialization.load_pem_private_key(data, password=passphrase if encrypted else None)
    except (ValueError, TypeError) as err:
        raise ConfigError(
            f"signing key {path}: "
            + ("wrong passphrase" if encrypted else "not a PEM private key")
            + " (deeperradar-keys signing writes one)"
        ) from err
    if not isinstance(key, Ed25519PrivateKey):
        raise ConfigError(f"signing key {path} is a {type(key).__name__}, expected Ed25519")
    return key


class Signer(Protocol):
    """Whatever makes the Ed25519 signature of a bundle."""

    @property
    def counter(self) -> Path:
        """Where this signer's bundle version counter lives."""
        ...

    def public_key(self) -> Ed25519PublicKey: ...

    def sign(self, data: bytes) -> bytes: ...


@dataclass(frozen=True)
class LocalSigner:
    """A private key file on this machine."""

    key: Ed25519PrivateKey
    counter: Path

    def public_key(self) -> Ed25519PublicKey:
        return self.key.public_key()

    def sign(self, data: bytes) -> bytes:
        return self.key.sign(data)


@dataclass(frozen=True)
class ExternalSigner:
    """A command that signs (an HSM's tool, a signing service's client): the bytes on its
    stdin, 128 hex digits of Ed25519 signature on its stdout; checked before use."""

    command: tuple[str, ...]
    public: Ed25519PublicKey
    counter: Path

    def public_key(self) -> Ed25519PublicKey:
        return self.public

    def sign(self, data: bytes) -> bytes:
        name = self.command[0]
        try:
            proc = subprocess.run(
                list(self.command), input=data, capture_output=True, timeout=SIGNER_TIMEOUT_S
            )
        except (OSError, subprocess.TimeoutExpired) as err:
            raise ExportError(f"external signer {name} did not run: {err}") from err
        if proc.returncode != 0:
            tail = proc.stderr.decode(errors="replace").strip().splitlines()[-1:] or [""]
            raise ExportError(f"external signer {name} failed (rc {proc.returncode}): {tail[0]}")
        try:
            signature = bytes.fromhex(proc.stdout.decode("ascii").strip())
        except (UnicodeDecodeError, ValueError) as err:
            raise ExportError(f"external signer {name} did not print a hex signature") from err
        try:
            self.public.verify(signature, data)
        except Exception as err:  # cryptography's InvalidSignature, or a wrong length
            raise ExportError(
                f"external signer {name} returned a signature that does not verify with its "
                "public key (--signer-pub): wrong key or wrong tool"
            ) from err
        return signature


@dataclass(frozen=True)
class SigningConfig:
    """How an export is signed (``deeperradar-export --sign-key`` / ``--signer``)."""

    key: Path | None = None  # a private key file ...
    passphrase: bytes | None = None  # ... and its passphrase, when encrypted
    signer_command: tuple[str, ...] = ()  # ... or an external signer ...
    signer_public: Path | None = None  # ... and its public key
    version: int | None = None  # None: the counter beside the key, plus one
    expires_s: float | None = None  # seconds from signing; None: no expiry
    radar: str | None = None  # sign for this one radar only (target.radar)

    def __post_init__(self) -> None:
        if (self.key is None) == (not self.signer_command):
            raise ConfigError("sign with a key file (--sign-key) or an external --signer, one")
        if self.signer_command and self.signer_public is None:
            raise ConfigError("--signer needs the signer's public key (--signer-pub PUB)")
        if self.version is not None and (isinstance(self.version, bool) or self.version < 1):
            raise ConfigError(f"--bundle-version must be >= 1, got {self.version!r}")
        if self.expires_s is not None and not self.expires_s > 0:
            raise ConfigError(f"--expires-days must be positive, got {self.expires_s / 86400}")

    def open(self) -> Signer:
        """The signer, its key read now (so a wrong passphrase fails before any work)."""
        if self.key is not None:
            return LocalSigner(load_signing_key(self.key, self.passphrase), counter_path(self.key))
        assert self.signer_public is not None  # __post_init__
        try:
            public = load_public_key(self.signer_public)
        except ExportError as err:
            raise ConfigError(str(err)) from err
        return ExternalSigner(self.signer_command, public, counter_path(self.signer_public))


def next_version(counter: Path, override: int | None) -> int:
    """The bundle version to sign (see the module doc); the counter is updated."""
    try:
        current = int(counter.read_text(encoding="ascii").strip())
    except FileNotFoundError:
        current = 0
    except (OSError, ValueError, UnicodeDecodeError) as err:
        raise ConfigError(
            f"bundle version counter {counter} is unreadable ({err}): fix it, or give "
            "--bundle-version N"
        ) from err
    version = current + 1 if override is None else override
    try:
        write_atomic(counter, f"{max(current, version)}\n", fsync=True, mode=0o600)
    except OSError as err:
        raise ConfigError(f"cannot keep the bundle version counter {counter}: {err}") from err
    return version


def sign_bundle(
    signer: Signer,
    files: Mapping[str, bytes],
    profile: str,
    *,
    version: int | None = None,
    expires_s: float | None = None,
    radar: str | None = None,
    now: float | None = None,
) -> bytes:
    """``signature.json`` for a bundle of ``files`` (name -> bytes) made for ``profile``;
    ``version``/``expires_s``/``radar`` as in `SigningConfig`, ``now`` in Unix seconds."""
    created = int(time.time() if now is None else now)
    public = signer.public_key()
    kid = key_id(public)
    meta = BundleMeta(
        {name: hashlib.sha256(data).hexdigest() for name, data in sorted(files.items())},
        next_version(signer.counter, version),
        created,
        None if expires_s is None else created + int(expires_s),
        profile,
        radar,
    )
    signature = signer.sign(signed_bytes(ALGORITHM, kid, meta))
    doc = {
        "schema_version": SIGNATURE_SCHEMA,
        "algorithm": ALGORITHM,
        "key_id": kid,
        "public_key": raw_public(public),
        "signed": meta.to_dict(),
        "signature": signature.hex(),
    }
    return (json.dumps(doc, indent=2) + "\n").encode()
