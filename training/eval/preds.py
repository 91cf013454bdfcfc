"""The prediction dump: one JSON line per frame, so anyone can recompute the AP.

Each line is ``{"frame": id, "pred": [[score, x, y, z, w, l, h, yaw], ...],
"gt": [[x, y, z, w, l, h, yaw], ...]}`` with boxes in the radar frame (DESIGN 4.1); ``id``
is an int or a string, unique in the file. A line may also carry ``"ignore": [bool, ...]``,
one flag per ground-truth box (unobservable boxes, see ``ap``); a dump without it has none.
A dump of a model with the velocity head also carries, per line, ``"pred_velocity"`` (P, 2)
each prediction's (vx, vy) over ground, ``"gt_velocity"`` (G, 2), ``"gt_radial"`` (G,) the
ground truth's velocity over ground and radial velocity, and ``"ego_speed_mps"``
(``training.eval.velocity``); ``pred`` keeps its 8 columns, so the AP reads any dump alike.
Floats are written by ``repr``, so a dump read back holds the very float64 values that were
written. A path ending in ``.gz`` is written and read gzip-compressed (the same lines).
"""

from __future__ import annotations

import gzip
import json
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from deeperradar.hwconfig.errors import DataError
from deeperradar.hwconfig.files import write_atomic
from deeperradar.training.eval.ap import PRED_DIM, evaluate
from deeperradar.training.eval.boxes3d import BOX_DIM, check_boxes
from deeperradar.training.eval.velocity import VelocityTruth, velocity_metrics

VELOCITY_KEYS = ("pred_velocity", "gt_velocity", "gt_radial", "ego_speed_mps")

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True)
class FramePredictions:
    """One frame of the dump: its id, predictions (P, 8), ground truth (G, 7) and, if any,
    the ignore flags of the ground truth (G,), the predictions' velocities (P, 2) and the
    ground truth's velocity labels (``truth``)."""

    frame: int | str
    pred: FloatArray
    gt: FloatArray
    ignore: npt.NDArray[np.bool_] | None = None
    pred_velocity: FloatArray | None = None
    truth: VelocityTruth | None = None

    def __post_init__(self) -> None:
        if isinstance(self.frame, np.integer):  # e.g. an index taken from a numpy array
            object.__setattr__(self, "frame", int(self.frame))
        if isinstance(self.frame, bool) or not isinstance(self.frame, int | str):
            raise DataError(f"frame id must be an int or a str, got {self.frame!r}")
        pred = np.asarray(self.pred, dtype=np.float64)
        if pred.size == 0:
            pred = pred.reshape(0, PRED_DIM)
        if pred.ndim != 2 or pred.shape[1] != PRED_DIM:
            raise DataError(
                f"frame {self.frame!r}: pred must have shape (P, 8) = "
                f"(score, x, y, z, w, l, h, yaw), got {pred.shape}"
            )
        if not np.all(np.isfinite(pred[:, 0])):
            raise DataError(f"frame {self.frame!r}: prediction scores hold non-finite values")
        check_boxes(pred[:, 1:], f"frame {self.frame!r}: predicted boxes")
        object.__setattr__(self, "pred", pred)
        object.__setattr__(self, "gt", check_boxes(self.gt, f"frame {self.frame!r}: gt"))
        if self.ignore is not None:
            flags = np.asarray(self.ignore)
            if flags.size == 0:
                flags = flags.reshape(0)
            if flags.shape != (len(self.gt),) or flags.dtype.kind not in "bui":
                raise DataError(
                    f"frame {self.frame!r}: ignore must be {len(self.gt)} booleans, "
                    f"got {flags.shape} {flags.dtype}"
                )
            object.__setattr__(self, "ignore", flags.astype(bool))
        self._check_velocity()

    def _check_velocity(self) -> None:
        if (self.pred_velocity is None) != (self.truth is None):
            raise DataError(f"frame {self.frame!r}: predicted velocities need their labels")
        if self.pred_velocity is None or self.truth is None:
            return
        v = np.asarray(self.pred_velocity, dtype=np.float64).reshape(-1, 2)
        if len(v) != len(self.pred) or not np.all(np.isfinite(v)):
            raise DataError(
                f"frame {self.frame!r}: {len(v)} predicted velocities for {len(self.pred)} boxes"
            )
        if len(self.truth.ground) != len(self.gt):
            raise DataError(f"frame {self.frame!r}: {len(self.truth.ground)} velocity labels")
        object.__setattr__(self, "pred_velocity", v)

    @property
    def pred_with_velocity(self) -> FloatArray:
        """The predictions (P, 10): score, box, vx, vy (``training.eval.velocity``)."""
        if self.pred_velocity is None:
            raise DataError(f"frame {self.frame!r} has no velocities")
        return np.concatenate([self.pred, self.pred_velocity], axis=1)


