"""Readers for the RADIal dataset: raw radar sequences and EchoFusion's 3D box labels.

Raw sequences (one ``RECORD@<date>`` folder per drive). Facts this reader relies on, taken
from the public RADIal tools (valeoai/RADIal, ``DBReader`` and ``SignalProcessing/rpl.py``):

- files are named ``<folder>_<sensor>.<ext>``; the radar writes ``<folder>_radar_ch{0..3}.bin``,
  one per AWR2243 chip, and ``<folder>_events_log.rec`` indexes every sensor event;
- each ``.rec`` line is whitespace-separated ``label value`` pairs joined by ``-``: token 1
  timestamp, 4 time of issue, 7 sample number, 10 sensor name and, when the line has 17
  tokens, 13 byte offset and 16 byte size of the event in that sensor's file (the labels
  themselves are not checked);
- a radar event is int16 little-endian, I and Q interleaved, ordered (chirp, rx, sample)
  with 4 Rx per chip, i.e. 512 samples x 4 Rx x 256 chirps per chip and frame;
- the chips fire in sequence ch3, ch0, ch2, ch1: the frame whose ch3 sample number is N has
  ch0 at N + 1, ch2 at N + 2 and ch1 at N + 3; a frame missing a chip is dropped (counted);
- the 16 Rx are assembled in chip order 3, 0, 1, 2, which is the Rx order of our profiles.

Labels: EchoFusion's ``radial_bbox_labels.csv`` with columns ``numSample, radar_X_m,
radar_Y_m, radar_Z_m, dim_X_m, dim_Y_m, dim_Z_m, rotation_y, class`` in the radar frame.
``dim_X_m`` is the length (the mean box is 4.71 x 2.01 x 1.72 m), so a label maps to our box
as ``(x, y, z, w=dim_Y, l=dim_X, h=dim_Z, yaw=rotation_y)``; ``radar_Z_m`` is read as the
box centre (then the ground lies about 0.73 m below the radar on average, a plausible
mounting height). Class 1 = vehicle, -1 = frame without objects; other codes are
undocumented: they are counted and left out unless asked for.
"""

from __future__ import annotations

import csv
import logging
from collections import Counter
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import BinaryIO

import numpy as np
import numpy.typing as npt

from deeperradar.hwconfig.errors import DataError
from deeperradar.hwconfig.profile import Profile

from .boxes import wrap_angle

log = logging.getLogger(__name__)

FloatArray = npt.NDArray[np.float64]

LABEL_COLUMNS = (
    "numSample",
    "radar_X_m",
    "radar_Y_m",
    "radar_Z_m",
    "dim_X_m",
    "dim_Y_m",
    "dim_Z_m",
    "rotation_y",
    "class",
)
VEHICLE_CLASS = 1
EMPTY_FRAME_CLASS = -1

RADAR_SENSORS = ("radar_ch0", "radar_ch1", "radar_ch2", "radar_ch3")
CHIP_ORDER = (3, 0, 1, 2)
CHIP_SAMPLE_OFFSET = {3: 0, 0: 1, 2: 2, 1: 3}


# --------------------------------------------------------------------------- labels
@dataclass(frozen=True)
class LabelTable:
    """Boxes per frame: ``frames[numSample]`` float64 (M, 7) in our convention (M may be 0),
    and how many rows carried each class code (kept or not)."""

    frames: dict[int, FloatArray]
    class_counts: dict[int, int]
    path: str

    @property
    def n_boxes(self) -> int:
        return sum(len(b) for b in self.frames.values())


