"""Where the SecOC freshness state lives by default, on both ends of the link.

Freshness must never roll back (`hwconfig.secoc`): the radar keeps the last value it
accepted, the host the last value it used, each per key and non-volatile. A real radar
keeps its value in NVM; the emulated radar and the host keep theirs in small files under
one state directory, named by the key's fingerprint (never the key):

    $DEEPERRADAR_STATE_DIR, else $XDG_STATE_HOME/deeperradar, else ~/.local/state/deeperradar
        radar-freshness-<fingerprint>   the emulated radar's last accepted value
        host-freshness-<fingerprint>    the host's last used value

The directory is created with mode 700 on first use. A key that lives only in one process
(``deeperradar-run --emulate`` without a key file) needs no state: no other process can
ever replay under it.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path

from .errors import ConfigError
from .secoc import FreshnessStore, SecOcKey

STATE_ENV = "DEEPERRADAR_STATE_DIR"


def state_dir(env: Mapping[str, str] | None = None) -> Path:
    """The directory that holds the freshness state (see the module doc)."""
    environ = os.environ if env is None else env
    if environ.get(STATE_ENV):
        return Path(environ[STATE_ENV])
    xdg = environ.get("XDG_STATE_HOME")
    base = Path(xdg) if xdg else Path.home() / ".local" / "state"
    return base / "deeperradar"


def _store(kind: str, key: SecOcKey, env: Mapping[str, str] | None) -> FreshnessStore:
    directory = state_dir(env)
    try:
        directory.mkdir(mode=0o700, parents=True, exist_ok=True)
    except OSError as err:
        raise ConfigError(
            f"cannot create the freshness state directory {directory}: {err} "
            f"(set ${STATE_ENV} to a writable directory)"
        ) from err
    return FreshnessStore(directory / f"{kind}-freshness-{key.fingerprint}")


def radar_store(key: SecOcKey, env: Mapping[str, str] | None = None) -> FreshnessStore:
    """The emulated radar's default non-volatile freshness for ``key``."""
    return _store("radar", key, env)


def host_store(key: SecOcKey, env: Mapping[str, str] | None = None) -> FreshnessStore:
    """The host's own freshness for ``key``: it never reuses a value, whatever the radar says."""
    return _store("host", key, env)
