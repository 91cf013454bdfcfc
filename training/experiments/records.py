"""The JSON files of an experiment: written atomically, read back as None when absent."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from deeperradar.hwconfig.files import write_atomic


def write_json(path: Path, obj: Any) -> None:
    """Write JSON atomically (``hwconfig.files.write_atomic``); several processes may race."""
    path.parent.mkdir(parents=True, exist_ok=True)
    write_atomic(path, json.dumps(obj, indent=1), unique=True)


def read_json(path: Path) -> Any:
    """The JSON held by ``path``, or None when there is no such file yet."""
    return json.loads(path.read_text()) if path.exists() else None
