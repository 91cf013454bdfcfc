"""Pictures a radar engineer reads at a glance: RA map on labelled axes, bird's-eye view, boxes.

``frame_picture`` draws one frame as a PNG with matplotlib (the ``[viz]`` or ``[train]``
extra): the range-azimuth map with azimuth in degrees (positive, left of the radar, on the
left) and range in metres, a colour bar in dB re one ADC count; beside it the same map in
Cartesian bird's-eye view (x forward up the page, y left to the left) with the detected
boxes (red, with their scores) and the ground truth (green, dashed); and the camera image
when one is given. The lean vehicle install has no matplotlib: ``available()`` says whether
pictures can be drawn, and ``runtime.png`` stays the numpy-only fallback.
"""

from __future__ import annotations

import importlib.util
import io
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt

from deeperradar.hwconfig.errors import ConfigError, FrameError
from deeperradar.hwconfig.files import write_atomic
from deeperradar.hwconfig.profile import Profile

if TYPE_CHECKING:
    from matplotlib.axes import Axes

FloatArray = npt.NDArray[np.floating]
DYNAMIC_RANGE_DB = 50.0  # the colour scale spans this far below the frame's peak


def available() -> bool:
    """Whether matplotlib is installed (the pictures need it; the lean runtime has none)."""
    return importlib.util.find_spec("matplotlib") is not None


def ra_db(ra: FloatArray) -> npt.NDArray[np.float64]:
    """An RA map ``(n_angle, n_range)`` linear magnitude -> dB re one ADC count."""
    return 20.0 * np.log10(np.maximum(np.abs(ra.astype(np.float64)), 1e-6))


def box_corners(box: FloatArray) -> npt.NDArray[np.float64]:
    """Bird's-eye corners ``(4, 2)`` (x, y) of one box ``(x, y, z, w, l, h, yaw)``."""
    x, y, _z, w, length, _h, yaw = (float(v) for v in box[:7])
    half = np.array([[1, 1], [1, -1], [-1, -1], [-1, 1]], np.float64) * (length / 2, w / 2)
    c, s = np.cos(yaw), np.sin(yaw)
    rot = np.array([[c, -s], [s, c]])  # l along the heading (yaw from +x), w across it
    return np.asarray(half @ rot.T + (x, y), dtype=np.float64)  # (4, 2)


def _check(ra: FloatArray, profile: Profile) -> None:
    want = (len(profile.angles), len(profile.range_bins))
    if ra.shape != want:
        raise FrameError(
            f"an RA map of {profile.name} is (n_angle, n_range) {want}, got {ra.shape}"
        )


def _draw_boxes(ax: Axes, boxes: FloatArray | None, truth: FloatArray | None) -> None:
    """Boxes in bird's-eye axes whose horizontal axis is y (left on the left) and vertical x."""
    for gt in () if truth is None else truth:
        xy = box_corners(gt)
        ax.fill(xy[:, 1], xy[:, 0], fill=False, ec="lime", lw=2.0, ls="--")
    for row in () if boxes is None else boxes:  # (8,): score, x, y, z, w, l, h, yaw
        xy = box_corners(row[1:])
        ax.fill(xy[:, 1], xy[:, 0], fill=False, ec="red", lw=1.5)
        ax.text(float(row[2]), float(row[1]) + 2.5, f"{row[0]:.2f}", color="red", fontsize=7)


def frame_picture(
    ra: FloatArray,
    profile: Profile,
    boxes: FloatArray | None = None,
    truth: FloatArray | None = None,
    image: npt.NDArray[np.uint8] | None = None,
    title: str | None = None,
) -> bytes:
    """PNG bytes of one frame: RA map (deg x m, dB bar), bird's-eye view with ``boxes``
    ``(K, 8)`` score, x, y, z, w, l, h, yaw and ``truth`` ``(M, 7)``, and the camera ``image``."""
    if not available():
        raise ConfigError("pictures need matplotlib: pip install 'deeperradar[viz]'")
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    _check(ra, profile)
    db = ra_db(ra)  # (A, R)
    vmax = float(db.max())
    vmin = vmax - DYNAMIC_RANGE_DB
    az_deg = np.degrees(profile.angles)  # (A,) ascending
    rng = profile.range_bins  # (R,)
    panels = 3 if image is not None else 2
    fig = Figure(figsize=(5.2 * panels, 5.0), dpi=100, layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(1, panels)

    ax = axes[0]
    mesh = ax.pcolormesh(az_deg, rng, db.T, vmin=vmin, vmax=vmax, cmap="viridis", shading="nearest")
    ax.invert_xaxis()  # +azimuth (left of the radar) on the left, as seen from above
    ax.set_xlabel("azimuth (deg, + = left)")
    ax.set_ylabel("range (m)")
    ax.set_title("range-azimuth map")
    fig.colorbar(mesh, ax=ax, label="dB re 1 ADC count")

    ax = axes[1]
    theta, r = np.meshgrid(profile.angles, rng, indexing="ij")  # (A, R)
    ax.pcolormesh(
        r * np.sin(theta), r * np.cos(theta), db, vmin=vmin, vmax=vmax, cmap="viridis",
        shading="gouraud",
    )  # fmt: skip  # vertices at the bin centres of the polar grid
    _draw_boxes(ax, boxes, truth)
    ax.set_aspect("equal")
    ax.invert_xaxis()  # y (left) grows to the left
    ax.set_xlabel("y (m, left)")
    ax.set_ylabel("x (m, forward)")
    n_det = 0 if boxes is None else len(boxes)
    n_gt = 0 if truth is None else len(truth)
    ax.set_title(f"bird's-eye view: {n_det} detections (red), {n_gt} truth (green)")

    if image is not None:
        axes[2].imshow(image)
        axes[2].set_title("camera")
        axes[2].set_axis_off()
    if title:
        fig.suptitle(title)
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    return buf.getvalue()


def write_picture(path: str | Path, png: bytes) -> Path:
    """Write PNG bytes atomically (temporary file beside ``path``, then rename)."""
    path = Path(path)
    try:
        write_atomic(path, png)
    except OSError as err:
        raise FrameError(f"cannot write {path}: {err}") from err
    return path
