"""``deeperradar-sim``: write simulated frames and a picture of each (camera, RA maps, LiDAR).

Each frame becomes ``frame_XXXX.npz`` (``adc`` int16 I/Q (n_chirp, n_sample, 16, 2) exactly
as the radar sends it, ``image``, ``lidar_points``, ``lidar_grid``, ``boxes``, ``velocity``)
and ``frame_XXXX.png``: the camera image with the projected 3D boxes, RA maps of the full
16-Rx array and of 7- and 5-Rx subsets (as in the paper's Fig. 2), and a LiDAR bird's-eye
view with the boxes.
"""

from __future__ import annotations

import argparse
import logging
from dataclasses import replace
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from deeperradar.hwconfig.adc import quantize
from deeperradar.hwconfig.cli_common import OneLineParser, add_version_flag, fail, guarded
from deeperradar.hwconfig.geometry import validate_rx
from deeperradar.hwconfig.profile import DEFAULT_PROFILE, Profile, load_profile, shipped_profiles
from deeperradar.training.choices import CONDITIONS

if TYPE_CHECKING:  # the simulator (scipy) is imported after the flags are parsed
    from deeperradar.training.data.camera import CameraConfig
    from deeperradar.training.data.synthetic import Sample

PROG = "deeperradar-sim"

log = logging.getLogger("deeperradar.sim")

# Rx subsets for the comparison, chosen to keep the array's full aperture (Rx 12 at 0 and
# Rx 7 at 53 half-wavelengths) and spread the rest over all four chips.
RX_SUBSETS: dict[str, list[int]] = {
    "16 Rx": list(range(16)),
    "7 Rx": [0, 3, 4, 7, 8, 12, 15],
    "5 Rx": [1, 7, 11, 12, 15],
}
_BOX_EDGES = [(0, 1), (1, 2), (2, 3), (3, 0), (4, 5), (5, 6), (6, 7), (7, 4)] + [
    (i, i + 4) for i in range(4)
]
_DYNAMIC_RANGE_DB = 30.0


def _parse_args(argv: list[str] | None) -> argparse.Namespace:
    ap = OneLineParser(prog=PROG, description=__doc__.splitlines()[0])
    add_version_flag(ap)
    ap.add_argument(
        "--profile",
        default=DEFAULT_PROFILE,
        help=f"radar profile: {shipped_profiles()} or a TOML path",
    )
    ap.add_argument("--n-frames", type=int, default=4, help="frames to write (default 4)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--split", choices=("train", "val", "test"), default="train")
    ap.add_argument("--start", type=int, default=0, help="index of the first frame")
    ap.add_argument("--out", type=Path, required=True, help="output directory")
    ap.add_argument(
        "--radial-labels",
        type=Path,
        default=None,
        help="draw layouts from this RADIal label CSV (EchoFusion's radial_bbox_labels.csv)",
    )
    ap.add_argument("--fog", type=float, default=0.0, help="fog in [0, 1] (default 0: clear)")
    ap.add_argument(
        "--condition",
        choices=CONDITIONS,
        default=argparse.SUPPRESS,  # the scene config owns the default
        help="named weather, road and light (default clear; its fog replaces --fog)",
    )
    ap.add_argument("--no-png", action="store_true", help="write the npz files only")
    ap.add_argument("-v", "--verbose", action="store_true")
    args = ap.parse_args(argv)
    if args.n_frames < 1:
        ap.error("--n-frames must be >= 1")
    if not 0.0 <= args.fog <= 1.0:
        ap.error("--fog must be in [0, 1]")
    return args


def _db(ra: np.ndarray) -> np.ndarray:
    db = 20.0 * np.log10(np.maximum(ra, 1e-6))
    out: np.ndarray = np.clip(db, db.max() - _DYNAMIC_RANGE_DB, None)
    return out


