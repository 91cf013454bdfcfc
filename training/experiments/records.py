"""The JSON files of an experiment: written atomically, read back as None when absent."""

from __future__ import annotations

import json
import re
from pathlib import Path
from typing import Any

from deeperradar.hwconfig.files import write_atomic


def write_json(path: Path, obj: Any) -> None:
    """Write JSON atomically (``hwconfig.files.write_atomic``); several processes may race."""
    path.parent.mkdir(parents=True, exist_ok=True)
    write_atomic(path, json.dumps(obj, indent=1), unique=True)


def read_json(path: Path) -> Any:
    """The JSON held by ``path`` under today's names (`renamed`), or None when there is no
    such file yet."""
    return renamed(json.loads(path.read_text())) if path.exists() else None


def renamed(obj: Any) -> Any:
    """A record as written before the kept count n_R was renamed, under today's names.

    Records up to then called n_R ``n_rx`` (``n_rx_star``, ``n_rx_deploy``, ...), the name the
    profile keeps for the array's receiver count; every such key, at any depth, reads as
    ``n_r`` (``n_r_star``, ...). A record of today is returned as it is.
    """
    if isinstance(obj, dict):
        return {_OLD_N_R.sub("n_r", k) if isinstance(k, str) else k: renamed(v)
                for k, v in obj.items()}  # fmt: skip
    if isinstance(obj, list):
        return [renamed(v) for v in obj]
    return obj


_OLD_N_R = re.compile(r"^n_rx(?=_|$)")
