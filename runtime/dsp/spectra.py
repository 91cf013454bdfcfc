"""FFT windows and the in-place FFTs of the numpy chain, with an explicit backend and thread count.

The chain keeps one cube layout from the ADC to the beamformer, ``(n_chirp, n_sample, n_r)``
= (Doppler, range, Rx) once transformed (docs/frontend.md), so both FFTs run in place along an
axis that is not the last: scipy's pocketfft does that at the speed of a contiguous transform
(bench/profile_frontend.py) and saves the two whole-cube transposes a last-axis FFT would need.

Backend: ``scipy.fft`` (a runtime dependency; numpy's own FFT has no in-place form and is
several times slower on complex64), with ``workers`` threads, 1 unless ``set_fft_workers``
says otherwise -- the runtime's ``--fft-threads``.

Scale: the FFT windows are divided by their sum (coherent gain), so a complex tone of
amplitude ``a`` ADC counts that sits exactly on a bin comes out with magnitude ``a``. The RA
map's scale (and ``log_compress``) rests on that.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np
import numpy.typing as npt
import scipy.fft

from deeperradar.hwconfig.errors import ConfigError
from deeperradar.hwconfig.profile import WINDOWS, Profile

Complex64Array = npt.NDArray[np.complex64]
Float32Array = npt.NDArray[np.float32]

FFT_BACKEND = f"scipy.fft {scipy.__version__} (pocketfft, complex64 in place)"
_WORKERS = 1


def set_fft_workers(n: int) -> None:
    """Threads the chain's FFTs may use (the runtime's ``--fft-threads``; default 1)."""
    global _WORKERS
    if n < 1:
        raise ConfigError(f"FFT workers must be >= 1, got {n}")
    _WORKERS = n


def fft_workers() -> int:
    """The FFT thread count in force (recorded by the benches)."""
    return _WORKERS


def fft_inplace(x: Complex64Array, axis: int) -> Complex64Array:
    """Forward DFT (numpy sign convention) of complex64 ``x`` along ``axis``, overwriting ``x``."""
    out: Complex64Array = scipy.fft.fft(x, axis=axis, overwrite_x=True, workers=_WORKERS)
    return out


def check_window(name: str) -> str:
    """``name`` if it is a window kind the chains know (``WINDOWS``), else a ConfigError."""
    if name not in WINDOWS:
        raise ConfigError(f"window must be one of {WINDOWS}, got {name!r}")
    return name


def window_name(profile: Profile, window: str | None) -> str:
    """The window kind a chain uses: ``window``, or the profile's when None."""
    return check_window(profile.window if window is None else window)


@lru_cache(maxsize=16)
def _window_cached(name: str, n: int) -> Float32Array:
    k = np.arange(n, dtype=np.float64)
    if name == "hann":
        w = 0.5 - 0.5 * np.cos(2.0 * np.pi * k / n)
    elif name == "hamming":
        w = 0.54 - 0.46 * np.cos(2.0 * np.pi * k / n)
    else:
        w = np.ones(n)
    out: Float32Array = (w / w.sum()).astype(np.float32)
    out.flags.writeable = False
    return out


def fft_window(name: str, n: int) -> Float32Array:
    """FFT window of length n, periodic (DFT-even) and divided by its sum, float32 (n,).

    ``name`` is one of ``hann``, ``hamming``, ``rect`` (a profile's ``window`` field).
    Periodic windows match ``torch.hann_window(n)`` / ``torch.hamming_window(n)`` up to
    the 1/sum scale. The returned array is read-only (it is cached).
    """
    check_window(name)
    if n < 1:
        raise ConfigError(f"window length must be >= 1, got {n}")
    return _window_cached(name, n)
