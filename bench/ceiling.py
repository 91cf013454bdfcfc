"""Localisation ceiling of the radar alone: how many cars an oracle-association localiser
places at IoU >= 0.5, per range band, for the full array and for Rx subsets.

The localiser is told which car it looks for (oracle association) and its true size,
heading and height; from the radar it takes only the car's place. In the RA map of the
chosen receivers (beamformed with the radar's calibrated steering, noise, clutter and
ghosts present) it takes the strongest cell inside the car's footprint grown by 1.5 m in
range and 2 degrees in azimuth, refines range and azimuth by a parabola through the
neighbours, and takes that point for the car's point nearest the radar (the radar sees the
near side), corrected along the line of sight by a fixed depth (the median offset between
the peak and that near point over the full array's cars of the scene set); the box of
known size and heading is placed behind it and scored by its BEV IoU with the
truth (z and h are the truth's, so 3D IoU = BEV IoU). A second localiser snaps the
estimated lateral position to the nearest centre of a 3.5 m lane grid (the prior the
earlier scenes handed out; the radar on a lane centre).

Layouts: the full 16-Rx array; for n_R 3, 5, 7 the 9 heuristic layouts of
``training.mimo.heuristic_pool`` (mean, min and max over them) and the learned layouts
recorded by earlier runs in docs/results/detect/results.json (mode ``learned``; there are
none at n_R 5). Scene sets: the default (varied) scenes and the earlier ``highway``
preset, ``--frames`` mini test frames each (seed 0). Also the share of cars that no sensor
could observe (``Sample.ignore``) per band, and the ceiling over the observable cars.

Writes bench/results/ceiling.{json,md}.

Usage: python bench/ceiling.py [--frames 200] [--out bench/results]
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path
from typing import Any

import numpy as np
from record import provenance, write_results

from deeperradar.hwconfig import load_profile
from deeperradar.hwconfig.profile import Profile
from deeperradar.runtime.dsp import range_azimuth
from deeperradar.training.data import SceneConfig, SyntheticDataset
from deeperradar.training.data.boxes import box_corners
from deeperradar.training.eval.boxes3d import iou_pairs
from deeperradar.training.mimo import heuristic_pool

REPO = Path(__file__).resolve().parents[1]
BANDS = {"0_50": (0.0, 50.0), "50_100": (50.0, 100.0)}
N_RX_SUBSETS = (3, 5, 7)
GRID_M = 3.5
SCENE_SETS = {"new (default, varied)": "realistic", "old (highway preset)": "highway"}


def learned_layouts(path: Path) -> dict[int, list[list[int]]]:
    """The Rx subsets of the runs recorded with mode "learned", by n_R."""
    if not path.is_file():
        return {}
    runs = json.loads(path.read_text()).get("runs", {})
    out: dict[int, list[list[int]]] = {}
    for run in runs.values():
        mimo = run.get("mimo", {})
        if mimo.get("mode") == "learned":
            out.setdefault(len(mimo["rx"]), []).append(sorted(mimo["rx"]))
    return out


def _parabola(v: np.ndarray, i: int) -> float:
    """Sub-cell offset of the peak at ``i`` of ``v`` (log magnitudes), in cells."""
    if i <= 0 or i >= len(v) - 1:
        return 0.0
    a, b, c = v[i - 1], v[i], v[i + 1]
    den = a - 2 * b + c
    return float(np.clip(0.5 * (a - c) / den, -0.5, 0.5)) if den < 0 else 0.0


def peak_positions(ra: np.ndarray, boxes: np.ndarray, profile: Profile) -> np.ndarray:
    """Per box (M,), the (range, azimuth) of the strongest RA cell in its grown footprint."""
    rng_bins, ang = profile.range_bins, profile.angles
    step_r = float(rng_bins[1] - rng_bins[0])
    log_ra = np.log(np.maximum(ra, 1e-9))  # (A, R)
    out = np.full((len(boxes), 2), np.nan)
    for m, corners in enumerate(box_corners(boxes)[:, :4, :2]):
        r = np.hypot(corners[:, 0], corners[:, 1])
        az = np.arctan2(corners[:, 1], corners[:, 0])
        in_r = (rng_bins >= r.min() - 1.5) & (rng_bins <= r.max() + 1.5)
        in_a = (ang >= az.min() - np.radians(2.0)) & (ang <= az.max() + np.radians(2.0))
        if not in_r.any() or not in_a.any():
            continue
        window = np.where(in_a[:, None] & in_r[None, :], log_ra, -np.inf)
        ai, ri = np.unravel_index(int(np.argmax(window)), window.shape)
        dr = _parabola(log_ra[ai, :], int(ri))
        da = _parabola(log_ra[:, ri], int(ai))
        a_lo, a_hi = ang[max(ai - 1, 0)], ang[min(ai + 1, len(ang) - 1)]
        step_a = float(a_hi - a_lo) / max(min(ai + 1, len(ang) - 1) - max(ai - 1, 0), 1)
        out[m] = [rng_bins[ri] + dr * step_r, ang[ai] + da * step_a]
    return out


def frame_peaks(
    ds: SyntheticDataset, index: int, layouts: dict[str, list[int]]
) -> tuple[np.ndarray, np.ndarray, dict[str, np.ndarray]]:
    """Boxes (M, 7), ignore flags (M,) and, per layout, the peaks (M, 2) of one frame."""
    s = ds[index]
    boxes = s.boxes.astype(np.float64)
    ignore = np.zeros(len(boxes), bool) if s.ignore is None else s.ignore
    peaks = {}
    for name, rx in layouts.items():
        ra = range_azimuth(
            np.ascontiguousarray(s.adc[..., rx]),
            ds.profile,
            rx=rx,
            steering=ds.calibrated_steering(rx),
        )
        peaks[name] = peak_positions(ra, boxes, ds.profile)
    return boxes, ignore, peaks


def nearest_point(boxes: np.ndarray) -> np.ndarray:
    """The point of each box's footprint nearest the radar, (M, 2)."""
    c, s = np.cos(boxes[:, 6]), np.sin(boxes[:, 6])
    # The origin in each box's frame, clamped into the footprint, back to the radar frame.
    lx = np.clip(-(c * boxes[:, 0] + s * boxes[:, 1]), -boxes[:, 4] / 2, boxes[:, 4] / 2)
    ly = np.clip(-(-s * boxes[:, 0] + c * boxes[:, 1]), -boxes[:, 3] / 2, boxes[:, 3] / 2)
    return np.stack([boxes[:, 0] + c * lx - s * ly, boxes[:, 1] + s * lx + c * ly], axis=1)


