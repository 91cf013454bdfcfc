"""Bring-up mode of ``deeperradar-run``: an RA map per received frame, written for people.

Bring-up is what an integration engineer runs first on a new vehicle: no model, just the
radar link, with every received frame turned into a range-azimuth map by ``runtime.dsp``.
In ``runtime.pipeline`` terms ``RaMaps`` is the processor and ``BringupWriter`` a sink;
the writer fills one directory with

- ``ra_<seq>.npz`` per frame: ``ra`` float32 (n_angle, n_range) linear magnitude,
  ``frame_counter``, ``rx``, ``angles_rad``, ``range_m``, ``timestamp_ns`` (sensor clock);
- ``latest.png``: the newest map, log magnitude, range upwards, +azimuth on the left;
- ``bringup.png`` on close, where matplotlib is installed (``runtime.pictures``): the last
  map on labelled axes (azimuth in degrees, range in metres, dB colour bar) and in
  bird's-eye view;
- ``bringup.json`` on close: profile, Rx, frames written, and the run's summary (stats,
  link events, and the error that ended the run, if one did).

A write that fails (full disk, a path that is not a directory) raises ``FrameError``
naming the file; no half-written map keeps the name of a finished one.
"""

from __future__ import annotations

import json
import logging
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, BinaryIO

import numpy as np
import numpy.typing as npt

from deeperradar.hwconfig.adc import to_complex
from deeperradar.hwconfig.errors import ConfigError, FrameError
from deeperradar.hwconfig.files import atomic_path
from deeperradar.hwconfig.geometry import validate_rx
from deeperradar.hwconfig.profile import Profile

from . import pictures
from .dsp import range_azimuth
from .png import encode_png, ra_image
from .reassembly import AssembledFrame

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class RaMap:
    """One frame's range-azimuth map and what it cost."""

    ra: npt.NDArray[np.float32]  # (n_angle, n_range) linear magnitude
    dsp_s: float


class RaMaps:
    """The bring-up processor: frame -> ``RaMap`` via ``runtime.dsp.range_azimuth``."""

    def __init__(self, profile: Profile, method: str = "gap") -> None:
        self.profile = profile
        self.method = method

    def __call__(self, frame: AssembledFrame) -> RaMap:
        t0 = time.perf_counter()
        adc = to_complex(frame.iq(self.profile))  # (n_chirp, n_sample, n_r)
        # decoded with the Tx that transmitted it (the receiver delivers only the configured set)
        ra = range_azimuth(adc, self.profile, list(frame.rx), method=self.method, tx=frame.tx)
        return RaMap(ra, time.perf_counter() - t0)


class BringupWriter:
    """Sink: writes one RA map per frame (``RaMap`` results), a PNG of the latest, a summary."""

    def __init__(
        self,
        out_dir: str | Path,
        profile: Profile,
        rx: tuple[int, ...] | list[int],
        method: str = "gap",
        png_every_s: float = 0.0,
    ) -> None:
        self.out_dir = Path(out_dir)
        try:
            self.out_dir.mkdir(parents=True, exist_ok=True)
        except OSError as err:
            raise ConfigError(f"cannot create bring-up directory {self.out_dir}: {err}") from err
        self.profile = profile
        self.rx = tuple(validate_rx(profile, rx))
        self.method = method
        self.png_every_s = png_every_s
        self.written = 0
        self.dsp_s: list[float] = []
        self._last_png = -float("inf")
        self._last: tuple[RaMap, int] | None = None  # the newest map and its frame counter

    def write(self, frame: AssembledFrame, result: object) -> None:
        """``result`` (a ``RaMap``) to ``ra_<seq>.npz``, and ``latest.png`` when due."""
        if not isinstance(result, RaMap):
            raise ConfigError(f"BringupWriter takes RaMap results, got {type(result).__name__}")
        self.dsp_s.append(result.dsp_s)
        path = self.out_dir / f"ra_{self.written:06d}.npz"
        _write_atomic(
            path,
            lambda f: np.savez(
                f,
                ra=result.ra,
                frame_counter=np.int64(frame.frame_counter),
                rx=np.asarray(frame.rx, np.int64),
                angles_rad=self.profile.angles,
                range_m=self.profile.range_bins,
                timestamp_ns=np.int64(frame.header.timestamp_ns),
            ),
        )
        now = time.monotonic()
        if now - self._last_png >= self.png_every_s:
            png = self.out_dir / "latest.png"
            _write_atomic(png, lambda f: f.write(encode_png(ra_image(result.ra))))
            self._last_png = now
        self._last = (result, frame.frame_counter)
        self.written += 1

    def close(self, summary: Mapping[str, Any] | None = None) -> None:
        """Write ``bringup.json`` (with the run's ``summary`` under ``"run"``)."""
        doc: dict[str, Any] = {
            "profile": self.profile.name,
            "profile_hash": self.profile.hash,
            "rx": list(self.rx),
            "method": self.method,
            "frames_written": self.written,
            "dsp_ms_mean": float(np.mean(self.dsp_s)) * 1e3 if self.dsp_s else None,
        }
        if summary is not None:
            doc["run"] = dict(summary)
        text = json.dumps(doc, indent=1) + "\n"
        _write_atomic(self.out_dir / "bringup.json", lambda f: f.write(text.encode()))
        if self._last is not None and pictures.available():
            last, counter = self._last
            title = f"bring-up: frame {counter}, Rx {list(self.rx)}"
            png = pictures.frame_picture(last.ra, self.profile, title=title)
            _write_atomic(self.out_dir / "bringup.png", lambda f: f.write(png))

    @property
    def summary_path(self) -> Path:
        return self.out_dir / "bringup.json"


def _write_atomic(path: Path, write: Callable[[BinaryIO], object]) -> None:
    """``write(file)`` into a temporary file beside ``path``, then rename it to ``path``."""
    try:
        with atomic_path(path) as tmp, open(tmp, "wb") as f:
            write(f)
    except OSError as err:
        raise FrameError(f"cannot write {path}: {err}") from err
