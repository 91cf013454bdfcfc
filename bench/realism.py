"""Realism report of the simulated radar: the clean and highway (earlier) settings against the
realistic one, and the measured consequence of each physical effect.

Per profile and preset, on ``--frames-mini`` / ``--frames-radial`` test frames (seed 0,
radar only), per range band of the box centre (0-20 ... 80-100 m), medians over cars of:
the car's SNR against thermal noise, against the map floor with the cars removed (local,
+-5 m in range) and its margin over the strongest non-car return within 5 m; the detection
rate of a fixed ordered-statistic CFAR on the RA map. Beside them the link budget: the
per-sample SNR of a 10 dBsm car at the band's centre and that SNR carried to the map with
the chain's point-target gain, measured once on a lone target. Also the fall of car power
per range doubling (fit over cars beyond 15 m, all and unoccluded only), the share of cars
behind another car and the detection rate of the others, the fraction of map cells above
the noise (of the whole map, and per band without the cars) and the CFAR false alarms per
frame; and the time per mini sample (all modalities) for the code before this work
(``--baseline``, run from ``git archive``), the default scenes before the varied scenes
and the new physics (``--before``), and the three presets, interleaved in one run, and
how closely the clean preset reproduces the baseline's RA maps.
The physics section (``realism_physics``): ground-bounce fading vs range, the fluctuation
of a car's return with diffuse and with dominant scatterers, and power vs azimuth with the
element pattern, each on a lone car.

Writes bench/results/realism.{json,md}, docs/realism.png (one scene, clean vs realistic:
camera and RA map) and docs/realism_range.png (SNR and detection rate vs range).

Usage: python bench/realism.py [--frames-mini 40] [--frames-radial 8] [--timing-samples 20]
       [--physics-frames 200] [--baseline COMMIT] [--before COMMIT] [--out bench/results]
       [--docs docs]
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tarfile
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
from record import provenance, write_results

from deeperradar.hwconfig import load_profile
from deeperradar.hwconfig.profile import Profile
from deeperradar.training.data import SceneConfig, SyntheticDataset
from deeperradar.training.data.link_budget import LinkBudget, processing_gain_db
from deeperradar.training.data.realism import (
    BANDS_M,
    CfarConfig,
    car_metrics,
    false_alarms,
    frame_maps,
    map_metrics,
    point_target_gain_db,
)

sys.path.insert(0, str(Path(__file__).resolve().parent))
from realism_physics import markdown as physics_markdown  # noqa: E402
from realism_physics import measure as physics_measure  # noqa: E402

PRESETS = ("clean", "highway", "realistic")
REPO = Path(__file__).resolve().parents[1]
NOMINAL_CAR_DBSM = 10.0

# Times ds[i] over a range of indices in a fresh process; prints CPU and wall ms/sample.
_TIMER = """
import sys, time
{prelude}
from deeperradar.training.data import SceneConfig, SyntheticDataset
cfg = {config}
ds = SyntheticDataset("mini", "train", seed=0, size={n} + 1, config=cfg)
ds[{n}]
c0, w0 = time.process_time(), time.perf_counter()
for i in range({n}):
    ds[i]
print((time.process_time() - c0) / {n} * 1e3, (time.perf_counter() - w0) / {n} * 1e3)
"""
_BASELINE_PRELUDE = """
sys.meta_path = [f for f in sys.meta_path if "editable" not in getattr(f, "__module__", "")
                 and "editable" not in type(f).__module__]
