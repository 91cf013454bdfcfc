"""What every experiment records beside its numbers: where they came from and how sure they are.

``provenance()`` names the code (git commit, dirty flag), the libraries, the CPU and the
thread settings, because the same run differs by a few tenths of a dB from one machine to
another while staying bit-identical on one. ``paired_differences(a, b)`` compares two
methods run on the same seeds and data seed by seed (``a[i] - b[i]``), so a claim such as
"learned >= heuristic" comes with its spread, a 95 % t-interval and a win/tie/loss count.
"""

from __future__ import annotations

import math
import os
import platform
import subprocess
import sys
from collections.abc import Sequence
from importlib import metadata
from pathlib import Path
from typing import Any

import numpy as np

from deeperradar.hwconfig.errors import ConfigError

_LIBRARIES = ("torch", "numpy", "scipy", "onnxruntime", "onnx", "python-can", "cantools")
_KERNEL_FLAGS = ("avx", "amx", "fma", "f16c", "sse4", "vnni")
_THREAD_ENV = ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS")
_MAX_DIRTY_LISTED = 50


def _git(args: list[str], cwd: Path) -> str | None:
    try:
        done = subprocess.run(
            ["git", *args], cwd=cwd, capture_output=True, text=True, timeout=10, check=True
        )
    except (OSError, subprocess.SubprocessError):
        return None
    return done.stdout


def git_state(path: Path | None = None) -> dict[str, Any]:
    """Commit of the checkout holding ``path`` and its modified files.

    Without ``path``: the checkout holding this file (an editable install), else the one
    holding the working directory (a non-editable install run from its checkout, as CI does;
    ``git_dir`` says which was read). Outside any git checkout every field is None.
    """
    candidates = [path] if path is not None else [Path(__file__), Path.cwd()]
    for candidate in candidates:
        cwd = candidate.resolve()
        cwd = cwd if cwd.is_dir() else cwd.parent
        commit = _git(["rev-parse", "HEAD"], cwd)
        if commit is None:
            continue
        status = _git(["status", "--porcelain", "--untracked-files=no"], cwd) or ""
        dirty = [line[3:] for line in status.splitlines() if line.strip()]
        top = Path((_git(["rev-parse", "--show-toplevel"], cwd) or str(cwd)).strip())
        return {
            "commit": commit.strip(),
            "dirty": bool(dirty),
            "dirty_files": dirty[:_MAX_DIRTY_LISTED],  # tracked files that differ from the commit
            "git_dir": _relative_to(cwd, top),  # inside the checkout: no machine path
        }
    return {"commit": None, "dirty": None, "dirty_files": None, "git_dir": None}


def _relative_to(path: Path, top: Path) -> str:
    try:
        return str(path.resolve().relative_to(top.resolve()))
    except ValueError:
        return path.name


def portable_provenance(prov: dict[str, Any] | None) -> dict[str, Any] | None:
    """A provenance record without a machine path: an absolute ``git_dir`` (runs recorded
    before provenance made it relative) becomes its last component, as ``_relative_to`` falls
    back to."""
    if prov is None or not str(prov.get("git_dir", "")).startswith("/"):
        return prov
    return {**prov, "git_dir": Path(prov["git_dir"]).name}


def cpu_flags() -> list[str]:
    """The CPU's vector-kernel features (AVX*, AMX, FMA, F16C, SSE4, VNNI) from /proc/cpuinfo.

    They pick the kernels numpy, oneDNN and ONNX Runtime run, so results and timings differ
    with them; empty where the system does not say."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.lower().startswith(("flags", "features")):
                flags = line.split(":", 1)[1].split()
                return sorted(f for f in flags if f.startswith(_KERNEL_FLAGS))
    except OSError:
        pass
    return []


def load_average() -> list[float] | None:
    """The 1, 5 and 15 minute load averages (None where the system has none)."""
    try:
        return [round(v, 2) for v in os.getloadavg()]
    except OSError:
        return None


def cpu_model() -> str:
    """The CPU's model name (from /proc/cpuinfo on Linux, else what ``platform`` knows)."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.lower().startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine() or "unknown"


