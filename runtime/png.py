"""PNG images of range-azimuth maps with only numpy and zlib (the runtime has no matplotlib).

``write_png`` writes 8-bit grayscale or RGB; ``ra_image`` turns an RA map into a colour
image viewed from above: range grows upwards, positive azimuth (left of the radar) on the
left, log magnitude through a small perceptual colour ramp.
"""

from __future__ import annotations

import struct
import zlib
from pathlib import Path

import numpy as np
import numpy.typing as npt

from deeperradar.hwconfig.errors import FrameError
from deeperradar.hwconfig.files import write_atomic

U8Array = npt.NDArray[np.uint8]

# A viridis-like ramp: (position, r, g, b), interpolated linearly.
_RAMP = np.array(
    [
        (0.00, 68, 1, 84),
        (0.25, 59, 82, 139),
        (0.50, 33, 145, 140),
        (0.75, 94, 201, 98),
        (1.00, 253, 231, 37),
    ],
    dtype=np.float64,
)


def _chunk(kind: bytes, data: bytes) -> bytes:
    body = kind + data
    return struct.pack(">I", len(data)) + body + struct.pack(">I", zlib.crc32(body))


def encode_png(image: U8Array) -> bytes:
    """PNG bytes of uint8 (H, W) grayscale or (H, W, 3) RGB."""
    if image.dtype != np.uint8 or image.ndim not in (2, 3):
        raise FrameError(f"expected uint8 (H, W) or (H, W, 3), got {image.dtype} {image.shape}")
    if image.ndim == 3 and image.shape[2] != 3:
        raise FrameError(f"an RGB image needs 3 channels, got {image.shape[2]}")
    h, w = image.shape[:2]
    color_type = 0 if image.ndim == 2 else 2
    rows = np.ascontiguousarray(image).reshape(h, -1)  # (H, W * channels)
    raw = np.concatenate([np.zeros((h, 1), np.uint8), rows], axis=1).tobytes()  # filter 0
    header = struct.pack(">IIBBBBB", w, h, 8, color_type, 0, 0, 0)
    return (
        b"\x89PNG\r\n\x1a\n"
        + _chunk(b"IHDR", header)
        + _chunk(b"IDAT", zlib.compress(raw, 6))
        + _chunk(b"IEND", b"")
    )


def write_png(path: str | Path, image: U8Array) -> Path:
    """Write ``image`` as a PNG atomically (temporary file, then rename)."""
    path = Path(path)
    return write_atomic(path, encode_png(image))


def colormap(values: npt.NDArray[np.floating]) -> U8Array:
    """Map values in [0, 1] (clipped) to RGB uint8 (..., 3)."""
    v = np.clip(np.nan_to_num(values.astype(np.float64)), 0.0, 1.0)
    rgb = [np.interp(v, _RAMP[:, 0], _RAMP[:, c]) for c in (1, 2, 3)]
    return np.rint(np.stack(rgb, axis=-1)).astype(np.uint8)


def ra_image(
    ra: npt.NDArray[np.floating], dynamic_range_db: float = 40.0, min_px: int = 256
) -> U8Array:
    """RGB image (H, W, 3) of an RA map ``(n_angle, n_range)`` in dB below its peak.

    Rows are range (far at the top), columns azimuth (+fov on the left, as seen from above
    with x forward and y left); small maps are enlarged by pixel repetition.
    """
    if ra.ndim != 2:
        raise FrameError(f"expected an RA map (n_angle, n_range), got shape {ra.shape}")
    mag = np.abs(ra.astype(np.float64))
    db = 20.0 * np.log10(mag / max(float(mag.max()), 1e-30) + 1e-12)  # (A, R), <= 0
    scaled = 1.0 + db / dynamic_range_db  # 0 at -dynamic range, 1 at the peak
    view = scaled.T[::-1, ::-1]  # (R, A): far range on top, +azimuth on the left
    rep = max(1, -(-min_px // min(view.shape)))
    big = np.repeat(np.repeat(view, rep, axis=0), rep, axis=1)
    return colormap(big)