def write_predictions(path: str | Path, frames: Iterable[FramePredictions]) -> int:
    """Write the dump to ``path`` atomically (a temporary file renamed into place), so a
    failure leaves any previous file whole. Returns the number of frames written."""
    target = Path(path)
    seen: set[int | str] = set()
    lines = []
    for fp in frames:
        if fp.frame in seen:
            raise DataError(f"frame id {fp.frame!r} appears twice")
        seen.add(fp.frame)
        record: dict[str, Any] = {
            "frame": fp.frame,
            "pred": fp.pred.tolist(),
            "gt": fp.gt.tolist(),
        }
        if fp.ignore is not None:
            record["ignore"] = fp.ignore.tolist()
        if fp.pred_velocity is not None and fp.truth is not None:
            record["pred_velocity"] = fp.pred_velocity.tolist()
            record["gt_velocity"] = fp.truth.ground.tolist()
            record["gt_radial"] = fp.truth.radial.tolist()
            record["ego_speed_mps"] = fp.truth.ego_speed_mps
        lines.append(json.dumps(record, allow_nan=False) + "\n")
    data = "".join(lines).encode("utf-8")
    if target.suffix == ".gz":
        data = gzip.compress(data, mtime=0)  # mtime 0: the same predictions give the same bytes
    try:
        write_atomic(target, data, fsync=True, unique=True)
    except OSError as err:
        raise DataError(f"cannot write predictions to {target}: {err}") from err
    return len(lines)


def _parse_line(text: str, where: str) -> FramePredictions:
    try:
        record: Any = json.loads(text)
    except json.JSONDecodeError as err:
        raise DataError(f"{where}: not JSON ({err.msg})") from err
    keys = set(record) if isinstance(record, dict) else set()
    if not isinstance(record, dict) or keys - {"ignore", *VELOCITY_KEYS} != {"frame", "pred", "gt"}:
        got = sorted(record) if isinstance(record, dict) else type(record).__name__
        raise DataError(
            f'{where}: expected an object with keys "frame", "pred", "gt" (and maybe '
            f'"ignore"), got {got}'
        )
    flags = record.get("ignore")
    if flags is not None and not (
        isinstance(flags, list) and all(isinstance(v, bool) for v in flags)
    ):
        raise DataError(f'{where}: "ignore" must be a list of booleans')
    pred, gt = record["pred"], record["gt"]
    for name, rows, width in (("pred", pred, PRED_DIM), ("gt", gt, BOX_DIM)):
        ok = isinstance(rows, list) and all(
            isinstance(r, list)
            and len(r) == width
            and all(isinstance(v, int | float) and not isinstance(v, bool) for v in r)
            for r in rows
        )
        if not ok:
            raise DataError(f'{where}: "{name}" must be a list of {width}-number lists')
    try:
        pred_v, truth = _velocity_fields(record, keys)
        return FramePredictions(
            record["frame"],
            np.array(pred, dtype=np.float64).reshape(-1, PRED_DIM),
            np.array(gt, dtype=np.float64).reshape(-1, BOX_DIM),
            None if flags is None else np.array(flags, dtype=bool),
            pred_v,
            truth,
        )
    except DataError as err:
        raise DataError(f"{where}: {err}") from err


