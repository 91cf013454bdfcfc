"""Atomic file writes: a file by its real name is always whole, or not there at all.

Every writer of the project goes through ``atomic_path`` (any writer: ``torch.save``,
``np.savez``, a PNG encoder) or ``write_atomic`` (bytes or text). The data goes to a hidden
temporary sibling ``.NAME.part`` and is renamed onto ``NAME`` only when it is complete, so a
kill or a full disk leaves the previous file (or none), never half of one. ``OSError`` is
raised as it came; each caller names what it was writing in its own project error.
"""

from __future__ import annotations

import contextlib
import os
import secrets
import stat
from collections.abc import Iterator
from pathlib import Path

from .errors import ConfigError


def temporary_sibling(path: Path, unique: bool = False) -> Path:
    """The hidden name beside ``path`` that its data is written to first.

    ``unique``: a name of this writer's own, for files that several processes may write
    at once (the last complete one wins).
    """
    tag = f".{os.getpid()}-{secrets.token_hex(4)}" if unique else ""
    return path.with_name(f".{path.name}{tag}.part")


@contextlib.contextmanager
def atomic_path(path: str | Path, fsync: bool = False, unique: bool = False) -> Iterator[Path]:
    """A temporary path to write ``path``'s data to; renamed onto ``path`` when the block ends.

    When the block raises, the temporary file is removed and ``path`` is left as it was.
    ``fsync``: flush the data to the disk before the rename (files that must survive a
    power cut, e.g. checkpoints and the SecOC freshness value). ``unique``: see
    ``temporary_sibling``.
    """
    path = Path(path)
    tmp = temporary_sibling(path, unique)
    try:
        yield tmp
        if fsync:
            with open(tmp, "rb") as fh:
                os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            tmp.unlink(missing_ok=True)
        raise


def write_atomic(
    path: str | Path,
    data: bytes | str,
    fsync: bool = False,
    unique: bool = False,
    mode: int | None = None,
) -> Path:
    """Write ``data`` (text is UTF-8) to ``path`` atomically; returns the path.

    ``mode``: the file's permission bits (e.g. 0o600 for state only its owner may touch),
    set on the temporary file before it takes the real name.
    """
    path = Path(path)
    raw = data.encode() if isinstance(data, str) else data
    with atomic_path(path, fsync, unique) as tmp:
        with open(tmp, "wb") as fh:
            if mode is not None:
                os.fchmod(fh.fileno(), mode)
            fh.write(raw)
    return path


def read_private(path: Path, what: str) -> bytes:
    """The bytes of a secret file that only its owner may read (mode 600), else ConfigError.

    ``what`` names the file in the message ("the SecOC key file", "the signing key").
    """
    try:
        mode = path.stat().st_mode
        data = path.read_bytes()
    except OSError as err:
        raise ConfigError(f"cannot read {what} {path}: {err}") from err
    if mode & (stat.S_IRWXG | stat.S_IRWXO):
        raise ConfigError(
            f"{what} {path} is accessible by group or others "
            f"(mode {stat.S_IMODE(mode):o}); chmod 600 it"
        )
    return data