def hits(boxes: np.ndarray, peaks: np.ndarray, depth: float, snap: bool) -> np.ndarray:
    """Per box (M,), whether the localised box has BEV IoU >= 0.5 with the truth: the
    peak is taken for the box's nearest point (moved ``depth`` further along the line of
    sight), and the box (known size and heading) placed behind it."""
    ok = np.isfinite(peaks[:, 0])
    r, az = peaks[:, 0] + depth, peaks[:, 1]
    offset = boxes[:, :2] - nearest_point(boxes)  # (M, 2) from the near point to the centre
    est = boxes.copy()
    est[:, 0] = r * np.cos(az) + offset[:, 0]
    est[:, 1] = r * np.sin(az) + offset[:, 1]
    if snap:
        est[:, 1] = GRID_M * np.round(est[:, 1] / GRID_M)
    est[~ok, :2] = boxes[~ok, :2] + 1e3  # nothing found: nowhere near
    bev, _ = iou_pairs(est, boxes)
    out: np.ndarray = bev >= 0.5
    return out


def layout_set(profile: Profile, learned: dict[int, list[list[int]]]) -> dict[str, list[int]]:
    """Every layout measured, by name: full, heuristic n_R-k, learned n_R-k."""
    out = {"full": list(range(profile.n_rx))}
    for n in N_RX_SUBSETS:
        for k, lay in enumerate(heuristic_pool(profile.rx_az, n)):
            out[f"heuristic {n}/{k}"] = list(lay)
        for k, lay in enumerate(learned.get(n, [])):
            out[f"learned {n}/{k}"] = lay
    return out


def measure(preset: str, n_frames: int, layouts: dict[str, list[int]]) -> dict[str, Any]:
    """Per layout and band, the ceiling (all cars and observable cars) of one scene set."""
    cfg = SceneConfig.preset(preset, modalities=("radar",))
    ds = SyntheticDataset("mini", "test", seed=0, size=n_frames, config=cfg)
    all_boxes, all_ignore = [], []
    all_peaks: dict[str, list[np.ndarray]] = {k: [] for k in layouts}
    for i in range(n_frames):
        boxes, ignore, peaks = frame_peaks(ds, i, layouts)
        all_boxes.append(boxes)
        all_ignore.append(ignore)
        for k, v in peaks.items():
            all_peaks[k].append(v)
    boxes = np.concatenate(all_boxes)
    ignore = np.concatenate(all_ignore)
    rng = np.linalg.norm(boxes[:, :3], axis=1)
    full = np.concatenate(all_peaks["full"])
    near = nearest_point(boxes)
    depth = float(np.nanmedian(np.hypot(near[:, 0], near[:, 1]) - full[:, 0]))
    result: dict[str, Any] = {"preset": preset, "n_frames": n_frames, "depth_m": depth}
    bands = {}
    for name, (lo, hi) in BANDS.items():
        sel = (rng >= lo) & (rng < hi)
        bands[name] = {"n_cars": int(sel.sum()), "n_ignored": int((sel & ignore).sum())}
    result["bands"] = bands
    per_layout: dict[str, Any] = {}
    for name in layouts:
        p = np.concatenate(all_peaks[name])
        entry = {}
        for snap in (False, True):
            h = hits(boxes, p, depth, snap)
            for band, (lo, hi) in BANDS.items():
                sel = (rng >= lo) & (rng < hi)
                key = f"{band}{'_grid' if snap else ''}"
                entry[key] = float(h[sel].mean()) if sel.any() else None
                seen = sel & ~ignore
                entry[f"{key}_observable"] = float(h[seen].mean()) if seen.any() else None
        per_layout[name] = entry
    result["layouts"] = per_layout
    return result