def read_label_csv(path: str | Path, classes: Sequence[int] = (VEHICLE_CLASS,)) -> LabelTable:
    """Read EchoFusion's RADIal 3D label CSV; keep the rows whose class is in ``classes``.

    Every frame that appears in the file is listed, with zero boxes when it holds none of the
    wanted classes (class -1 rows mark frames without objects).
    """
    p = Path(path)
    try:
        with p.open(newline="") as fh:
            reader = csv.reader(fh)
            header = next(reader, None)
            if header is None:
                raise DataError(f"{p}: empty file, expected a header {','.join(LABEL_COLUMNS)}")
            header = [h.strip() for h in header]
            missing = [c for c in LABEL_COLUMNS if c not in header]
            if missing:
                raise DataError(
                    f"{p}: header lacks columns {missing}; "
                    f"expected {list(LABEL_COLUMNS)}, got {header}"
                )
            col = [header.index(c) for c in LABEL_COLUMNS]
            rows: list[list[float]] = []
            for line_no, row in enumerate(reader, start=2):
                if not row or all(not v.strip() for v in row):
                    continue
                if len(row) != len(header):
                    raise DataError(f"{p}:{line_no}: expected {len(header)} fields, got {len(row)}")
                try:
                    rows.append([float(row[i]) for i in col])
                except ValueError as err:
                    raise DataError(
                        f"{p}:{line_no}: expected numbers in {list(LABEL_COLUMNS)}: {err}"
                    ) from err
    except OSError as err:
        raise DataError(f"cannot read RADIal labels {p}: {err}") from err

    data = np.asarray(rows, dtype=np.float64).reshape(-1, len(LABEL_COLUMNS))  # (rows, 9)
    if not np.all(np.isfinite(data)):
        raise DataError(f"{p}: non-finite values in the label table")
    frame = data[:, 0].astype(np.int64)
    cls = data[:, 8].astype(np.int64)
    if np.any(data[:, 0] != frame) or np.any(data[:, 8] != cls):
        raise DataError(f"{p}: numSample and class must be integers")
    keep = np.isin(cls, np.asarray(classes, dtype=np.int64)) & (cls != EMPTY_FRAME_CLASS)
    sizes = data[keep][:, 4:7]
    if np.any(sizes <= 0):
        raise DataError(f"{p}: kept boxes must have positive dim_X_m, dim_Y_m, dim_Z_m")
    d = data[keep]
    boxes = np.stack(
        [d[:, 1], d[:, 2], d[:, 3], d[:, 5], d[:, 4], d[:, 6], wrap_angle(d[:, 7])], axis=1
    )  # (K, 7): x, y, z, w = dim_Y, l = dim_X, h = dim_Z, yaw
    kept_frame = frame[keep]
    frames: dict[int, FloatArray] = {int(f): np.zeros((0, 7)) for f in np.unique(frame)}
    order = np.argsort(kept_frame, kind="stable")
    uniq, start = np.unique(kept_frame[order], return_index=True)
    for f, chunk in zip(uniq, np.split(boxes[order], start[1:]), strict=True):
        frames[int(f)] = chunk
    counts = {int(k): int(v) for k, v in sorted(Counter(cls.tolist()).items())}
    other = {k: v for k, v in counts.items() if k not in (VEHICLE_CLASS, EMPTY_FRAME_CLASS)}
    if other:
        log.info("%s: rows with undocumented class codes %s (kept: %s)", p, other, list(classes))
    return LabelTable(frames=frames, class_counts=counts, path=str(p))


# --------------------------------------------------------------------------- raw radar
@dataclass(frozen=True)
class RecEvent:
    """One line of a ``.rec`` event index (offset and size are -1 when the line has none)."""

    timestamp: int
    time_of_issue: int
    sample: int
    sensor: str
    offset: int
    datasize: int


def parse_rec(path: str | Path) -> list[RecEvent]:
    """Parse a RADIal ``_events_log.rec`` file into its events, in file order."""
    p = Path(path)
    try:
        lines = p.read_text(errors="replace").splitlines()
    except OSError as err:
        raise DataError(f"cannot read event index {p}: {err}") from err
    events: list[RecEvent] = []
    for line_no, line in enumerate(lines, start=1):
        tok = line.split()
        if not tok:
            continue
        if len(tok) not in (11, 17):
            raise DataError(
                f"{p}:{line_no}: expected 11 or 17 whitespace-separated tokens "
                "('label value -' pairs: timestamp, time of issue, sample, sensor"
                "[, offset, size]), "
                f"got {len(tok)}"
            )
        try:
            ev = RecEvent(
                timestamp=int(tok[1]),
                time_of_issue=int(tok[4]),
                sample=int(tok[7]),
                sensor=tok[10],
                offset=int(tok[13]) if len(tok) == 17 else -1,
                datasize=int(tok[16]) if len(tok) == 17 else -1,
            )
        except ValueError as err:
            raise DataError(
                f"{p}:{line_no}: expected integers at tokens 1, 4, 7, 13, 16: {err}"
            ) from err
        events.append(ev)
    return events


