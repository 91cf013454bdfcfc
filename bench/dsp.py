"""Benchmark of the numpy reference DSP chain: ADC -> RA map on one profile, per n_R.

Prints a Markdown table and writes bench/results/dsp.json and bench/results/dsp.md.
Measures, per n_R: ms per frame (median of the repeats) for each stage (range FFT,
Doppler FFT, DDM decode, beamforming incl. |y| and the mean) and in total, beside the
baseline -- the chain of commit ``bench/baseline.BASELINE_COMMIT`` (before the (Doppler,
range, Rx) layout), loaded from git and timed frame by frame in turn with the current one on
the same frames, same threads (``--threads``, default 1: FFT workers and BLAS); the
beamforming FLOP rate (a complex MAC = 8 real FLOPs: 8 * n_angle * D * n_range *
n_cand), both for the whole stage and for its matmul alone, against a float32 matmul
peak measured in the same run; and the `gap` vs `full` methods side by side (speed, and
sharpness of a point target: peak-to-mean and the 3 dB width in angle bins).

Usage: python bench/dsp.py [--profile radial] [--repeats 7] [--threads 1] [--out bench/results]
       python bench/dsp.py --baseline 31441bc --tag 31441bc   # beside another commit's chain,
                                                              # written as dsp_31441bc.{json,md}
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import time
from collections.abc import Callable
from pathlib import Path
from types import ModuleType
from typing import Any

import numpy as np
from baseline import BASELINE_COMMIT, load_old_package
from record import provenance, write_results
from threadpoolctl import threadpool_limits

from deeperradar.hwconfig import load_profile
from deeperradar.hwconfig.physics import Scatterers, simulate_adc
from deeperradar.hwconfig.profile import Profile
from deeperradar.runtime.dsp import FFT_BACKEND, range_azimuth, set_fft_workers

N_RS = (3, 5, 7, 9, 12, 16)
STAGES = ("range_fft", "doppler_fft", "ddm_decode", "beamform")


def spread_rx(p: Profile, n_r: int) -> list[int]:
    """n_R receivers spread evenly over the profile's Rx indices (all four chips)."""
    return sorted({int(r) for r in np.linspace(0, p.n_rx - 1, n_r).round()})


