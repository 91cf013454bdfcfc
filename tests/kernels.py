"""The kernel families the numeric libraries run on this machine (named in every test report)."""

from __future__ import annotations

import os

ORT_UNOPTIMISED_ENV = "DEEPERRADAR_TEST_ORT_UNOPTIMISED"


def kernel_families() -> list[str]:
    """What the numeric libraries run here: one line each."""
    import numpy as np
    import onnxruntime as ort
    from threadpoolctl import threadpool_info

    np.dot(np.ones((4, 4)), np.ones((4, 4)))  # load the BLAS so threadpoolctl sees it
    found = [f for f, on in np._core._multiarray_umath.__cpu_features__.items() if on]
    simd = [g for g in ("X86_V2", "X86_V3", "X86_V4") if g in found]
    blas = sorted(
        {
            f"{i['internal_api']} {i.get('architecture')}"
            for i in threadpool_info()
            if i.get("user_api") == "blas"
        }
    )
    lines = [
        f"numpy SIMD groups on: {' '.join(simd) or 'baseline only'}"
        f" (NPY_DISABLE_CPU_FEATURES={os.environ.get('NPY_DISABLE_CPU_FEATURES', '')!r})",
        f"BLAS: {', '.join(blas)}",
    ]
    try:
        import torch

        lines.append(f"torch CPU capability: {torch.backends.cpu.get_cpu_capability()}")
    except ImportError:
        lines.append("torch: not installed")
    opt = "unoptimised" if os.environ.get(ORT_UNOPTIMISED_ENV) == "1" else "default optimisation"
    lines.append(f"onnxruntime {ort.__version__}: MLAS kernels by cpuid, {opt}")
    return lines
