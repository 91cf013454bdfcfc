"""3D box geometry in the radar frame: corners, faces, visibility and ray intersection.

Convention (DESIGN 4.1): a box is ``(x, y, z, w, l, h, yaw)`` in the radar frame (x forward,
y left, z up); ``(x, y, z)`` is the box centre, ``l`` lies along the heading, ``w`` across
it, ``h`` along +z, and ``yaw`` turns the heading about +z from +x. Arrays of boxes have
shape (M, 7).

Faces are indexed in the box's own frame: 0 front (+l), 1 back (-l), 2 left (+w),
3 right (-w), 4 top (+h), 5 bottom (-h).
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]

BOX_DIM = 7
N_FACES = 6
FACE_NAMES = ("front", "back", "left", "right", "top", "bottom")
# Local axis (0 = along l, 1 = along w, 2 = along h) and sign of each face's normal.
_FACE_AXIS = np.array([0, 0, 1, 1, 2, 2])
_FACE_SIGN = np.array([1.0, -1.0, 1.0, -1.0, 1.0, -1.0])


def check_boxes(boxes: npt.ArrayLike) -> FloatArray:
    """Return ``boxes`` as float64 (M, 7), raising ValueError on a bad shape or size."""
    arr = np.asarray(boxes, dtype=np.float64)
    if arr.ndim == 1 and arr.size == 0:
        arr = arr.reshape(0, BOX_DIM)
    if arr.ndim != 2 or arr.shape[1] != BOX_DIM:
        raise ValueError(f"boxes must have shape (M, 7) = (x, y, z, w, l, h, yaw), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError("boxes hold non-finite values")
    if np.any(arr[:, 3:6] <= 0):
        raise ValueError("box sizes w, l, h must be > 0")
    return arr


def wrap_angle(angle: npt.ArrayLike) -> FloatArray:
    """Wrap angles (radians) into [-pi, pi)."""
    a = np.asarray(angle, dtype=np.float64)
    out: FloatArray = (a + np.pi) % (2.0 * np.pi) - np.pi
    return out


def box_axes(boxes: npt.ArrayLike) -> FloatArray:
    """Unit axes of each box in the radar frame, shape (M, 3, 3): rows along l, w, h."""
    b = check_boxes(boxes)
    c, s = np.cos(b[:, 6]), np.sin(b[:, 6])
    zero, one = np.zeros_like(c), np.ones_like(c)
    heading = np.stack([c, s, zero], axis=1)  # (M, 3)
    lateral = np.stack([-s, c, zero], axis=1)  # (M, 3)
    up = np.stack([zero, zero, one], axis=1)  # (M, 3)
    return np.stack([heading, lateral, up], axis=1)  # (M, 3, 3)


def half_extents(boxes: npt.ArrayLike) -> FloatArray:
    """Half sizes along the box's own axes (l, w, h) / 2, shape (M, 3)."""
    b = check_boxes(boxes)
    return np.stack([b[:, 4], b[:, 3], b[:, 5]], axis=1) / 2.0  # (M, 3)


def box_corners(boxes: npt.ArrayLike) -> FloatArray:
    """The 8 corners of each box, shape (M, 8, 3): bottom four then top four, counter-clockwise
    seen from above, starting at front-left."""
    b = check_boxes(boxes)
    signs = np.array(
        [
            [1, 1, -1],
            [-1, 1, -1],
            [-1, -1, -1],
            [1, -1, -1],
            [1, 1, 1],
            [-1, 1, 1],
            [-1, -1, 1],
            [1, -1, 1],
        ],
        dtype=np.float64,
    )  # (8, 3) in (l, w, h) units
    local = signs[None, :, :] * half_extents(b)[:, None, :]  # (M, 8, 3)
    corners: FloatArray = b[:, None, :3] + np.einsum("mkj,mji->mki", local, box_axes(b))
    return corners  # (M, 8, 3)