sys.path.insert(0, {root!r})
"""


def measure(profile: Profile, preset: str, n_frames: int, seed: int) -> dict[str, Any]:
    """Per-band car metrics, slope, map fill and false alarms of one profile and preset."""
    cfg = SceneConfig.preset(preset, modalities=("radar",))
    ds = SyntheticDataset(profile, "test", seed=seed, size=n_frames, config=cfg)
    cfar = CfarConfig()
    rows: list[dict[str, float]] = []
    fill, fa, clutter = [], [], []
    for i in range(n_frames):
        maps = frame_maps(ds, i)
        rows += car_metrics(maps, profile, cfar)
        mm = map_metrics(maps, profile)
        fill.append(mm["frac_above_noise"])
        clutter.append(mm["clutter_by_band"])
        fa.append(false_alarms(maps, profile, cfar))
    r = np.array([x["range_m"] for x in rows])
    bands = []
    for k, (lo, hi) in enumerate(BANDS_M):
        sel = [x for x, rr in zip(rows, r, strict=True) if lo <= rr < hi]
        entry: dict[str, Any] = {"band_m": [lo, hi], "n_cars": len(sel)}
        for key in ("snr_thermal_db", "snr_floor_db", "margin_db"):
            entry[key] = float(np.median([x[key] for x in sel])) if sel else None
        entry["detection_rate"] = float(np.mean([x["detected"] for x in sel])) if sel else None
        entry["clutter_cells_above_noise"] = float(np.mean([c[k] for c in clutter]))
        seen = [x["detected"] for x in sel if x["occluded"] == 0]
        entry["occluded_share"] = float(np.mean([x["occluded"] for x in sel])) if sel else None
        entry["detection_rate_unoccluded"] = float(np.mean(seen)) if seen else None
        bands.append(entry)
    thermal = np.array([x["snr_thermal_db"] for x in rows])
    seen = np.array([x["occluded"] == 0 for x in rows])
    far = r > 15.0

    def slope(mask: np.ndarray) -> float | None:
        if mask.sum() < 3:
            return None
        return float(np.polyfit(np.log2(r[mask]), thermal[mask], 1)[0])

    return {
        "profile": profile.name,
        "preset": preset,
        "n_frames": n_frames,
        "n_cars": len(rows),
        "bands": bands,
        "db_per_range_doubling": slope(far),
        "db_per_range_doubling_unoccluded": slope(far & seen),
        "frac_cells_above_noise": float(np.mean(fill)),
        "cfar_false_alarms_per_frame": float(np.mean(fa)),
        "cars": rows,
    }


def link_budget(profile: Profile) -> dict[str, Any]:
    """The budget's numbers and, per band centre, the predicted per-sample and map SNR."""
    lb = LinkBudget()
    gain = point_target_gain_db(profile)
    centres = [(lo + hi) / 2 for lo, hi in BANDS_M]
    snr = [float(lb.snr_db(profile, c, 10 ** (NOMINAL_CAR_DBSM / 10))) for c in centres]
    return {
        "received_dbm_10m_10m2": float(lb.received_power_dbm(profile, 10.0, 10.0)),
        "noise_dbm_per_sample": lb.noise_power_dbm(profile),
        "snr_per_sample_10m_10m2_db": float(lb.snr_db(profile, 10.0, 10.0)),
        "processing_gain_db": processing_gain_db(profile),
        "point_target_map_gain_db": gain,
        "band_centres_m": centres,
        "car_snr_per_sample_db": snr,
        "car_snr_map_db": [s + gain for s in snr],
    }


def _run_timer(config: str, n: int, prelude: str = "") -> tuple[float, float]:
    code = _TIMER.format(prelude=prelude, config=config, n=n)
    env = {**os.environ, "OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1"}
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=900
    )
    if out.returncode != 0:
        raise RuntimeError(f"timing run failed: {out.stderr.strip().splitlines()[-1:]}")
    cpu, wall = (float(v) for v in out.stdout.split())
    return cpu, wall


def extract_baseline(commit: str, into: Path) -> str:
    """``git archive`` of the commit's hwconfig, runtime and training as ``into/deeperradar``;
    returns the prelude that makes a fresh interpreter import that tree."""
    root = into / "deeperradar"
    root.mkdir()
    tar_path = into / "base.tar"
    paths = ["hwconfig", "runtime", "training"]
    subprocess.run(["git", "archive", "-o", str(tar_path), commit, *paths], cwd=REPO, check=True)
    with tarfile.open(tar_path) as tar:
        tar.extractall(root, filter="data")
    return _BASELINE_PRELUDE.format(root=str(into))


def timing(
    n: int,
    rounds: int,
    prelude: str | None,
    baseline: str | None,
    before: tuple[str, str] | None = None,
) -> dict[str, Any]:
    """ms per mini sample (all modalities, 1 thread), each setting in its own process,
    interleaved over ``rounds``; the median round per setting. ``prelude`` imports the
    baseline tree (None: no baseline); ``before`` (commit, prelude): the default scenes of
    the code before the varied scenes and the new physics."""
    runs: dict[str, tuple[str, str]] = {
        "clean": ('SceneConfig.preset("clean")', ""),
        "highway": ('SceneConfig.preset("highway")', ""),
        "realistic": ("SceneConfig.preset('realistic')", ""),
    }
    if before is not None:
        runs = {"before": ("SceneConfig()", before[1]), **runs}
    if prelude is not None:
        runs = {"baseline": ("SceneConfig()", prelude), **runs}
    got: dict[str, list[tuple[float, float]]] = {k: [] for k in runs}
    for _ in range(rounds):
        for name, (config, pre) in runs.items():
            got[name].append(_run_timer(config, n, pre))
    return {
        name: {
            "cpu_ms": statistics.median(c for c, _ in v),
            "wall_ms": statistics.median(w for _, w in v),
            "rounds": [list(x) for x in v],
        }
        for name, v in got.items()
    } | {
        "samples_per_round": n,
        "baseline_commit": baseline,
        "before_commit": None if before is None else before[0],
    }


