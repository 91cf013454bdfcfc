"""The one writer of a bench's results: ``NAME.json`` and ``NAME.md``, whole or not at all.

Every bench builds one JSON object whose first field is ``provenance`` (``provenance()``
here: the commit, the library versions, the CPU model and vector features, the threads the
bench ran with, and the load average when it started; the writer adds the load when it
ended) and hands it, with its markdown, to ``write_results``. Both files are written
atomically (``hwconfig.files.write_atomic``), as JSON with one-space indent and a final
newline. A path of this machine never goes into a committed result: paths inside the
checkout are written relative to it, and any other absolute path (a temporary folder, a
home directory) is refused with the place it came from, so the bench records it relative
to its own work folder or by name instead.
"""

from __future__ import annotations

import json
import re
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from deeperradar.hwconfig.errors import ConfigError
from deeperradar.hwconfig.files import write_atomic
from deeperradar.training.provenance import load_average as load_average
from deeperradar.training.provenance import provenance as _common

REPO = Path(__file__).resolve().parents[1]
RESULTS = REPO / "bench" / "results"
# An absolute path of a machine: a top-level folder that holds checkouts, homes or temp files.
MACHINE_PATH = re.compile(
    r"(?<![\w.~-])/(?:work|tmp|home|root|opt|var|usr|mnt|srv|data|private|Users|scratch)"
    r"(?:/[^\s\"'`),;]*)?"
)


def provenance(threads: Any = None, root: Path = REPO) -> dict[str, Any]:
    """What ran and on what: the shared record (``training.provenance``) and the threads.

    ``threads``: what the bench fixed (an int, a dict of per-library counts, or a sentence
    where it leaves the libraries' defaults)."""
    return {**_common(root), "threads": threads, "load_average_start": load_average()}


def portable(value: Any, where: str = "") -> Any:
    """``value`` with every path inside the checkout made relative; ConfigError on any other
    absolute machine path (``where`` names its place in the document)."""
    if isinstance(value, Mapping):
        return {k: portable(v, f"{where}.{k}") for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [portable(v, f"{where}[{i}]") for i, v in enumerate(value)]
    if isinstance(value, Path):
        value = str(value)
    if isinstance(value, str):
        value = value.replace(f"{REPO}/", "").replace(str(REPO), ".")
        found = MACHINE_PATH.search(value)
        if found:
            raise ConfigError(
                f"result field {where or '(top)'} holds the machine path {found.group(0)!r}: "
                "record it relative to the bench's work folder or by name"
            )
    return value


def write_results(
    name: str, doc: Mapping[str, Any], markdown: str | None = None, out: Path = RESULTS
) -> Path:
    """Write ``out/NAME.json`` (and ``out/NAME.md`` when given) atomically; the JSON path.

    ``doc`` must carry ``provenance`` (from ``provenance()``); it is written first, with
    ``load_average_end`` added."""
    if "provenance" not in doc:
        raise ConfigError(f"{name}: a result needs its provenance (bench/record.provenance())")
    prov = {**doc["provenance"], "load_average_end": load_average()}
    body = portable({"provenance": prov, **{k: v for k, v in doc.items() if k != "provenance"}})
    text = json.dumps(body, indent=1, default=str) + "\n"
    md = None if markdown is None else portable(markdown, "markdown")
    out.mkdir(parents=True, exist_ok=True)
    path = write_atomic(out / f"{name}.json", text)
    if md is not None:
        write_atomic(out / f"{name}.md", md if md.endswith("\n") else md + "\n")
    return path


def write_markdown(name: str, markdown: str, out: Path = RESULTS) -> Path:
    """Rewrite ``out/NAME.md`` alone (a table re-rendered from its JSON), atomically."""
    md = portable(markdown, "markdown")
    return write_atomic(out / f"{name}.md", md if md.endswith("\n") else md + "\n")
