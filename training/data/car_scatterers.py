"""Point scatterers of the cars: where on a car the radar's returns come from, and how strong.

Each car contributes points on its faces that look at the radar (``points_per_face`` per
face, weighted by the incidence angle, Swerling 1) and bright centres: the earlier
``"diffuse"`` model adds one corner return with 30 % of the RCS; the ``"dominant"`` model
gives 1-3 centres with ``dominant_share`` of it (``_dominant_centres``). The car's total RCS
depends on the aspect angle (``car_rcs``).
"""

from __future__ import annotations

from typing import Protocol

import numpy as np
import numpy.typing as npt

from .boxes import box_axes, half_extents, visible_faces
from .scenes import Scene

FloatArray = npt.NDArray[np.float64]


class CarModel(Protocol):
    """The knobs of the car model this module reads (``RadarSceneConfig`` carries them)."""

    @property
    def car_rcs_model(self) -> str: ...
    @property
    def car_rcs_m2(self) -> tuple[float, float]: ...
    @property
    def car_rcs_dbsm(self) -> float: ...
    @property
    def car_aspect_db(self) -> float: ...
    @property
    def car_rcs_spread_db(self) -> float: ...
    @property
    def points_per_face(self) -> int: ...
    @property
    def scatter_model(self) -> str: ...
    @property
    def dominant_share(self) -> float: ...
    @property
    def n_dominant(self) -> tuple[int, int]: ...


_VERTICAL_FACES = np.array([0, 1, 2, 3])  # front, back, left, right
_FACE_AXIS = np.array([0, 0, 1, 1])
_FACE_SIGN = np.array([1.0, -1.0, 1.0, -1.0])


def car_rcs(scene: Scene, rng: np.random.Generator, config: CarModel) -> FloatArray:
    """Total RCS (M,) in m^2 of each car as the radar sees it."""
    m = len(scene.boxes)
    if config.car_rcs_model == "uniform":
        out: FloatArray = rng.uniform(*config.car_rcs_m2, size=m)
        return out
    boxes = scene.boxes
    los = np.arctan2(boxes[:, 1], boxes[:, 0])
    aspect = np.abs(np.sin(boxes[:, 6] - los))  # 0: end-on (front or rear), 1: broadside
    db = config.car_rcs_dbsm + config.car_aspect_db * aspect**2
    db = db + rng.normal(0.0, config.car_rcs_spread_db, m)
    out = 10.0 ** (db / 10.0)
    return out