# Writes the baseline code's RA maps and boxes of a few mini test frames to an npz.
_BASELINE_MAPS = """
import sys
{prelude}
import numpy as np
from deeperradar.runtime.dsp import range_azimuth
from deeperradar.training.data import SceneConfig, SyntheticDataset
ds = SyntheticDataset("mini", "test", seed=0, size={n}, config=SceneConfig(modalities=("radar",)))
out = {{}}
for i in range({n}):
    s = ds[i]
    out[f"ra_{{i}}"], out[f"boxes_{{i}}"] = range_azimuth(s.adc, ds.profile), s.boxes
np.savez({path!r}, **out)
"""


def baseline_agreement(prelude: str, n: int, tmp: Path) -> dict[str, Any]:
    """How close the clean preset is to the baseline code on the same mini test frames: same
    boxes, and per frame the correlation of the RA maps and the median |difference| in dB."""
    from deeperradar.runtime.dsp import range_azimuth

    path = tmp / "baseline_maps.npz"
    code = _BASELINE_MAPS.format(prelude=prelude, n=n, path=str(path))
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env)
    if out.returncode != 0:
        raise RuntimeError(f"baseline maps failed: {out.stderr.strip().splitlines()[-1:]}")
    old = np.load(path)
    cfg = SceneConfig.preset("clean", modalities=("radar",))
    ds = SyntheticDataset("mini", "test", seed=0, size=n, config=cfg)
    frames = []
    for i in range(n):
        s = ds[i]
        new, ref = range_azimuth(s.adc, ds.profile), old[f"ra_{i}"]
        d_db = 20 * np.log10(np.maximum(new, 1e-3)) - 20 * np.log10(np.maximum(ref, 1e-3))
        frames.append(
            {
                "same_boxes": bool(np.array_equal(old[f"boxes_{i}"], s.boxes)),
                "corr": float(np.corrcoef(ref.ravel(), new.ravel())[0, 1]),
                "median_abs_db": float(np.median(np.abs(d_db))),
            }
        )
    return {
        "frames": frames,
        "all_same_boxes": all(f["same_boxes"] for f in frames),
        "min_corr": min(f["corr"] for f in frames),
        "max_median_abs_db": max(f["median_abs_db"] for f in frames),
    }


def _band_label(band: list[float]) -> str:
    return f"{band[0]:.0f}-{band[1]:.0f} m"


def _fmt(x: float | None, spec: str = ".1f") -> str:
    return "-" if x is None else format(x, spec)