def box_faces(boxes: npt.ArrayLike) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    """Face centres, outward normals and the two in-face half-axes of each face.

    Returns ``centre (M, 6, 3)``, ``normal (M, 6, 3)``, ``u (M, 6, 3)`` and ``v (M, 6, 3)``,
    where a point on face f is ``centre + a u + b v`` for a, b in [-1, 1].
    """
    b = check_boxes(boxes)
    axes = box_axes(b)  # (M, 3, 3)
    half = half_extents(b)  # (M, 3)
    normal = axes[:, _FACE_AXIS, :] * _FACE_SIGN[None, :, None]  # (M, 6, 3)
    centre = b[:, None, :3] + normal * half[:, _FACE_AXIS, None]  # (M, 6, 3)
    u_axis = (_FACE_AXIS + 1) % 3
    v_axis = (_FACE_AXIS + 2) % 3
    u = axes[:, u_axis, :] * half[:, u_axis, None]  # (M, 6, 3)
    v = axes[:, v_axis, :] * half[:, v_axis, None]  # (M, 6, 3)
    return centre, normal, u, v


def visible_faces(boxes: npt.ArrayLike, sensor: npt.ArrayLike = (0.0, 0.0, 0.0)) -> BoolArray:
    """Which faces of each box face the sensor (outward normal towards it), shape (M, 6)."""
    centre, normal, _, _ = box_faces(boxes)
    to_face = centre - np.asarray(sensor, dtype=np.float64)[None, None, :]  # (M, 6, 3)
    visible: BoolArray = np.einsum("mfi,mfi->mf", to_face, normal) < 0.0
    return visible


def ray_box_intersect(
    origin: npt.ArrayLike, directions: npt.ArrayLike, boxes: npt.ArrayLike
) -> tuple[FloatArray, npt.NDArray[np.int64]]:
    """Slab intersection of rays with oriented boxes, vectorised over rays and boxes.

    ``origin`` (3,) is shared by all rays, ``directions`` (N, 3) need not be unit length.
    Returns the entry distance ``t`` (N, M) in units of the direction's length (inf where the
    ray misses or the box lies behind the origin) and the entered face index (N, M), -1 on a
    miss. A ray that starts inside a box reports t = 0.
    """
    b = check_boxes(boxes)
    d = np.asarray(directions, dtype=np.float64)  # (N, 3)
    o = np.asarray(origin, dtype=np.float64)  # (3,)
    n, m = d.shape[0], b.shape[0]
    if m == 0:
        return np.full((n, 0), np.inf), np.full((n, 0), -1, dtype=np.int64)
    axes = box_axes(b)  # (M, 3, 3)
    half = half_extents(b)  # (M, 3)
    o_local = np.einsum("mij,mj->mi", axes, o[None, :] - b[:, :3])  # (M, 3)
    d_local = np.einsum("mij,nj->nmi", axes, d)  # (N, M, 3)
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / d_local  # (N, M, 3)
        t1 = (-half[None] - o_local[None]) * inv  # (N, M, 3)
        t2 = (half[None] - o_local[None]) * inv
    # Rays parallel to a slab: inside the slab -> (-inf, inf), outside -> empty.
    parallel = d_local == 0.0
    inside = np.abs(o_local)[None].repeat(n, axis=0) <= half[None]
    t_near = np.where(parallel, np.where(inside, -np.inf, np.inf), np.minimum(t1, t2))
    t_far = np.where(parallel, np.where(inside, np.inf, -np.inf), np.maximum(t1, t2))
    axis_in = np.argmax(t_near, axis=2)  # (N, M) slab entered last
    t_in = np.max(t_near, axis=2)  # (N, M)
    t_out = np.min(t_far, axis=2)
    hit = (t_in <= t_out) & (t_out > 0.0)
    t = np.where(hit, np.maximum(t_in, 0.0), np.inf)
    # Entering through the +axis face means travelling towards -axis there.
    d_axis = np.take_along_axis(d_local, axis_in[..., None], axis=2)[..., 0]  # (N, M)
    face = 2 * axis_in + (d_axis > 0.0).astype(np.int64)
    face = np.where(hit, face, -1)
    return t, face.astype(np.int64)


def points_in_boxes(points: npt.ArrayLike, boxes: npt.ArrayLike, margin: float = 0.0) -> BoolArray:
    """Which points lie inside which box (grown by ``margin`` metres), shape (P, M)."""
    b = check_boxes(boxes)
    p = np.asarray(points, dtype=np.float64)[:, :3]  # (P, 3)
    local = np.einsum("mij,pmj->pmi", box_axes(b), p[:, None, :] - b[None, :, :3])  # (P, M, 3)
    inside: BoolArray = np.all(np.abs(local) <= half_extents(b)[None] + margin, axis=2)
    return inside
