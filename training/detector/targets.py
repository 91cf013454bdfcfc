"""Training targets of the dense polar head: a Gaussian heat map and regression at box centres.

Pure numpy, per frame. A box whose centre falls outside the BEV grid gives no target (it is
outside what the radar and the camera's wedge can see; evaluation still counts it). The
velocity head's targets (``encode_velocity_targets``) sit in the same centre cells.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from deeperradar.hwconfig.errors import DataError

from .grid import PolarGrid
from .head import VELOCITY_CHANNELS, VELOCITY_SCALE_MPS

F32 = npt.NDArray[np.float32]


def encode_targets(boxes: npt.ArrayLike, grid: PolarGrid) -> tuple[F32, F32, F32]:
    """Boxes (M, 7) -> heat (A', N'), regression (8, A', N'), regression mask (A', N').

    The heat map is 1 at each box's centre cell and falls as a Gaussian whose width follows
    the box footprint in cells (at least half a cell); overlapping boxes take the maximum.
    """
    b = np.asarray(boxes, dtype=np.float64).reshape(-1, 7)
    n_a, n_r = grid.shape
    heat = np.zeros((n_a, n_r), np.float32)
    reg = np.zeros((8, n_a, n_r), np.float32)
    mask = np.zeros((n_a, n_r), np.float32)
    if len(b) == 0:
        return heat, reg, mask
    x, y, z, w, l, h, yaw = b.T
    rho, sin_az, fa, fr, ia, ir, ok = _centre_cells(b, grid)
    aa, rr = np.arange(n_a)[:, None], np.arange(n_r)[None, :]
    azimuth = np.arcsin(np.clip(sin_az, -1.0, 1.0))
    for m in np.nonzero(ok)[0]:
        extent = 0.5 * (w[m] + l[m])  # metres, a rough footprint diameter
        sig_r = max(0.5, 0.25 * extent / grid.range_step)
        cell_m = max(rho[m] * np.sqrt(1.0 - sin_az[m] ** 2), 1.0) * grid.sin_step  # metres/cell
        sig_a = max(0.5, 0.25 * extent / cell_m)
        g = np.exp(-0.5 * (((aa - ia[m]) / sig_a) ** 2 + ((rr - ir[m]) / sig_r) ** 2))
        heat = np.maximum(heat, g.astype(np.float32))
        heat[ia[m], ir[m]] = 1.0
        rel = yaw[m] - azimuth[m]
        reg[:, ia[m], ir[m]] = (
            fr[m] - ir[m],
            fa[m] - ia[m],
            z[m],
            np.log(w[m]),
            np.log(l[m]),
            np.log(h[m]),
            np.sin(rel),
            np.cos(rel),
        )
        mask[ia[m], ir[m]] = 1.0
    return heat, reg, mask


def _centre_cells(
    b: npt.NDArray[np.float64], grid: PolarGrid
) -> tuple[npt.NDArray[np.float64], ...]:
    """Per box (M,): ground range, sin(azimuth), continuous and nearest cell coordinates
    (azimuth, range) of its centre, and whether that cell lies on the grid."""
    n_a, n_r = grid.shape
    rho = np.hypot(b[:, 0], b[:, 1])
    sin_az = b[:, 1] / np.maximum(rho, 1e-9)
    fa = (sin_az - grid.sin_centres[0]) / grid.sin_step  # continuous cell coordinates
    fr = (rho - grid.range_centres[0]) / grid.range_step
    ia, ir = np.rint(fa).astype(np.int64), np.rint(fr).astype(np.int64)
    ok = (ia >= 0) & (ia < n_a) & (ir >= 0) & (ir < n_r)
    return rho, sin_az, fa, fr, ia, ir, ok


def encode_velocity_targets(boxes: npt.ArrayLike, velocity: npt.ArrayLike, grid: PolarGrid) -> F32:
    """Boxes (M, 7) and their velocities over ground (M, 2) -> the velocity head's targets
    (2, A', N') at the centre cells of `encode_targets` (its mask applies).

    The velocity along the centre's line of sight (cos az, sin az) and across it
    (-sin az, cos az), over ``VELOCITY_SCALE_MPS``; where two boxes share a cell the later
    one's, as for the box regression.
    """
    b = np.asarray(boxes, dtype=np.float64).reshape(-1, 7)
    v = np.asarray(velocity, dtype=np.float64).reshape(-1, 2)
    if len(v) != len(b):
        raise DataError(f"{len(b)} boxes but {len(v)} velocities")
    out = np.zeros((len(VELOCITY_CHANNELS), *grid.shape), np.float32)
    if len(b) == 0:
        return out
    _, sin_az, _, _, ia, ir, ok = _centre_cells(b, grid)
    cos_az = np.sqrt(np.clip(1.0 - sin_az**2, 0.0, 1.0))
    along = v[:, 0] * cos_az + v[:, 1] * sin_az  # (M,)
    across = -v[:, 0] * sin_az + v[:, 1] * cos_az
    for m in np.nonzero(ok)[0]:
        out[:, ia[m], ir[m]] = along[m] / VELOCITY_SCALE_MPS, across[m] / VELOCITY_SCALE_MPS
    return out
