"""Today's code beside the new: load a module tree of an older commit (``git show``) as a package.

``bench/dsp.py`` times the numpy chain of ``BASELINE_COMMIT`` (the chain before the layout
change of issue 16) next to the current one in the same process and run, so their ratio holds
on a shared, loaded machine. The old files are read from git, written to a temporary folder
and imported under another package name; nothing in the working tree changes.
"""

from __future__ import annotations

import importlib
import subprocess
import sys
import tempfile
from pathlib import Path
from types import ModuleType

BASELINE_COMMIT = "300d7b6"  # runtime/dsp before the (Doppler, range, Rx) layout
_ROOT = Path(__file__).resolve().parents[1]


def load_old_package(path: str, name: str, commit: str = BASELINE_COMMIT) -> ModuleType:
    """Import the folder ``path`` (e.g. ``runtime/dsp``) of ``commit`` as top-level ``name``."""
    listing = subprocess.run(
        ["git", "ls-tree", "--name-only", f"{commit}:{path}"],
        cwd=_ROOT,
        capture_output=True,
        text=True,
        check=True,
    ).stdout.split()
    target = Path(tempfile.mkdtemp(prefix="baseline-")) / name
    target.mkdir()
    for file in listing:
        if file.endswith(".py"):
            text = subprocess.run(
                ["git", "show", f"{commit}:{path}/{file}"],
                cwd=_ROOT,
                capture_output=True,
                text=True,
                check=True,
            ).stdout
            (target / file).write_text(text)
    sys.path.insert(0, str(target.parent))
    try:
        return importlib.import_module(name)
    finally:
        sys.path.remove(str(target.parent))
