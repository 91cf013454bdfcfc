"""Shared test set-up: the real RADIal label file of the checkout.

The tests that use the real RADIal label layouts find ``radial_bbox_labels.csv`` in the
checkout's sibling ``shared/data/`` (``<repo>/../shared/data``) whatever the install mode:
this file lives in the checkout, so it points ``$DEEPERRADAR_RADIAL_LABELS`` there when the
variable is unset. The ``radial_labels`` fixture fails, never skips, when the file is
missing in CI (``$CI`` or ``$DEEPERRADAR_REQUIRE_RADIAL_LABELS`` set) or in a checkout that
has a ``../shared`` folder; it skips only elsewhere (e.g. a bare source tarball).

The SecOC freshness state (``hwconfig.freshness_store``) of every process a test starts
goes to a throw-away directory, never the user's ``~/.local/state``, and no test trusts the
user's signing keys (``$DEEPERRADAR_TRUST_STORE`` points at a store that does not exist).
"""

from __future__ import annotations

import os
import shutil
import tempfile
from pathlib import Path

import pytest

from deeperradar.training.data.scenes import (
    RADIAL_LABELS_ENV,
    RADIAL_LABELS_FILE,
    find_radial_labels,
)

REPO = Path(__file__).resolve().parents[1]
SHARED = REPO.parent / "shared"
CHECKOUT_LABELS = SHARED / "data" / RADIAL_LABELS_FILE
REQUIRE_ENV = "DEEPERRADAR_REQUIRE_RADIAL_LABELS"


_OWN_STATE_DIR: list[str] = []  # the freshness state dir this session made (removed at its end)


def pytest_configure(config: pytest.Config) -> None:
    # Freshness state files never land in the user's ~/.local/state from a test run.
    if not os.environ.get("DEEPERRADAR_STATE_DIR"):
        state = tempfile.mkdtemp(prefix="deeperradar-state-")
        os.environ["DEEPERRADAR_STATE_DIR"] = state
        _OWN_STATE_DIR.append(state)
    # Nor is the user's trust store (~/.config/deeperradar/trusted-keys) what a test trusts.
    if not os.environ.get("DEEPERRADAR_TRUST_STORE"):
        os.environ["DEEPERRADAR_TRUST_STORE"] = os.path.join(
            os.environ["DEEPERRADAR_STATE_DIR"], "no-trust-store"
        )
    if not os.environ.get(RADIAL_LABELS_ENV) and CHECKOUT_LABELS.is_file():
        os.environ[RADIAL_LABELS_ENV] = str(CHECKOUT_LABELS)


def pytest_unconfigure(config: pytest.Config) -> None:
    for state in _OWN_STATE_DIR:
        shutil.rmtree(state, ignore_errors=True)


def labels_required() -> bool:
    """Whether a missing label file is a failure here (CI, or a checkout beside shared/)."""
    return bool(os.environ.get("CI") or os.environ.get(REQUIRE_ENV)) or SHARED.is_dir()


@pytest.fixture(scope="session")
def radial_labels() -> Path:
    """Path of the real RADIal label CSV (EchoFusion's radial_bbox_labels.csv)."""
    path = find_radial_labels()
    if path is not None:
        return path
    message = (
        f"real RADIal labels absent: expected {CHECKOUT_LABELS} "
        f"(or ${RADIAL_LABELS_ENV} pointing at {RADIAL_LABELS_FILE})"
    )
    if labels_required():
        pytest.fail(message)
    pytest.skip(message)
