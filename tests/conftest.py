"""Shared test set-up: the real RADIal label file of the checkout.

The tests that use the real RADIal label layouts find ``radial_bbox_labels.csv`` in the
checkout's sibling ``shared/data/`` (``<repo>/../shared/data``) whatever the install mode:
this file lives in the checkout, so it points ``$DEEPERRADAR_RADIAL_LABELS`` there when the
variable is unset. The ``radial_labels`` fixture fails, never skips, when the file is
missing in CI (``$CI`` or ``$DEEPERRADAR_REQUIRE_RADIAL_LABELS`` set) or in a checkout that
has a ``../shared`` folder; it skips only elsewhere (e.g. a bare source tarball).

The run's header names the kernel families that numeric tests exercise (numpy's SIMD level,
OpenBLAS's core type, torch's CPU capability, ONNX Runtime's graph optimisation), so a report says
which path ran; with ``DEEPERRADAR_TEST_ORT_UNOPTIMISED=1`` (CI's forced-down pass) every ONNX
Runtime session of the test process runs unoptimised, i.e. without fused kernels.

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
    if os.environ.get(ORT_UNOPTIMISED_ENV) == "1":
        _unoptimised_ort()


ORT_UNOPTIMISED_ENV = "DEEPERRADAR_TEST_ORT_UNOPTIMISED"


def _unoptimised_ort() -> None:
    """Make every ``onnxruntime.InferenceSession`` of this process run without graph fusions."""
    import onnxruntime as ort

    base = ort.InferenceSession
    if getattr(base, "_deeperradar_unoptimised", False):
        return

    class Unoptimised(base):  # type: ignore[misc, valid-type]
        _deeperradar_unoptimised = True

        def __init__(self, path_or_bytes, sess_options=None, *args, **kwargs):  # type: ignore[no-untyped-def]
            opts = sess_options if sess_options is not None else ort.SessionOptions()
            opts.graph_optimization_level = ort.GraphOptimizationLevel.ORT_DISABLE_ALL
            super().__init__(path_or_bytes, opts, *args, **kwargs)

    ort.InferenceSession = Unoptimised


def pytest_report_header(config: pytest.Config) -> list[str]:
    from kernels import kernel_families

    return ["kernels: " + line for line in kernel_families()]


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
