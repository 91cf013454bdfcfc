"""CAN object messages: the detected 3D boxes sent back on the bus, as production radars do.

A detection frame is one ``RADAR_OBJECT_HEADER`` (object count, frame id, latency) and two
``RADAR_OBJECT`` pages per box (position, then size, yaw and score), all built by the pure
codecs of `can_codec` from ``radar.dbc``. Boxes with a velocity (a model with the velocity
head) set the header's ``OBJH_VELOCITY`` and send a third page per box: ``OBJ_VX``,
``OBJ_VY``, the velocity over ground in m/s on the radar frame's axes, 0.05 m/s per count
over +-102.4 m/s (the DBC's comments say the rest).
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

from .can_codec import RollingCounter, decode, encode
from .errors import CanError

BOX_FIELDS = ("OBJ_X", "OBJ_Y", "OBJ_Z", "OBJ_W", "OBJ_L", "OBJ_H", "OBJ_YAW")
VELOCITY_FIELDS = ("OBJ_VX", "OBJ_VY")
VELOCITY_RESOLUTION_MPS = 0.05  # the DBC scale of OBJ_VX and OBJ_VY


def encode_objects(
    frame_number: int,
    boxes: npt.ArrayLike,
    scores: npt.ArrayLike,
    counters: RollingCounter,
    latency_ms: float = 0.0,
    velocity: npt.ArrayLike | None = None,
) -> list[tuple[int, bytes]]:
    """Frames for one detection frame: a header, then two RADAR_OBJECT pages per box (three
    with ``velocity``).

    ``boxes`` float (M, 7) as (x, y, z, w, l, h, yaw) in the radar frame, ``scores`` (M,),
    ``velocity`` (M, 2) each box's (vx, vy) over ground in m/s, or None.
    Yaw is wrapped to [-pi, pi) and scores clipped to [0, 1]; any other value outside the
    DBC's range is an error (CanError), not a silently clipped box.
    """
    b = np.asarray(boxes, dtype=np.float64).reshape(-1, 7)  # (M, 7)
    s = np.clip(np.asarray(scores, dtype=np.float64).reshape(-1), 0.0, 1.0)  # (M,)
    v = None if velocity is None else np.asarray(velocity, dtype=np.float64).reshape(-1, 2)
    if len(s) != len(b) or (v is not None and len(v) != len(b)):
        raise CanError(f"{len(b)} boxes but {len(s)} scores or another count of velocities")
    if len(b) > 255:
        raise CanError(f"at most 255 objects fit RADAR_OBJECT_HEADER, got {len(b)}")
    yaw = (b[:, 6] + math.pi) % (2 * math.pi) - math.pi
    frames = [
        encode(
            "RADAR_OBJECT_HEADER",
            {
                "N_OBJECTS": len(b),
                "OBJH_VELOCITY": int(v is not None),
                "FRAME_ID": frame_number % 2**32,
                "LATENCY": min(max(round(latency_ms), 0), 255),
            },
            counters.next(),
        )
    ]
    for i in range(len(b)):
        x, y, z, w, l, h = (float(v) for v in b[i, :6])
        page0 = {"OBJ_PAGE": 0, "OBJ_INDEX": i, "OBJ_X": x, "OBJ_Y": y, "OBJ_Z": z}
        page1 = {
            "OBJ_PAGE": 1,
            "OBJ_INDEX": i,
            "OBJ_W": w,
            "OBJ_L": l,
            "OBJ_H": h,
            "OBJ_YAW": min(float(yaw[i]), 3.19375),
            "OBJ_SCORE": float(s[i]),
        }
        frames.append(encode("RADAR_OBJECT", page0, counters.next()))
        frames.append(encode("RADAR_OBJECT", page1, counters.next()))
        if v is not None:
            page2 = {"OBJ_PAGE": 2, "OBJ_INDEX": i, "OBJ_VX": v[i, 0], "OBJ_VY": v[i, 1]}
            frames.append(encode("RADAR_OBJECT", page2, counters.next()))
    return frames


def decode_objects(
    frames: list[tuple[int, bytes]],
) -> tuple[int, npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    """Inverse of `encode_objects`: (frame number, boxes (M, 7), scores (M,))."""
    frame_number, boxes, scores, _ = decode_objects_with_velocity(frames)
    return frame_number, boxes, scores


def decode_objects_with_velocity(
    frames: list[tuple[int, bytes]],
) -> tuple[int, npt.NDArray[np.float64], npt.NDArray[np.float64], npt.NDArray[np.float64] | None]:
    """Inverse of `encode_objects`: (frame number, boxes (M, 7), scores (M,), velocity
    (M, 2) or None where the header says the objects carry none)."""
    decoded = [decode(i, d) for i, d in frames]
    if not decoded or decoded[0].name != "RADAR_OBJECT_HEADER":
        raise CanError("object frames must start with RADAR_OBJECT_HEADER")
    n = decoded[0].int("N_OBJECTS")
    has_v = bool(decoded[0].signals.get("OBJH_VELOCITY", 0))
    boxes = np.full((n, 7), np.nan)  # (M, 7)
    scores = np.full(n, np.nan)  # (M,)
    velocity = np.full((n, 2), np.nan if has_v else 0.0)  # (M, 2)
    for f in decoded[1:]:
        i = f.int("OBJ_INDEX")
        if f.name != "RADAR_OBJECT" or i >= n or (f.int("OBJ_PAGE") == 2 and not has_v):
            raise CanError(f"unexpected {f.name} (index {i}) for a frame of {n} objects")
        for col, key in enumerate(BOX_FIELDS):
            if key in f.signals:
                boxes[i, col] = f[key]
        for col, key in enumerate(VELOCITY_FIELDS):
            if key in f.signals:
                velocity[i, col] = f[key]
        if "OBJ_SCORE" in f.signals:
            scores[i] = f["OBJ_SCORE"]
    if np.isnan(boxes).any() or np.isnan(scores).any() or np.isnan(velocity).any():
        pages = "all three" if has_v else "both"
        raise CanError(f"incomplete object list: expected {pages} pages of {n} objects")
    return decoded[0].int("FRAME_ID"), boxes, scores, velocity if has_v else None