def markdown(result: dict[str, Any]) -> str:
    lines = []
    for prof in result["profiles"]:
        lb = result["link_budget"][prof]
        lines += [
            f"### `{prof}` ({result['frames'][prof]} test frames per preset)",
            "",
            f"Link budget: {lb['received_dbm_10m_10m2']:.1f} dBm from 10 m^2 at 10 m, noise "
            f"{lb['noise_dbm_per_sample']:.1f} dBm per sample, per-sample SNR "
            f"{lb['snr_per_sample_10m_10m2_db']:.1f} dB; point-target gain to the map "
            f"{lb['point_target_map_gain_db']:.1f} dB (coherent gain "
            f"{lb['processing_gain_db']:.1f} dB).",
            "",
            "Each cell: " + " / ".join(PRESETS) + ".",
            "",
            "| band | cars | link budget: per sample / map dB | SNR vs thermal "
            "| vs floor w/o cars | margin over non-car ±5 m | CFAR detection "
            "| occluded share | CFAR detection, unoccluded | cells lit without cars |",
            "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
        ]
        runs = [result["runs"][prof][pr] for pr in PRESETS]
        clean, real = result["runs"][prof]["clean"], result["runs"][prof]["realistic"]

        def cell(k: int, key: str, spec: str = ".1f", runs: list[Any] = runs) -> str:
            return " / ".join(_fmt(r["bands"][k][key], spec) for r in runs)

        for k, band in enumerate(clean["bands"]):
            lit = " / ".join(f"{r['bands'][k]['clutter_cells_above_noise']:.0%}" for r in runs)
            lines.append(
                f"| {_band_label(band['band_m'])} | {cell(k, 'n_cars', 'd')} | "
                f"{lb['car_snr_per_sample_db'][k]:.1f} / {lb['car_snr_map_db'][k]:.1f} | "
                f"{cell(k, 'snr_thermal_db')} | {cell(k, 'snr_floor_db')} | "
                f"{cell(k, 'margin_db')} | {cell(k, 'detection_rate', '.2f')} | "
                f"{cell(k, 'occluded_share', '.2f')} | "
                f"{cell(k, 'detection_rate_unoccluded', '.2f')} | {lit} |"
            )
        hw = result["runs"][prof]["highway"]
        lines += [
            "",
            f"Car power per range doubling (cars > 15 m): clean "
            f"{_fmt(clean['db_per_range_doubling'])} dB, highway "
            f"{_fmt(hw['db_per_range_doubling'])} dB, realistic "
            f"{_fmt(real['db_per_range_doubling'])} dB (unoccluded cars only: "
            f"{_fmt(clean['db_per_range_doubling_unoccluded'])} / "
            f"{_fmt(hw['db_per_range_doubling_unoccluded'])} / "
            f"{_fmt(real['db_per_range_doubling_unoccluded'])} dB; R^-4 gives -12.0). "
            f"Map cells above noise: {clean['frac_cells_above_noise']:.0%} / "
            f"{hw['frac_cells_above_noise']:.0%} / "
            f"{real['frac_cells_above_noise']:.0%}; CFAR false alarms per frame: "
            f"{clean['cfar_false_alarms_per_frame']:.0f} / "
            f"{hw['cfar_false_alarms_per_frame']:.0f} / "
            f"{real['cfar_false_alarms_per_frame']:.0f}.",
            "",
        ]
    t = result["timing"]
    rows = [k for k in ("baseline", "before", "clean", "highway", "realistic") if k in t]
    lines += [
        f"Time per `mini` sample (radar + camera + LiDAR, 1 thread, median of "
        f"{len(t[rows[0]]['rounds'])} interleaved rounds of {t['samples_per_round']} samples; "
        f"baseline = commit {t['baseline_commit']}; before = the default scenes of commit "
        f"{t.get('before_commit')}, before the varied scenes and the new physics; the three "
        "presets also compute the ignore flags, which neither of those does):",
        "",
        "| code / preset | CPU ms | wall ms | vs baseline (CPU) |",
        "|---|---:|---:|---:|",
    ]
    base = t["baseline"]["cpu_ms"] if "baseline" in t else None
    for k in rows:
        ratio = "-" if base is None else f"{t[k]['cpu_ms'] / base:.2f}x"
        lines.append(f"| {k} | {t[k]['cpu_ms']:.1f} | {t[k]['wall_ms']:.1f} | {ratio} |")
    agree = result.get("clean_vs_baseline")
    if agree is not None:
        lines += [
            "",
            f"The clean preset against the baseline code on the same {len(agree['frames'])} "
            f"mini test frames: same boxes: {agree['all_same_boxes']}; RA-map correlation >= "
            f"{agree['min_corr']:.4f}; median |difference| per frame <= "
            f"{agree['max_median_abs_db']:.2f} dB.",
        ]
    if "physics" in result:
        lines += ["", *physics_markdown(result["physics"])]
    return "\n".join(lines) + "\n"


