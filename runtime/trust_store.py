"""Where a vehicle's trust comes from: its trust store, and what it already accepted.

The trust store is configuration, not a flag: ``--trust-store PATH``, else
$DEEPERRADAR_TRUST_STORE, else ``$XDG_CONFIG_HOME/deeperradar/trusted-keys`` (default
``~/.config/deeperradar/trusted-keys``). It is one PEM public key file, or a directory::

    trusted-keys/
        factory-2026.pub     one Ed25519 public key (PEM) per *.pub file
        factory-2027.pub
        retired              key ids no longer trusted, one per line (# comments)

``deeperradar-keys trust STORE PUB`` adds a key, ``deeperradar-keys retire STORE KEY_ID``
retires one (its .pub is removed and its id listed, so copying the .pub back does not bring
it back). ``--trust-key PUB`` adds one key for a single run. A store that group or others
may write is refused: whoever can write it decides what runs.

The highest bundle version accepted per key id is kept in the state directory
(``hwconfig.freshness_store``) as ``bundle-versions.json`` (mode 600), written before the
model runs; an older bundle of that key is then refused (`bundle_trust.judge`).
"""

from __future__ import annotations

import json
import os
import stat
from collections.abc import Mapping
from pathlib import Path

from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PublicKey

from deeperradar.hwconfig.errors import ConfigError, ExportError
from deeperradar.hwconfig.files import write_atomic
from deeperradar.hwconfig.freshness_store import secure_state_dir, secure_state_file

from .bundle_io import parse_json
from .bundle_trust import TrustPolicy, key_id, load_public_key, public_key_from_pem

STORE_ENV = "DEEPERRADAR_TRUST_STORE"
RETIRED_FILE = "retired"
VERSIONS_FILE = "bundle-versions.json"
_PEM_CAP = 64 << 10


def default_store(env: Mapping[str, str] | None = None) -> Path:
    """The trust store used when none is given (see the module doc)."""
    environ = os.environ if env is None else env
    if environ.get(STORE_ENV):
        return Path(environ[STORE_ENV])
    xdg = environ.get("XDG_CONFIG_HOME")
    base = Path(xdg) if xdg else Path.home() / ".config"
    return base / "deeperradar" / "trusted-keys"


def _refuse_writable(path: Path, info: os.stat_result) -> None:
    if info.st_mode & (stat.S_IWGRP | stat.S_IWOTH):
        raise ConfigError(
            f"trust store {path} is writable by group or others (mode "
            f"{stat.S_IMODE(info.st_mode):o}): refused (chmod go-w it)"
        )


def read_store(path: Path) -> tuple[dict[str, Ed25519PublicKey], frozenset[str]]:
    """(trusted keys by id, retired ids) of a trust store file or directory."""
    try:
        info = path.stat()
    except OSError as err:
        raise ConfigError(f"cannot read the trust store {path}: {err.strerror or err}") from err
    _refuse_writable(path, info)
    if not stat.S_ISDIR(info.st_mode):
        key = load_public_key(path)
        return {key_id(key): key}, frozenset()
    retired: set[str] = set()
    retired_path = path / RETIRED_FILE
    if retired_path.exists():
        _refuse_writable(retired_path, retired_path.stat())
        for line in retired_path.read_text(encoding="utf-8").splitlines():
            word = line.split("#", 1)[0].strip()
            if word:
                retired.add(word)
    keys: dict[str, Ed25519PublicKey] = {}
    for pub in sorted(path.glob("*.pub")):
        info = pub.stat()
        _refuse_writable(pub, info)
        if info.st_size > _PEM_CAP:
            raise ConfigError(f"trust store key {pub} is {info.st_size} bytes: not a key")
        key = public_key_from_pem(pub.read_bytes(), str(pub))
        keys[key_id(key)] = key
    return {k: v for k, v in keys.items() if k not in retired}, frozenset(retired)


def versions_path(env: Mapping[str, str] | None = None) -> Path:
    """The file of the highest bundle version accepted per key id (in the state directory)."""
    return secure_state_dir(env) / VERSIONS_FILE


def read_versions(path: Path) -> dict[str, int]:
    """The highest accepted version per key id; {} when nothing was accepted yet."""
    secure_state_file(path)
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        return {}
    except OSError as err:
        raise ConfigError(f"cannot read the bundle version record {path}: {err}") from err
    try:
        raw = parse_json(data[: 1 << 20], f"bundle version record {path}")
    except ExportError as err:
        raise ConfigError(f"{err}: refusing to guess (restore or remove it)") from err
    if not isinstance(raw, dict) or not all(
        isinstance(k, str) and isinstance(v, int) and not isinstance(v, bool)
        for k, v in raw.items()
    ):
        raise ConfigError(f"bundle version record {path} must map key ids to integers")
    return dict(raw)


def record_version(path: Path, kid: str, version: int) -> None:
    """Keep ``version`` as the highest accepted for ``kid`` (never lowers it)."""
    versions = read_versions(path)
    if versions.get(kid, 0) >= version:
        return
    versions[kid] = version
    try:
        write_atomic(path, json.dumps(versions, sort_keys=True) + "\n", fsync=True, mode=0o600)
    except OSError as err:
        raise ConfigError(f"cannot keep the accepted bundle version in {path}: {err}") from err


def load_policy(
    store: Path | None = None,
    trust_keys: tuple[Path, ...] = (),
    allow_unsigned: bool = False,
    radar_id: str | None = None,
    env: Mapping[str, str] | None = None,
) -> TrustPolicy:
    """The `TrustPolicy` of a run: the store given (it must exist), else the default one
    (absent is fine: no trusted keys), plus ``trust_keys``; the version record."""
    path = store if store is not None else default_store(env)
    keys: dict[str, Ed25519PublicKey] = {}
    retired: frozenset[str] = frozenset()
    if store is not None or path.exists():
        keys, retired = read_store(path)
        source = f"trust store {path}"
    else:
        source = f"no trust store (none at {path})"
    for pub in trust_keys:
        key = load_public_key(pub)
        keys[key_id(key)] = key
        source += f" + --trust-key {pub}"
    record = versions_path(env)
    return TrustPolicy(
        keys, retired, allow_unsigned, read_versions(record), radar_id, source, record
    )
