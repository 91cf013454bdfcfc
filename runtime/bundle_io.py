"""Reading an export bundle once: each file a regular file, read whole under a size cap.

The bundle's checks are only worth the bytes they were made on, so every file is read
exactly once, from a directory opened once (`BundleDir`), and those bytes are what is
hashed, verified, parsed and handed to ONNX Runtime. An attacker who re-points the export
directory or swaps a file after the check changes nothing the runtime still reads.

A file is opened relative to the directory's descriptor with ``O_NOFOLLOW`` (a symlink,
e.g. to ``/dev/zero``, is refused) and ``O_NONBLOCK`` (a FIFO cannot hang the start-up),
then ``fstat``-checked to be a regular file no larger than its cap. JSON is parsed with a
nesting limit (`parse_json`), so a 200,000-deep document is a one-line refusal, not a
``RecursionError``.
"""

from __future__ import annotations

import errno
import json
import os
import stat
from pathlib import Path
from types import TracebackType
from typing import Any

from deeperradar.hwconfig.errors import ExportError

JSON_CAP = 4 << 20  # manifest, channels, signature: small documents
MODEL_CAP = 1 << 30  # model.onnx: ONNX Runtime takes it from memory, a GiB is plenty
MAX_JSON_DEPTH = 64  # the manifest nests 4 deep; anything past this is not ours
_OPEN_FLAGS = os.O_RDONLY | os.O_NOFOLLOW | os.O_NONBLOCK | os.O_CLOEXEC


class BundleDir:
    """An export directory opened once; `read` takes each file's bytes relative to it."""

    def __init__(self, directory: str | Path) -> None:
        self.path = Path(directory)
        try:
            self._fd: int | None = os.open(self.path, os.O_RDONLY | os.O_DIRECTORY | os.O_CLOEXEC)
        except OSError as err:
            raise ExportError(
                f"export directory {self.path} does not exist or is not a directory: "
                f"{err.strerror or err}"
            ) from err

    def __enter__(self) -> BundleDir:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    def close(self) -> None:
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None

    def exists(self, name: str) -> bool:
        """Whether ``name`` is there at all (any kind of entry, a dangling symlink too)."""
        _check_name(name)
        try:
            os.stat(name, dir_fd=self._dir_fd(), follow_symlinks=False)
        except FileNotFoundError:
            return False
        except OSError as err:
            raise ExportError(f"cannot look at the export's {name}: {err}") from err
        return True

    def read(self, name: str, cap: int) -> bytes:
        """The whole of the regular file ``name`` (ExportError: missing, not regular, too big)."""
        _check_name(name)
        where = self.path / name
        try:
            fd = os.open(name, _OPEN_FLAGS, dir_fd=self._dir_fd())
        except OSError as err:
            what = "a symbolic link" if err.errno == errno.ELOOP else err.strerror or str(err)
            raise ExportError(f"cannot read the export's {name} ({where}): {what}") from err
        try:
            info = os.fstat(fd)
            if not stat.S_ISREG(info.st_mode):
                raise ExportError(
                    f"the export's {name} ({where}) is not a regular file "
                    f"({_kind(info.st_mode)}): refused"
                )
            if info.st_size > cap:
                raise ExportError(
                    f"the export's {name} ({where}) is {info.st_size} bytes, over the "
                    f"{cap}-byte limit for it: refused"
                )
            os.set_blocking(fd, True)
            chunks, total = [], 0
            while chunk := os.read(fd, min(1 << 20, cap + 1 - total)):
                chunks.append(chunk)
                total += len(chunk)
                if total > cap:  # grew while being read
                    raise ExportError(f"the export's {name} ({where}) grew past {cap} bytes")
            return b"".join(chunks)
        except OSError as err:
            raise ExportError(f"cannot read the export's {name} ({where}): {err}") from err
        finally:
            os.close(fd)

    def _dir_fd(self) -> int:
        if self._fd is None:
            raise ExportError(f"export directory {self.path} was closed")
        return self._fd


def parse_json(data: bytes, what: str) -> Any:
    """``data`` as JSON (ExportError when it is not, or nests deeper than MAX_JSON_DEPTH)."""
    depth = nesting_depth(data)
    if depth > MAX_JSON_DEPTH:
        raise ExportError(f"{what} nests {depth} deep (limit {MAX_JSON_DEPTH}): refused")
    try:
        return json.loads(data, parse_constant=_refuse_constant)
    except (ValueError, RecursionError) as err:
        raise ExportError(f"{what} is not valid JSON: {err}") from err


def nesting_depth(data: bytes) -> int:
    """The deepest ``[``/``{`` nesting of a JSON text, brackets inside strings not counted."""
    depth = deepest = 0
    in_string = escaped = False
    for byte in data:
        if in_string:
            if escaped:
                escaped = False
            elif byte == 0x5C:  # backslash
                escaped = True
            elif byte == 0x22:  # quote
                in_string = False
        elif byte == 0x22:
            in_string = True
        elif byte in (0x5B, 0x7B):
            depth += 1
            deepest = max(deepest, depth)
        elif byte in (0x5D, 0x7D):
            depth -= 1
    return deepest


def _refuse_constant(name: str) -> float:
    raise ValueError(f"{name} is not JSON")


def _check_name(name: str) -> None:
    if not name or "/" in name or name in (".", "..") or "\0" in name:
        raise ExportError(f"bundle file name {name!r} is not a plain file name in the export")


def _kind(mode: int) -> str:
    for test, name in (
        (stat.S_ISDIR, "a directory"),
        (stat.S_ISFIFO, "a FIFO"),
        (stat.S_ISCHR, "a character device"),
        (stat.S_ISBLK, "a block device"),
        (stat.S_ISSOCK, "a socket"),
    ):
        if test(mode):
            return name
    return f"mode {mode:o}"
