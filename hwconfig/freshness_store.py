"""Where the SecOC freshness state lives by default, on both ends of the link.

Freshness must never roll back (`hwconfig.secoc`): the radar keeps the last value it
accepted, the host the last value it used, each per key and non-volatile. A real radar
keeps its value in NVM; the emulated radar and the host keep theirs in small files under
one state directory, named by the key's fingerprint (never the key):

    $DEEPERRADAR_STATE_DIR, else $XDG_STATE_HOME/deeperradar, else ~/.local/state/deeperradar
        radar-freshness-<fingerprint>   the emulated radar's last accepted value
        host-freshness-<fingerprint>    the host's last used value

The directory is created with mode 700 on first use; one that group or others may write is
repaired to 700 (and its files to 600) with a warning, one of another user refused. A key
that lives only in one process (``deeperradar-run --emulate`` without a key file) needs no
state: no other process can ever replay under it.
"""

from __future__ import annotations

import logging
import os
import stat
from collections.abc import Mapping
from pathlib import Path

from .errors import ConfigError
from .secoc import FreshnessStore, SecOcKey

log = logging.getLogger(__name__)

STATE_ENV = "DEEPERRADAR_STATE_DIR"


def state_dir(env: Mapping[str, str] | None = None) -> Path:
    """The directory that holds the freshness state (see the module doc)."""
    environ = os.environ if env is None else env
    if environ.get(STATE_ENV):
        return Path(environ[STATE_ENV])
    xdg = environ.get("XDG_STATE_HOME")
    base = Path(xdg) if xdg else Path.home() / ".local" / "state"
    return base / "deeperradar"


def secure_state_dir(env: Mapping[str, str] | None = None) -> Path:
    """The state directory, created 700 or repaired to 700 (ConfigError when it cannot be).

    A directory that group or others may write lets them delete or roll back freshness and
    bundle-version records; one of this user's own is repaired (chmod 700, a warning), one
    owned by another user or that is not a directory is refused.
    """
    directory = state_dir(env)
    try:
        directory.mkdir(mode=0o700, parents=True, exist_ok=True)
        info = directory.lstat()
    except OSError as err:
        raise ConfigError(
            f"cannot create the state directory {directory}: {err} "
            f"(set ${STATE_ENV} to a writable directory)"
        ) from err
    if not stat.S_ISDIR(info.st_mode):
        raise ConfigError(f"state directory {directory} is not a directory (a symlink?): refused")
    if info.st_uid != os.getuid():
        raise ConfigError(
            f"state directory {directory} belongs to uid {info.st_uid}, not to this user "
            f"({os.getuid()}): refused (set ${STATE_ENV})"
        )
    if info.st_mode & (stat.S_IWGRP | stat.S_IWOTH):
        repair(directory, 0o700, info.st_mode)
    return directory


def secure_state_file(path: Path) -> None:
    """Repair a state file that group or others may write (chmod 600, a warning); refuse a
    symlink or another user's file. A missing file is fine (not created yet)."""
    try:
        info = path.lstat()
    except FileNotFoundError:
        return
    except OSError as err:
        raise ConfigError(f"cannot look at the state file {path}: {err}") from err
    if not stat.S_ISREG(info.st_mode) or info.st_uid != os.getuid():
        raise ConfigError(
            f"state file {path} is not a regular file of this user (a symlink, or uid "
            f"{info.st_uid}): refused"
        )
    if info.st_mode & (stat.S_IWGRP | stat.S_IWOTH | stat.S_IRWXO):
        repair(path, 0o600, info.st_mode)


def repair(path: Path, mode: int, was: int) -> None:
    try:
        path.chmod(mode)
    except OSError as err:
        raise ConfigError(
            f"{path} is writable by group or others (mode {stat.S_IMODE(was):o}) and cannot be "
            f"repaired: {err}"
        ) from err
    log.warning(
        "state %s was mode %o (group/others could write it): repaired to %o",
        path, stat.S_IMODE(was), mode,
    )  # fmt: skip


def _store(kind: str, key: SecOcKey, env: Mapping[str, str] | None) -> FreshnessStore:
    path = secure_state_dir(env) / f"{kind}-freshness-{key.fingerprint}"
    secure_state_file(path)
    return FreshnessStore(path)


def radar_store(key: SecOcKey, env: Mapping[str, str] | None = None) -> FreshnessStore:
    """The emulated radar's default non-volatile freshness for ``key``."""
    return _store("radar", key, env)


def host_store(key: SecOcKey, env: Mapping[str, str] | None = None) -> FreshnessStore:
    """The host's own freshness for ``key``: it never reuses a value, whatever the radar says."""
    return _store("host", key, env)
