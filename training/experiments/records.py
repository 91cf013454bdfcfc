"""The JSON files of an experiment: written atomically, read back as None when absent."""

from __future__ import annotations

import json
from collections.abc import Mapping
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


def n_r_of(record: Mapping[str, Any]) -> Any:
    """The kept Rx count n_R of a run's record (``train_step.mimo_summary``, a metrics.jsonl
    line): ``"n_r"``, or ``"n_rx"`` as records written before the rename call it."""
    return record["n_r"] if "n_r" in record else record["n_rx"]