def plot_scene(path: Path, index: int) -> None:
    """One mini test scene under both presets: camera image and RA map (dB) with boxes."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from deeperradar.runtime.dsp import range_azimuth

    p = load_profile("mini")
    fig, axes = plt.subplots(2, len(PRESETS), figsize=(6 * len(PRESETS), 9))
    ext = [float(np.degrees(p.angles[-1])), float(np.degrees(p.angles[0])), 0.0, p.max_range_m]
    for col, preset in enumerate(PRESETS):
        ds = SyntheticDataset(p, "test", seed=0, size=index + 1, config=SceneConfig.preset(preset))
        s = ds[index]
        axes[0, col].imshow(s.image)
        axes[0, col].set_title(f"{preset}: camera")
        axes[0, col].axis("off")
        db = 20 * np.log10(np.maximum(range_azimuth(s.adc, p), 1e-3)).T  # (n_range, n_angle)
        im = axes[1, col].imshow(
            db[:, ::-1], origin="lower", aspect="auto", extent=ext, vmin=0, vmax=90, cmap="viridis"
        )
        az = np.degrees(np.arctan2(s.boxes[:, 1], s.boxes[:, 0]))
        axes[1, col].scatter(
            az,
            np.hypot(s.boxes[:, 0], s.boxes[:, 1]),
            s=60,
            facecolors="none",
            edgecolors="r",
            label="cars (labels)",
        )
        axes[1, col].set_xlim(ext[0], ext[1])
        axes[1, col].set_xlabel("azimuth (deg, left +)")
        axes[1, col].set_ylabel("range (m)")
        axes[1, col].set_title(f"{preset}: RA map, 16 Rx (dB re 1 count)")
        axes[1, col].legend(loc="upper right", fontsize=8)
        fig.colorbar(im, ax=axes[1, col], shrink=0.8)
    fig.suptitle(
        f"mini test frame {index}, seed 0: clean and highway share the moving traffic "
        "(highway adds parked cars, rails, poles, signs, buildings); realistic is a varied scene"
    )
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def plot_range(path: Path, result: dict[str, Any]) -> None:
    """Car SNR against thermal noise (with the link budget) and CFAR detection vs range."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, len(result["profiles"]), figsize=(6 * len(result["profiles"]), 8))
    axes = np.asarray(axes).reshape(2, -1)
    for col, prof in enumerate(result["profiles"]):
        lb = result["link_budget"][prof]
        for preset, colour in zip(PRESETS, ("tab:blue", "tab:green", "tab:orange"), strict=True):
            run = result["runs"][prof][preset]
            r = [c["range_m"] for c in run["cars"]]
            axes[0, col].scatter(
                r,
                [c["snr_thermal_db"] for c in run["cars"]],
                s=8,
                color=colour,
                alpha=0.5,
                label=f"{preset}: cars",
            )
            centres = [(b["band_m"][0] + b["band_m"][1]) / 2 for b in run["bands"]]
            axes[1, col].plot(
                centres,
                [b["detection_rate"] for b in run["bands"]],
                "o-",
                color=colour,
                label=preset,
            )
        axes[0, col].plot(
            lb["band_centres_m"], lb["car_snr_map_db"], "k--", label="link budget, 10 dBsm car"
        )
        axes[0, col].set_ylabel("car SNR vs thermal noise on the RA map (dB)")
        axes[0, col].set_title(f"{prof}")
        axes[0, col].legend(fontsize=8)
        axes[1, col].set_ylim(0, 1.05)
        axes[1, col].set_xlabel("range of the box centre (m)")
        axes[1, col].set_ylabel("OS-CFAR detection rate")
        axes[1, col].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames-mini", type=int, default=40)
    ap.add_argument("--frames-radial", type=int, default=8)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--timing-samples", type=int, default=20)
    ap.add_argument("--physics-frames", type=int, default=200)
    ap.add_argument("--timing-rounds", type=int, default=3)
    ap.add_argument("--baseline", default="0ba74a0", help="a commit before the realism work")
    ap.add_argument(
        "--before", default="300d7b6", help="a commit before the varied scenes and new physics"
    )
    ap.add_argument("--scene-index", type=int, default=6)
    ap.add_argument("--out", type=Path, default=REPO / "bench" / "results")
    ap.add_argument("--docs", type=Path, default=REPO / "docs")
    args = ap.parse_args()
    t0 = time.perf_counter()
    frames = {"mini": args.frames_mini, "radial": args.frames_radial}
    profiles = [k for k, v in frames.items() if v > 0]
    result: dict[str, Any] = {
        "provenance": provenance(threads=1),
        "load_average": [round(v, 2) for v in os.getloadavg()],
        "frames": frames,
        "profiles": profiles,
        "cfar": vars(CfarConfig()),
        "link_budget": {},
        "runs": {},
    }
    for name in profiles:
        p = load_profile(name)
        result["link_budget"][name] = link_budget(p)
        result["runs"][name] = {pr: measure(p, pr, frames[name], args.seed) for pr in PRESETS}
    result["physics"] = physics_measure(load_profile("mini"), args.physics_frames)
    with tempfile.TemporaryDirectory() as tmp, tempfile.TemporaryDirectory() as tmp2:
        prelude = extract_baseline(args.baseline, Path(tmp)) if args.baseline else None
        before = (args.before, extract_baseline(args.before, Path(tmp2))) if args.before else None
        result["timing"] = timing(
            args.timing_samples, args.timing_rounds, prelude, args.baseline or None, before
        )
        if prelude is not None:
            result["clean_vs_baseline"] = baseline_agreement(prelude, 8, Path(tmp))
    result["seconds"] = time.perf_counter() - t0
    md = markdown(result)
    write_results("realism", result, md, args.out)
    args.docs.mkdir(parents=True, exist_ok=True)
    plot_scene(args.docs / "realism.png", args.scene_index)
    plot_range(args.docs / "realism_range.png", result)
    print(md)


if __name__ == "__main__":
    main()