def car_points(
    scene: Scene, rng: np.random.Generator, config: CarModel
) -> tuple[FloatArray, FloatArray, npt.NDArray[np.int64]]:
    """Scatterer positions (K, 3), RCS (K,) and owning car index (K,) on the visible faces."""
    boxes = scene.boxes
    m, p = len(boxes), config.points_per_face
    if m == 0:
        return np.zeros((0, 3)), np.zeros(0), np.zeros(0, dtype=np.int64)
    axes, half = box_axes(boxes), half_extents(boxes)  # (M, 3, 3), (M, 3)
    visible = visible_faces(boxes)[:, _VERTICAL_FACES]  # (M, 4)
    # Local (l, w, h) coordinates: on the face plane, spread along it, low on the body.
    local = rng.uniform(-0.9, 0.9, size=(m, 4, p, 3))  # (M, 4, P, 3)
    local[..., 2] = rng.uniform(-0.8, 0.3, size=(m, 4, p))
    local[np.arange(m)[:, None], np.arange(4)[None, :], :, _FACE_AXIS[None, :]] = _FACE_SIGN[
        None, :, None
    ]
    local *= half[:, None, None, :]
    world = boxes[:, None, None, :3] + np.einsum("mfpj,mji->mfpi", local, axes)  # (M, 4, P, 3)
    normal = axes[:, _FACE_AXIS, :] * _FACE_SIGN[None, :, None]  # (M, 4, 3)
    los = world / np.linalg.norm(world, axis=-1, keepdims=True)  # (M, 4, P, 3)
    incidence = np.clip(-np.einsum("mfpi,mfi->mfp", los, normal), 0.0, 1.0)  # (M, 4, P)
    total_rcs = car_rcs(scene, rng, config)  # (M,)
    weight = incidence**2 * visible[:, :, None]  # specular-ish falloff off the normal
    dominant = config.scatter_model == "dominant"
    diffuse_share = 1.0 - config.dominant_share if dominant else 0.7
    rcs = (
        total_rcs[:, None, None]
        * diffuse_share
        * weight
        / np.maximum(weight.sum(axis=(1, 2), keepdims=True), 1e-9)
    )
    rcs = rcs * rng.exponential(1.0, size=rcs.shape)  # Swerling 1
    # The vertical edge nearest the radar acts as a corner reflector.
    corner_local = np.stack(
        [
            np.sign(-np.einsum("mi,mi->m", axes[:, 0], boxes[:, :3])) * half[:, 0],
            np.sign(-np.einsum("mi,mi->m", axes[:, 1], boxes[:, :3])) * half[:, 1],
            -0.4 * half[:, 2],
        ],
        axis=1,
    )  # (M, 3)
    corner = boxes[:, :3] + np.einsum("mj,mji->mi", corner_local, axes)  # (M, 3)
    keep = weight.reshape(m, -1) > 0  # (M, 4P)
    if dominant:
        bright, bright_rcs, bright_owner = _dominant_centres(
            rng, boxes, corner, world, weight, total_rcs, config
        )
    else:
        bright, bright_rcs = corner, total_rcs * 0.3 * rng.exponential(1.0, size=m)
        bright_owner = np.arange(m)
    pts = np.concatenate([world.reshape(m, -1, 3)[keep], bright])  # (K, 3)
    sig = np.concatenate([rcs.reshape(m, -1)[keep], bright_rcs])
    owner = np.concatenate([np.nonzero(keep)[0], bright_owner])
    return pts, sig, owner


def _dominant_centres(
    rng: np.random.Generator,
    boxes: FloatArray,
    corner: FloatArray,
    world: FloatArray,
    weight: FloatArray,
    total_rcs: FloatArray,
    config: CarModel,
) -> tuple[FloatArray, FloatArray, npt.NDArray[np.int64]]:
    """A few bright scattering centres per car that hold ``dominant_share`` of its RCS.

    The first is the vertical edge nearest the radar (a corner reflector); the others sit
    on the visible faces (wheel houses, number plate, mirrors), drawn among the face points
    by their incidence weight. The share is split at random between them (flat Dirichlet)
    and each fluctuates from frame to frame as a Swerling 1 point (exponential power: each
    bright spot is itself a few sub-reflectors whose phases change with the aspect), so a
    car's return is dominated by 1-3 points and fluctuates more than an average of many.
    """
    m, hi = len(boxes), config.n_dominant[1]
    n_dom = rng.integers(config.n_dominant[0], hi + 1, size=m)  # (M,)
    active = np.arange(hi)[None, :] < n_dom[:, None]  # (M, hi)
    flat_w = weight.reshape(m, -1)  # (M, 4P)
    cdf = np.cumsum(flat_w, axis=1) / np.maximum(flat_w.sum(axis=1, keepdims=True), 1e-12)
    pick = (cdf[:, None, :] < rng.random((m, hi - 1 if hi > 1 else 0))[..., None]).sum(axis=2)
    pick = np.minimum(pick, flat_w.shape[1] - 1)  # (M, hi - 1)
    face_pts = world.reshape(m, -1, 3)[np.arange(m)[:, None], pick]  # (M, hi - 1, 3)
    pos = np.concatenate([corner[:, None, :], face_pts], axis=1)  # (M, hi, 3)
    share = rng.exponential(1.0, size=(m, hi)) * active
    share /= share.sum(axis=1, keepdims=True)
    swerling = rng.exponential(1.0, size=(m, hi))
    rcs = total_rcs[:, None] * config.dominant_share * share * swerling
    owner = np.broadcast_to(np.arange(m)[:, None], (m, hi))
    return pos[active], rcs[active], owner[active].astype(np.int64)
