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
from collections.abc import Iterator
from pathlib import Path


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
    path: str | Path, data: bytes | str, fsync: bool = False, unique: bool = False
) -> Path:
    """Write ``data`` (text is UTF-8) to ``path`` atomically; returns the path."""
    path = Path(path)
    raw = data.encode() if isinstance(data, str) else data
    with atomic_path(path, fsync, unique) as tmp:
        with open(tmp, "wb") as fh:
            fh.write(raw)
    return path
