"""The installed distribution's version, for ``__version__`` and every command's ``--version``."""

from __future__ import annotations

from importlib import metadata

DISTRIBUTION = "deeperradar"


def package_version() -> str:
    """``deeperradar``'s version as installed (pyproject's ``version``), or ``0+unknown``."""
    try:
        return metadata.version(DISTRIBUTION)
    except metadata.PackageNotFoundError:  # run from a source tree that was never installed
        return "0+unknown"
