"""Which kernel family the numeric tests ran on, and that CI's forced-down pass really is one.

CI runs the ``numeric`` tests twice: as the machine is, then with the instruction set forced
down (``DEEPERRADAR_FORCED_ISA=1``, see .ci/run). In the forced pass the libraries that allow it
must report the lower family, or the second pass would test the same kernels twice.
"""

from __future__ import annotations

import os

import numpy as np
import pytest
import torch
from kernels import kernel_families
from threadpoolctl import threadpool_info

pytestmark = pytest.mark.numeric
FORCED = os.environ.get("DEEPERRADAR_FORCED_ISA") == "1"


def test_the_kernel_families_are_named() -> None:
    lines = kernel_families()
    assert any(line.startswith("numpy SIMD") for line in lines)
    assert any(line.startswith("BLAS:") for line in lines)


@pytest.mark.skipif(not FORCED, reason="only in CI's forced-down pass (DEEPERRADAR_FORCED_ISA=1)")
def test_the_forced_pass_runs_the_lower_family() -> None:
    features = np._core._multiarray_umath.__cpu_features__
    # the dispatch groups (X86_V3: AVX2 + FMA, X86_V4: AVX-512) report what numpy may run
    assert not features["X86_V3"] and not features["X86_V4"], "numpy still dispatches AVX2/AVX-512"
    np.dot(np.ones((4, 4)), np.ones((4, 4)))
    cores = {i.get("architecture") for i in threadpool_info() if i.get("user_api") == "blas"}
    assert cores == {"Sandybridge"}, f"OpenBLAS core type {cores}, expected Sandybridge (no FMA)"
    assert torch.backends.cpu.get_cpu_capability() == "DEFAULT"