def _version(name: str) -> str | None:
    try:
        return metadata.version(name)
    except metadata.PackageNotFoundError:
        return None


def _torch_threads() -> int | None:
    torch = sys.modules.get("torch")  # only when the experiment already runs torch
    if torch is None:
        return None
    return int(torch.get_num_threads())


def provenance(path: Path | None = None) -> dict[str, Any]:
    """Code, library versions, CPU (model, vector features, load) and thread settings of this
    process, as a JSON-able dict with no machine path in it.

    ``torch_threads`` is None unless torch is already imported (this never imports it).
    """
    return {
        **git_state(path),
        "python": platform.python_version(),
        "platform": platform.platform(),
        "versions": {name: _version(name) for name in _LIBRARIES},
        "cpu_model": cpu_model(),
        "cpu_flags": cpu_flags(),
        "logical_cores": os.cpu_count(),
        "load_average": load_average(),
        "torch_threads": _torch_threads(),
        "thread_env": {name: os.environ.get(name) for name in _THREAD_ENV},
    }


def summarise(values: Sequence[float]) -> dict[str, float | int]:
    """Mean, sample standard deviation (ddof = 1; 0 for one value) and count.

    Identical values have spread 0 even when infinite (PSNR of an input equal to its target).
    """
    a = np.asarray(values, dtype=np.float64)  # (n,)
    if a.ndim != 1 or a.size == 0:
        raise ConfigError(f"summarise needs a non-empty 1-D list of numbers, got shape {a.shape}")
    if np.isnan(a).any():
        raise ConfigError(f"summarise got NaN among {a.size} values")
    if (a == a[0]).all():
        return {"mean": float(a[0]), "std": 0.0, "n": int(a.size)}
    std = float(a.std(ddof=1)) if a.size > 1 else 0.0
    return {"mean": float(a.mean()), "std": std, "n": int(a.size)}


def t_quantile_975(dof: int) -> float:
    """The 97.5 % quantile of Student's t with ``dof`` degrees of freedom."""
    from scipy.stats import t

    return float(t.ppf(0.975, dof))


def paired_differences(
    a: Sequence[float], b: Sequence[float], tie_tol: float = 0.0
) -> dict[str, Any]:
    """Per-pair differences ``a[i] - b[i]`` (e.g. learned - heuristic on seed i) and their spread.

    Returns ``diffs``, ``mean``, ``std`` (ddof = 1), ``n``, the 95 % t-interval of the mean
    ``ci95 = [lo, hi]`` (None for n = 1), ``wins``/``ties``/``losses`` (a difference within
    ``tie_tol`` of 0 is a tie) and ``verdict``: "a > b" or "a < b" when the interval excludes
    0, else "not resolved".
    """
    x = np.asarray(a, dtype=np.float64)  # (n,)
    y = np.asarray(b, dtype=np.float64)  # (n,)
    if x.ndim != 1 or x.shape != y.shape or x.size == 0:
        raise ConfigError(
            f"paired_differences needs two non-empty 1-D lists of one length, "
            f"got shapes {x.shape} and {y.shape}"
        )
    if not (np.isfinite(x).all() and np.isfinite(y).all()):
        raise ConfigError("paired_differences needs finite values (got inf or NaN)")
    if tie_tol < 0:
        raise ConfigError(f"tie_tol must be >= 0, got {tie_tol}")
    d = x - y  # (n,)
    n = int(d.size)
    mean = float(d.mean())
    std = float(d.std(ddof=1)) if n > 1 else 0.0
    ci: list[float] | None = None
    verdict = "not resolved"
    if n > 1:
        half = t_quantile_975(n - 1) * std / math.sqrt(n)
        ci = [mean - half, mean + half]
        if ci[0] > 0:
            verdict = "a > b"
        elif ci[1] < 0:
            verdict = "a < b"
    return {
        "diffs": [float(v) for v in d],
        "mean": mean,
        "std": std,
        "n": n,
        "ci95": ci,
        "wins": int((d > tie_tol).sum()),
        "ties": int((np.abs(d) <= tie_tol).sum()),
        "losses": int((d < -tie_tol).sum()),
        "verdict": verdict,
    }