def plot_frame(
    sample: Sample, profile: Profile, camera: CameraConfig, path: Path, title: str
) -> None:
    """Save the three-panel picture of one sample (camera, RA maps, LiDAR BEV) to ``path``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Polygon

    from deeperradar.runtime.dsp import range_azimuth
    from deeperradar.training.data.boxes import box_corners
    from deeperradar.training.data.camera import project_boxes

    colours = plt.get_cmap("tab10")
    fig = plt.figure(figsize=(15, 8.4), dpi=100)
    grid = fig.add_gridspec(2, 3, height_ratios=[1.0, 1.25], hspace=0.32, wspace=0.22)

    ax = fig.add_subplot(grid[0, :2])
    ax.imshow(sample.image, interpolation="nearest")
    uv, in_front = project_boxes(sample.boxes, camera)  # (M, 8, 2)
    for m in np.nonzero(in_front)[0]:
        for a, b in _BOX_EDGES:
            ax.plot(uv[m, [a, b], 0], uv[m, [a, b], 1], color=colours(m % 10), lw=1.4)
    ax.set_xlim(0, camera.width)
    ax.set_ylim(camera.height, 0)
    ax.set_title("camera + projected 3D boxes")
    ax.axis("off")

    ax = fig.add_subplot(grid[0, 2])
    pts = sample.lidar_points
    high = pts[:, 2] > -0.45  # above the ground: cars (bigger, on top of the box outlines)
    ax.scatter(pts[~high, 1], pts[~high, 0], s=0.2, c="0.65", lw=0)
    ax.scatter(pts[high, 1], pts[high, 0], s=2.5, c="k", lw=0, zorder=3)
    for n, corners in enumerate(box_corners(sample.boxes)):
        ax.add_patch(Polygon(corners[:4, [1, 0]], fill=False, ec=colours(n % 10), lw=0.9, zorder=2))
    ax.set_xlim(25, -25)
    ax.set_ylim(0, profile.max_range_m)
    ax.set_aspect("equal")
    ax.set_xlabel("y (m, left +)")
    ax.set_ylabel("x (m)")
    ax.set_title("LiDAR bird's-eye view + boxes")

    az_deg = np.degrees(profile.angles)
    # Box footprints in (azimuth, range): edges densified so they bend like the polar grid.
    foot = box_corners(sample.boxes)[:, [0, 1, 2, 3, 0], :2]  # (M, 5, 2)
    t = np.linspace(0.0, 1.0, 8)[None, None, :, None]
    dense = (foot[:, :-1, None] * (1 - t) + foot[:, 1:, None] * t).reshape(len(foot), -1, 2)
    foot_az = np.degrees(np.arctan2(dense[..., 1], dense[..., 0]))  # (M, 32)
    foot_r = np.hypot(dense[..., 0], dense[..., 1])
    for k, (name, rx) in enumerate(RX_SUBSETS.items()):
        rx = validate_rx(profile, rx)
        ra = range_azimuth(sample.adc[..., rx], profile, rx)  # (n_angle, n_range)
        ax = fig.add_subplot(grid[1, k])
        mesh = ax.pcolormesh(az_deg, profile.range_bins, _db(ra).T, shading="nearest", cmap="magma")
        fig.colorbar(mesh, ax=ax, label="RA power (dB re one ADC count)", shrink=0.8)
        for n in range(len(foot_az)):
            ax.plot(foot_az[n], foot_r[n], color=colours(n % 10), lw=1.0)
        ax.set_xlim(az_deg[-1], az_deg[0])  # left (+azimuth) on the left, like the camera
        ax.set_xlabel("azimuth (deg, left +)")
        if k == 0:
            ax.set_ylabel("range (m)")
        label = "all" if len(rx) == profile.n_rx else ",".join(map(str, rx))
        ax.set_title(f"RA map, {name} ({label})")
    fig.suptitle(title)
    fig.savefig(path, bbox_inches="tight")
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    args = _parse_args(argv)
    logging.basicConfig(
        level=logging.INFO if args.verbose else logging.WARNING, format="%(message)s"
    )
    return guarded(PROG, lambda: _simulate(args))


def _simulate(args: argparse.Namespace) -> int:
    from deeperradar.training.data.conditions import condition
    from deeperradar.training.data.synthetic import SceneConfig, SyntheticDataset
    from deeperradar.training.data.weather import Weather

    if not args.no_png:
        import matplotlib  # noqa: F401  (the [train] extra: refuse before any frame is written)

    try:
        profile = load_profile(args.profile)
        config = SceneConfig(
            weather=Weather(fog=args.fog),
            use_radial_labels=args.radial_labels is not None,
            radial_labels_path=None if args.radial_labels is None else str(args.radial_labels),
        )
        if hasattr(args, "condition"):  # absent: the scene config's default (clear)
            config = replace(config, condition=condition(args.condition))
        ds = SyntheticDataset(profile, args.split, seed=args.seed, config=config)
        stop = args.start + args.n_frames
        if stop > len(ds):
            return fail(PROG, f"split {args.split!r} has {len(ds)} frames, asked for up to {stop}")
        args.out.mkdir(parents=True, exist_ok=True)
        for i in range(args.start, stop):
            s = ds[i]
            stem = args.out / f"frame_{i:04d}"
            np.savez_compressed(
                stem.with_suffix(".npz"),
                adc=quantize(s.adc, profile),
                image=s.image,
                lidar_points=s.lidar_points,
                lidar_grid=s.lidar_grid,
                boxes=s.boxes,
                velocity=s.velocity,
                profile=profile.name,
                profile_hash=profile.hash,
                source_frame=s.source_frame,
            )
            if not args.no_png:
                src = f", RADIal frame {s.source_frame}" if s.source_frame >= 0 else ""
                title = (
                    f"profile {profile.name}, {args.split} #{i} (seed {args.seed}{src}), "
                    f"{len(s.boxes)} cars, fog {args.fog:g}, {config.condition.name}"
                )
                plot_frame(s, profile, config.camera, stem.with_suffix(".png"), title)
            print(f"{stem}.npz: {len(s.boxes)} boxes, {len(s.lidar_points)} LiDAR points")
    except (OSError, ValueError) as err:  # project errors are ValueErrors too
        return fail(PROG, err)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