def _velocity_fields(
    record: dict[str, Any], keys: set[str]
) -> tuple[FloatArray | None, VelocityTruth | None]:
    """A line's velocities and velocity labels: all four keys, or none of them."""
    present = keys & set(VELOCITY_KEYS)
    if not present:
        return None, None
    if present != set(VELOCITY_KEYS):
        raise DataError(f"velocity needs all of {list(VELOCITY_KEYS)}, got {sorted(present)}")
    ego = record["ego_speed_mps"]
    if not isinstance(ego, int | float) or isinstance(ego, bool):
        raise DataError('"ego_speed_mps" must be a number')
    try:
        pred_v = np.array(record["pred_velocity"], dtype=np.float64).reshape(-1, 2)
        truth = VelocityTruth(
            np.array(record["gt_velocity"], dtype=np.float64).reshape(-1, 2),
            np.array(record["gt_radial"], dtype=np.float64).reshape(-1),
            float(ego),
        )
    except (TypeError, ValueError) as err:
        raise DataError(f"velocities must be lists of numbers: {err}") from err
    return pred_v, truth


def read_predictions(path: str | Path) -> list[FramePredictions]:
    """Read a dump written by :func:`write_predictions` (blank lines are skipped)."""
    source = Path(path)
    try:
        raw = source.read_bytes()
        text = (gzip.decompress(raw) if source.suffix == ".gz" else raw).decode("utf-8")
    except (OSError, UnicodeDecodeError, EOFError) as err:
        raise DataError(f"cannot read predictions from {source}: {err}") from err
    frames: list[FramePredictions] = []
    seen: set[int | str] = set()
    for number, line in enumerate(text.splitlines(), start=1):
        if not line.strip():
            continue
        fp = _parse_line(line, f"{source}:{number}")
        if fp.frame in seen:
            raise DataError(f"{source}:{number}: frame id {fp.frame!r} appears twice")
        seen.add(fp.frame)
        frames.append(fp)
    return frames


def ap_from_dump(
    path: str | Path,
    iou: float = 0.5,
    protocol: str = "coco",
    min_score: float | None = None,
    curves: bool = False,
    ignored: str = "dontcare",
) -> dict[str, Any]:
    """Recompute the AP (see :func:`deeperradar.training.eval.ap.evaluate`) from a dump,
    honouring its ignore flags under ``ignored="dontcare"``."""
    frames = read_predictions(path)
    has_flags = any(f.ignore is not None for f in frames)
    ignore = [f.ignore if f.ignore is not None else np.zeros(len(f.gt), dtype=bool) for f in frames]
    return evaluate(
        [f.pred for f in frames],
        [f.gt for f in frames],
        iou=iou,
        protocol=protocol,
        min_score=min_score,
        curves=curves,
        ignore=ignore if has_flags else None,
        ignored=ignored,
    )


def velocity_from_dump(path: str | Path, iou: float = 0.5, tol_mps: float = 1.0) -> dict[str, Any]:
    """Recompute the velocity metrics (``training.eval.velocity``) from a dump with velocity."""
    frames = read_predictions(path)
    if not frames or any(f.truth is None for f in frames):
        raise DataError(f"{path}: not a dump with velocities on every line")
    has_flags = any(f.ignore is not None for f in frames)
    ignore = [f.ignore if f.ignore is not None else np.zeros(len(f.gt), dtype=bool) for f in frames]
    truth = [f.truth for f in frames if f.truth is not None]
    return velocity_metrics(
        [f.pred_with_velocity for f in frames],
        [f.gt for f in frames],
        truth,
        ignore=ignore if has_flags else None,
        iou=iou,
        tol_mps=tol_mps,
    )