class RadialSequence:
    """Radar frames of one RADIal recording folder, as complex64 (n_chirp, n_sample, 16).

    ``len(seq)``, ``seq[i]`` (complex ADC in the profile's Rx order), ``seq.timestamp(i)``
    (ch3's timestamp) and ``seq.n_incomplete`` (frames dropped for a missing chip). The
    profile must describe the RADIal radar (4 chips x 4 Rx, its samples and chirps).
    """

    def __init__(self, folder: str | Path, profile: Profile) -> None:
        self.folder = Path(folder)
        self.profile = profile
        if profile.n_chips != len(RADAR_SENSORS) or profile.n_rx % profile.n_chips:
            raise DataError(f"profile {profile.name!r} is not a 4-chip cascade: cannot read RADIal")
        self._rx_per_chip = profile.n_rx // profile.n_chips
        self._event_bytes = profile.n_chirp * profile.n_sample * self._rx_per_chip * 2 * 2
        if not self.folder.is_dir():
            raise DataError(f"RADIal recording folder {self.folder} does not exist")
        name = self.folder.name
        rec = self.folder / f"{name}_events_log.rec"
        if not rec.is_file():
            raise DataError(f"{self.folder}: missing event index {rec.name}")
        self._paths = {s: self.folder / f"{name}_{s}.bin" for s in RADAR_SENSORS}
        for s, path in self._paths.items():
            if not path.is_file():
                raise DataError(f"{self.folder}: missing {path.name} (radar chip {s[-1]})")
        by_sensor: dict[str, dict[int, RecEvent]] = {s: {} for s in RADAR_SENSORS}
        for ev in parse_rec(rec):
            if ev.sensor in by_sensor:
                if ev.offset < 0:
                    raise DataError(f"{rec}: radar event of {ev.sensor} lacks offset and size")
                by_sensor[ev.sensor][ev.sample] = ev
        self._frames: list[dict[int, RecEvent]] = []
        self.n_incomplete = 0
        for n in sorted(by_sensor["radar_ch3"]):
            chips = {
                c: by_sensor[f"radar_ch{c}"].get(n + off) for c, off in CHIP_SAMPLE_OFFSET.items()
            }
            if any(e is None for e in chips.values()):
                self.n_incomplete += 1
                continue
            self._frames.append({c: e for c, e in chips.items() if e is not None})
        if self.n_incomplete:
            log.warning("%s: %d frames dropped for a missing chip", self.folder, self.n_incomplete)
        self._files: dict[int, BinaryIO] = {}

    def __len__(self) -> int:
        return len(self._frames)

    def timestamp(self, index: int) -> int:
        return self._frames[index][3].timestamp

    def _chip(self, chip: int, ev: RecEvent) -> npt.NDArray[np.complex64]:
        if ev.datasize != self._event_bytes:
            raise DataError(
                f"{self._paths[f'radar_ch{chip}'].name} sample {ev.sample}: expected "
                f"{self._event_bytes} bytes (int16 I/Q, {self.profile.n_chirp} chirps x "
                f"{self._rx_per_chip} Rx x {self.profile.n_sample} samples), got {ev.datasize}"
            )
        fh = self._files.get(chip)
        if fh is None:
            fh = self._files[chip] = self._paths[f"radar_ch{chip}"].open("rb")
        fh.seek(ev.offset)
        buf = fh.read(ev.datasize)
        if len(buf) != ev.datasize:
            raise DataError(
                f"radar_ch{chip}: event at byte {ev.offset} runs past the end of the file"
            )
        raw = np.frombuffer(buf, dtype="<i2").reshape(
            self.profile.n_chirp, self._rx_per_chip, self.profile.n_sample, 2
        )  # (C, 4, N, iq)
        out = raw[..., 0].astype(np.complex64)
        out.imag = raw[..., 1]
        return out.transpose(0, 2, 1)  # (C, N, 4)

    def __getitem__(self, index: int) -> npt.NDArray[np.complex64]:
        """Frame ``index`` as complex64 (n_chirp, n_sample, n_rx), Rx in chip order 3, 0, 1, 2."""
        events = self._frames[index]
        parts = [self._chip(c, events[c]) for c in CHIP_ORDER]
        return np.ascontiguousarray(np.concatenate(parts, axis=2))  # (C, N, 16)

    def __iter__(self) -> Iterator[npt.NDArray[np.complex64]]:
        for i in range(len(self)):
            yield self[i]

    def close(self) -> None:
        for fh in self._files.values():
            fh.close()
        self._files.clear()

    def __enter__(self) -> RadialSequence:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()