def summary_rows(run: dict[str, Any]) -> dict[str, dict[str, Any]]:
    """Per row (full, heuristic n, learned n): mean / min / max over its layouts, per key."""
    groups: dict[str, list[dict[str, Any]]] = {}
    for name, entry in run["layouts"].items():
        groups.setdefault(name.split("/")[0], []).append(entry)
    out: dict[str, dict[str, Any]] = {}
    for row, entries in groups.items():
        out[row] = {"n_layouts": len(entries)}
        for key in entries[0]:
            vals = [e[key] for e in entries if e[key] is not None]
            out[row][key] = (
                {"mean": float(np.mean(vals)), "min": float(min(vals)), "max": float(max(vals))}
                if vals
                else None
            )
    return out


def _cell(v: dict[str, float] | None, spread: bool) -> str:
    if v is None:
        return "-"
    s = f"{100 * v['mean']:.1f}"
    return s + (f" [{100 * v['min']:.0f}-{100 * v['max']:.0f}]" if spread else "")


def markdown(result: dict[str, Any]) -> str:
    """The ceiling tables, one per scene set."""
    lines = [
        "# Localisation ceiling of the radar alone (oracle association)",
        "",
        f"`python bench/ceiling.py --frames {result['frames']}` at commit "
        f"`{str(result['provenance'].get('commit'))[:10]}`: share of cars (%) an oracle-"
        "association radar-only localiser places at BEV IoU >= 0.5, `mini` test frames, "
        "seed 0. Heuristic rows: mean [min-max] over the 9 layouts of the pool; learned "
        "rows: mean [min-max] over the layouts recorded by earlier runs "
        f"({result['learned_source']}). {result['learned_note']}",
        "",
    ]
    for title, run in result["runs"].items():
        rows = summary_rows(run)
        b = run["bands"]
        lines += [
            f"## {title} scenes ({run['n_frames']} frames; depth offset {run['depth_m']:.2f} m)",
            "",
            f"Cars: 0-50 m {b['0_50']['n_cars']} ({b['0_50']['n_ignored']} unobservable, "
            f"ignored), 50-100 m {b['50_100']['n_cars']} ({b['50_100']['n_ignored']} ignored).",
            "",
            "| layout | n | 0-50 m | 50-100 m | 0-50 m observable | 50-100 m observable "
            "| 0-50 m + grid prior | 50-100 m + grid prior |",
            "|---|---|---|---|---|---|---|---|",
        ]
        for row, v in rows.items():
            spread = v["n_layouts"] > 1
            lines.append(
                f"| {row} | {v['n_layouts']} | {_cell(v['0_50'], spread)} | "
                f"{_cell(v['50_100'], spread)} | {_cell(v['0_50_observable'], spread)} | "
                f"{_cell(v['50_100_observable'], spread)} | {_cell(v['0_50_grid'], spread)} | "
                f"{_cell(v['50_100_grid'], spread)} |"
            )
        lines.append("")
    lines.append(
        f"Machine load average at the start: {result['load_average']}; {result['seconds']:.0f} s."
    )
    return "\n".join(lines) + "\n"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=200)
    ap.add_argument("--out", type=Path, default=REPO / "bench" / "results")
    ap.add_argument(
        "--learned", type=Path, default=REPO / "docs" / "results" / "detect" / "results.json"
    )
    args = ap.parse_args()
    t0 = time.perf_counter()
    load = [round(v, 2) for v in os.getloadavg()]
    profile = load_profile("mini")
    learned = learned_layouts(args.learned)
    missing = [n for n in N_RX_SUBSETS if n not in learned]
    note = (
        f"No learned layout is recorded at n_R {', '.join(map(str, missing))}." if missing else ""
    )
    layouts = layout_set(profile, learned)
    result: dict[str, Any] = {
        "provenance": provenance(threads=1),
        "load_average": load,
        "frames": args.frames,
        "learned_source": str(args.learned.relative_to(REPO))
        if args.learned.is_relative_to(REPO)
        else str(args.learned),
        "learned_note": note,
        "layouts": layouts,
        "runs": {t: measure(p, args.frames, layouts) for t, p in SCENE_SETS.items()},
    }
    result["seconds"] = time.perf_counter() - t0
    md = markdown(result)
    write_results("ceiling", result, md, args.out)
    print(md)


if __name__ == "__main__":
    main()