def scene(p: Profile) -> tuple[Scatterers, int, int]:
    """One point target (range bin, angle bin known) plus a weaker second one."""
    a_idx, r_idx = p.n_angle * 5 // 8, p.n_range * 2 // 5
    sc = Scatterers(
        range_m=np.array([r_idx, p.n_range // 5]) * p.range_bin_m,
        azimuth_rad=np.array([p.angles[a_idx], np.deg2rad(-12.0)]),
        velocity_mps=np.array([3.0, -8.0]) * p.velocity_bin_mps,
        amplitude=np.array([200.0, 60.0]),
    )
    return sc, a_idx, r_idx


def blas_info() -> dict[str, Any]:
    """Which BLAS (and kernel) numpy runs, via threadpoolctl when it is installed."""
    info: dict[str, Any] = {"OPENBLAS_CORETYPE": os.environ.get("OPENBLAS_CORETYPE")}
    try:
        from threadpoolctl import threadpool_info

        info["threadpoolctl"] = [
            {k: d.get(k) for k in ("internal_api", "version", "num_threads", "architecture")}
            for d in threadpool_info()
        ]
    except ImportError:
        cfg = np.show_config(mode="dicts")
        info["numpy_blas"] = cfg.get("Build Dependencies", {}).get("blas")
        info["threadpoolctl"] = "not installed"
    return info


def timed(fn: Callable[[], object], repeats: int) -> list[float]:
    fn()  # warm-up: caches, FFT plans, BLAS buffers
    out = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        out.append(time.perf_counter() - t0)
    return out


def paired(
    new: Callable[[], object], old: Callable[[], object], repeats: int
) -> tuple[list[float], list[float]]:
    """Time ``new`` and ``old`` in turn, frame by frame: both see the same background load."""
    new()
    old()
    t_new, t_old = [], []
    for _ in range(repeats):
        t0 = time.perf_counter()
        new()
        t1 = time.perf_counter()
        old()
        t_new.append(t1 - t0)
        t_old.append(time.perf_counter() - t1)
    return t_new, t_old


def matmul_peak(repeats: int, m: int, k: int, n: int) -> float:
    """float32 matmul GFLOP/s (2 m k n per product), best of ``repeats``."""
    rng = np.random.default_rng(0)
    a = rng.standard_normal((m, k), dtype=np.float32)
    b = rng.standard_normal((k, n), dtype=np.float32)
    return 2.0 * m * k * n / min(timed(lambda: a @ b, repeats)) / 1e9


def sharpness(ra: np.ndarray, a_idx: int, r_idx: int) -> dict[str, float]:
    """Peak-to-mean of the map and 3 dB width (angle bins) of the target's beam."""
    cut = ra[:, r_idx]
    peak = float(cut.max())
    above = np.flatnonzero(cut >= peak / np.sqrt(2.0))
    # width of the contiguous run around the peak, interpolated at the -3 dB crossings
    i = int(np.argmax(cut))
    lo, hi = i, i
    while lo > 0 and cut[lo - 1] >= peak / np.sqrt(2.0):
        lo -= 1
    while hi < cut.size - 1 and cut[hi + 1] >= peak / np.sqrt(2.0):
        hi += 1
    half = peak / np.sqrt(2.0)

    def frac(a: int, b: int) -> float:  # fraction of a step from a (above) to b (below)
        return float((cut[a] - half) / (cut[a] - cut[b])) if cut[a] != cut[b] else 0.0

    width = (hi - lo) + (frac(lo, lo - 1) if lo > 0 else 0.0)
    width += frac(hi, hi + 1) if hi < cut.size - 1 else 0.0
    return {
        "peak_to_mean": float(ra.max() / ra.mean()),
        "width_3db_bins": float(width),
        "bins_above_3db": int(above.size),
        "peak_at_target": bool(abs(i - a_idx) <= 1 and abs(int(np.argmax(ra[i])) - r_idx) <= 1),
    }


def run(
    profile_name: str, repeats: int, full_repeats: int, baseline: ModuleType, commit: str
) -> dict[str, Any]:
    p = load_profile(profile_name)
    sc, a_idx, r_idx = scene(p)
    rng = np.random.default_rng(0)
    adc16 = simulate_adc(p, sc, noise_std=2.0, rng=rng)  # (C, N, 16)
    load_before = os.getloadavg()
    peak_shape = (2 * p.n_angle, 2 * p.n_virtual, p.n_range * p.slot_width)
    peaks = [matmul_peak(repeats, *peak_shape)]
    peak_sq = matmul_peak(3, 2048, 2048, 2048)
    rows = []
    for n_r in N_RS:
        peaks.append(matmul_peak(repeats, *peak_shape))  # interleaved: load drifts
        rx = spread_rx(p, n_r)
        adc = np.ascontiguousarray(adc16[:, :, rx])
        stage_runs: list[dict[str, float]] = []

        def one(
            rx: list[int] = rx, adc: np.ndarray = adc, sink: list[dict[str, float]] = stage_runs
        ) -> None:
            st: dict[str, float] = {}
            range_azimuth(adc, p, rx=rx, stage_times=st)
            sink.append(st)

        def old(rx: list[int] = rx, adc: np.ndarray = adc) -> None:
            baseline.range_azimuth(adc, p, rx=rx)

        totals, base = paired(one, old, repeats)
        diff = float(
            np.abs(baseline.range_azimuth(adc, p, rx=rx) - range_azimuth(adc, p, rx=rx)).max()
        )
        stage_runs = stage_runs[1:]  # drop the warm-up
        med = {s: statistics.median(r[s] for r in stage_runs) for s in STAGES}
        best = {s: min(r[s] for r in stage_runs) for s in STAGES}
        d = p.n_tx * len(rx)
        m = p.n_range * p.slot_width
        flops = 8.0 * p.n_angle * d * m
        rng_x = np.random.default_rng(1)
        s_mat = (rng_x.standard_normal((d, p.n_angle)) + 1j).astype(np.complex64)
        x = (rng_x.standard_normal((m, d)) + 1j).astype(np.complex64)

        def matmul(s_mat: np.ndarray = s_mat, x: np.ndarray = x) -> object:
            return x @ s_mat  # the chain's (n_range * W, D) @ (D, A)

        t_mm = min(timed(matmul, repeats))
        rows.append(
            {
                "n_r": len(rx),
                "rx": rx,
                "total_ms": 1e3 * statistics.median(totals),
                "total_min_ms": 1e3 * min(totals),
                "baseline_ms": 1e3 * statistics.median(base),
                "baseline_min_ms": 1e3 * min(base),
                "speedup_vs_baseline": statistics.median(base) / statistics.median(totals),
                "speedup_vs_baseline_min": min(base) / min(totals),
                "max_diff_vs_baseline_rel_peak": diff,
                **{f"{s}_ms": 1e3 * med[s] for s in STAGES},
                **{f"{s}_min_ms": 1e3 * best[s] for s in STAGES},
                "beamform_gflops": flops / 1e9,
                "beamform_stage_gflop_s": flops / best["beamform"] / 1e9,
                "beamform_matmul_gflop_s": flops / t_mm / 1e9,
                "beamform_matmul_ms": 1e3 * t_mm,
            }
        )
    methods = []
    for n_r in (7, 16):
        rx = spread_rx(p, n_r)
        adc = np.ascontiguousarray(adc16[:, :, rx])
        for method, reps in (("gap", repeats), ("full", full_repeats)):

            def frame(m: str = method, rx: list[int] = rx, adc: np.ndarray = adc) -> object:
                return range_azimuth(adc, p, rx, m)

            t = timed(frame, reps)
            ra = range_azimuth(adc, p, rx, method)
            methods.append(
                {
                    "n_r": n_r,
                    "method": method,
                    "total_ms": 1e3 * statistics.median(t),
                    **sharpness(ra, a_idx, r_idx),
                }
            )
    return {
        "profile": p.name,
        "profile_hash": p.hash,
        "repeats": repeats,
        "provenance": provenance(),
        "baseline_commit": commit,
        "baseline_fft_backend": baseline.FFT_BACKEND,
        "fft_backend": FFT_BACKEND,
        "blas": blas_info(),
        "numpy": np.__version__,
        "python": platform.python_version(),
        "cpu_count": os.cpu_count(),
        "loadavg_before": load_before,
        "loadavg_after": os.getloadavg(),
        "matmul_peak_gflop_s": max(peaks),
        "matmul_peak_runs_gflop_s": peaks,
        "matmul_peak_shape": list(peak_shape),
        "matmul_square2048_gflop_s": peak_sq,
        "per_n_r": rows,
        "methods": methods,
    }


def markdown(res: dict[str, Any]) -> str:
    peak = res["matmul_peak_gflop_s"]
    lines = [
        f"ADC -> RA map, profile `{res['profile']}`, gap method; total = median (min) of "
        f"{res['repeats']} frames, stages and GFLOP/s from the fastest frame; FFT: "
        f"{res['fft_backend']}; float32 matmul peak {peak:.0f} GFLOP/s "
        f"(shape {res['matmul_peak_shape']}; 2048^3: {res['matmul_square2048_gflop_s']:.0f}); "
        f"{res['threads']} thread(s) (FFT workers and BLAS); commit "
        f"{res['provenance']['commit'][:10]}; load average {res['loadavg_before'][0]:.2f} -> "
        f"{res['loadavg_after'][0]:.2f} (a shared machine: ratios within this run hold). "
        f"Baseline = the chain of commit {res['baseline_commit']} (FFT "
        f"{res['baseline_fft_backend']}), timed in turn with the current one on the same frames.",
        "",
        "| n_R | total ms | baseline ms | speed-up (median / min) | range FFT | Doppler FFT | "
        "DDM decode | beamform | BF GFLOP/s (stage / matmul) | % of peak (stage / matmul) | "
        "ms / n_R |",
        "|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for r in res["per_n_r"]:
        lines.append(
            f"| {r['n_r']} | {r['total_ms']:.1f} ({r['total_min_ms']:.1f}) | "
            f"{r['baseline_ms']:.1f} ({r['baseline_min_ms']:.1f}) | "
            f"{r['speedup_vs_baseline']:.2f}x / {r['speedup_vs_baseline_min']:.2f}x | "
            f"{r['range_fft_min_ms']:.1f} | {r['doppler_fft_min_ms']:.1f} | "
            f"{r['ddm_decode_min_ms']:.1f} | {r['beamform_min_ms']:.1f} | "
            f"{r['beamform_stage_gflop_s']:.0f} / {r['beamform_matmul_gflop_s']:.0f} | "
            f"{100 * r['beamform_stage_gflop_s'] / peak:.0f}% / "
            f"{100 * r['beamform_matmul_gflop_s'] / peak:.0f}% | "
            f"{r['total_min_ms'] / r['n_r']:.2f} |"
        )
    lines += [
        "",
        "| n_R | method | ms / frame | peak-to-mean | 3 dB width (angle bins) | peak on target |",
        "|---:|---|---:|---:|---:|---|",
    ]
    for m in res["methods"]:
        lines.append(
            f"| {m['n_r']} | {m['method']} | {m['total_ms']:.1f} | {m['peak_to_mean']:.0f} | "
            f"{m['width_3db_bins']:.2f} | {'yes' if m['peak_at_target'] else 'no'} |"
        )
    return "\n".join(lines) + "\n"


def quietest(runs: list[dict[str, Any]]) -> dict[str, Any]:
    """The run with the lowest summed best-frame time (least disturbed by other jobs)."""
    best = min(runs, key=lambda r: sum(x["total_min_ms"] for x in r["per_n_r"]))
    best["all_runs_total_min_ms"] = [[x["total_min_ms"] for x in r["per_n_r"]] for r in runs]
    best["all_runs_loadavg"] = [[r["loadavg_before"][0], r["loadavg_after"][0]] for r in runs]
    return best


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--profile", default="radial")
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--full-repeats", type=int, default=3)
    ap.add_argument("--runs", type=int, default=2, help="whole runs; the quietest is kept")
    ap.add_argument("--threads", type=int, default=1, help="FFT workers and BLAS threads")
    ap.add_argument("--out", type=Path, default=Path(__file__).with_name("results"))
    ap.add_argument("--baseline", default=BASELINE_COMMIT, help="the commit timed beside")
    ap.add_argument("--tag", default="", help="write dsp_TAG.{json,md} instead of dsp.*")
    args = ap.parse_args()
    baseline = load_old_package("runtime/dsp", "baseline_dsp", args.baseline)
    set_fft_workers(args.threads)
    baseline.spectra.set_fft_workers(args.threads)
    with threadpool_limits(args.threads):
        runs = [
            run(args.profile, args.repeats, args.full_repeats, baseline, args.baseline)
            for _ in range(args.runs)
        ]
    res = quietest(runs)
    res["threads"] = args.threads
    md = markdown(res)
    print(md)
    write_results(f"dsp_{args.tag}" if args.tag else "dsp", res, md, args.out)


if __name__ == "__main__":
    main()
