"""Export benchmark: exported graph vs PyTorch per frame, and the ONNX radar front-end vs numpy.

    python bench/export.py                       # mini + radial, stack R, 1 thread
    python bench/export.py --profiles mini --stacks R R+C --repeats 20

Per profile and stack, one model of the training configuration's default architecture
(``DetectorConfig`` defaults; seeded random weights: the cost of a dense graph does not depend
on them) and a few simulated frames (``training.data.SyntheticDataset``, int16 I/Q). Timed, in
one process and one run, median of ``--repeats`` frames after a warm-up:

- ``torch train``: the training model with the design module: a relaxed top-K mask sampled
  from ``mimo`` on all 16 Rx, the torch front-end (``torch.fft``), the detector, decoding;
- ``torch deploy``: the deploy module (``export.graph.DeployModel``) in eager PyTorch;
- ``ORT fp32`` / ``ORT int8``: the exported graph in ONNX Runtime (INT8: detector quantised,
  calibrated on the same frames);

each at the budget's n_R (round(kappa) of the design module), 7 and 16. The front-end alone
(int16 wire frame of the active Rx in, RA map out) runs as the exported graph
(``RadarFrontendGraph``: factored DFTs, docs/frontend.md) and as the numpy chain
``runtime.dsp.range_azimuth`` (+ the int16 -> complex64 conversion the runtime does before it,
FFT workers = ``--threads``), on the same frames. Writes bench/results/export.{json,md} with
provenance and the load average.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import time
import warnings
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import torch
from record import provenance, write_markdown, write_results
from threadpoolctl import threadpool_limits

from deeperradar.export.frontend_graph import RadarFrontendGraph
from deeperradar.export.graph import DeployModel, deploy_feeds
from deeperradar.export.onnx_io import export_onnx, to_bytes
from deeperradar.export.quantize import quantize_int8
from deeperradar.export.select import choose_rx
from deeperradar.export.verify import session
from deeperradar.hwconfig import load_profile
from deeperradar.hwconfig.adc import quantize, to_complex
from deeperradar.runtime.dsp import FFT_BACKEND, log_compress, range_azimuth, set_fft_workers
from deeperradar.training.data.synthetic import SyntheticDataset
from deeperradar.training.detector import DetectorConfig
from deeperradar.training.model import DeeperRadarModel, ModelConfig


def round_robin(
    jobs: dict[tuple[str, int], Callable[[int], object]], n_frames: int, repeats: int
) -> dict[tuple[str, int], dict[str, float]]:
    """Time every job on the same frames, one call each per round, ``repeats`` rounds.

    Interleaving puts every path under the same background load (the machine is shared), so
    their ratios hold even when the absolute numbers drift. One warm-up call each first.
    """
    times: dict[tuple[str, int], list[float]] = {key: [] for key in jobs}
    for fn in jobs.values():
        fn(0)
    for r in range(repeats):
        for key, fn in jobs.items():
            t0 = time.perf_counter()
            fn(r % n_frames)
            times[key].append(time.perf_counter() - t0)
    return {
        key: {"median_ms": 1e3 * statistics.median(t), "min_ms": 1e3 * min(t)}
        for key, t in times.items()
    }


def wire(iq: np.ndarray, rx: tuple[int, ...]) -> np.ndarray:
    """All-Rx I/Q (C, N, 16, 2) -> the active Rx's wire frame (C, n_R, N, 2)."""
    return np.ascontiguousarray(iq[:, :, list(rx)].transpose(0, 2, 1, 3))


def frontend_session(module: torch.nn.Module, example: np.ndarray, threads: int) -> Any:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        prog = torch.onnx.export(
            module.eval(),
            (torch.from_numpy(example),),
            input_names=["radar_adc"],
            output_names=["ra"],
            opset_version=18,
            dynamo=True,
            verbose=False,
        )
    return session(to_bytes(prog.model_proto), threads)


def run_case(profile_name: str, stack: str, n_frames: int, repeats: int, threads: int) -> dict:
    p = load_profile(profile_name)
    torch.manual_seed(0)
    model = DeeperRadarModel(p, ModelConfig(detector=DetectorConfig(stack=stack))).eval()
    ds = SyntheticDataset(p, "test", seed=0, size=n_frames)
    t0 = time.perf_counter()
    samples = [ds[i] for i in range(n_frames)]
    sim_s = time.perf_counter() - t0
    iqs = [quantize(s.adc, p) for s in samples]
    adcs = [torch.from_numpy(to_complex(iq))[None] for iq in iqs]  # (1, C, N, 16)
    imgs = [torch.from_numpy(s.image)[None] for s in samples]
    lids = [torch.from_numpy(s.lidar_grid)[None] for s in samples]
    det = model.config.detector
    floor = det.floor_db

    @torch.no_grad()
    def train_model(i: int) -> object:
        radar = img = lid = None
        if det.has_radar:
            mask = model.mimo.sample(1)  # (1, 16) relaxed top-K of the design module
            radar = model.radar_input(adcs[i], mask)
        if det.has_camera:
            img = model.image_input(imgs[i])
        if det.has_lidar:
            lid = lids[i]
        heat, reg = model.detector(radar, img, lid)
        return model.detector.decode(heat, reg)

    budget = choose_rx(model.mimo).n_r
    jobs: dict[tuple[str, int], Callable[[int], object]] = {("train", 16): train_model}
    diffs: dict[int, float] = {}
    for n_r in sorted({budget, 7, 16}):
        rx = choose_rx(model.mimo, n_r=n_r).rx
        deploy = DeployModel(model, rx).eval()
        pairs = zip(iqs, samples, strict=True)
        feeds = [deploy_feeds(deploy, iq, s.image, s.lidar_grid) for iq, s in pairs]
        tfeeds = [{k: torch.from_numpy(v) for k, v in f.items()} for f in feeds]

        @torch.no_grad()
        def deploy_eager(i: int, deploy: DeployModel = deploy, tfeeds: list = tfeeds) -> object:
            return deploy(**tfeeds[i])

        fp32 = export_onnx(deploy, feeds[0])
        s32 = session(to_bytes(fp32), threads)
        s8 = session(quantize_int8(fp32, feeds), threads)
        jobs[("deploy", n_r)] = deploy_eager
        jobs[("fp32", n_r)] = lambda i, s=s32, f=feeds: s.run(None, f[i])
        jobs[("int8", n_r)] = lambda i, s=s8, f=feeds: s.run(None, f[i])
        if det.has_radar:
            wires = [wire(iq, rx) for iq in iqs]
            mat = frontend_session(RadarFrontendGraph(p, rx, floor), wires[0], threads)

            def numpy_chain(i: int, rx: tuple = rx, wires: list = wires) -> object:
                iq_c = wires[i].transpose(0, 2, 1, 3)  # (C, N, n_R, 2) view
                return log_compress(range_azimuth(to_complex(iq_c), p, rx=list(rx)), p, floor)

            jobs[("fe_numpy", n_r)] = numpy_chain
            jobs[("fe_onnx", n_r)] = lambda i, s=mat, w=wires: s.run(None, {"radar_adc": w[i]})
            ref = np.asarray(numpy_chain(0))
            got = np.asarray(mat.run(None, {"radar_adc": wires[0]})[0])[0]
            diffs[n_r] = float(np.abs(got - ref).max())
    stats = round_robin(jobs, n_frames, repeats)
    t_train = stats[("train", 16)]["median_ms"]
    names = {
        "train": "torch train (design module, 16 Rx)",
        "deploy": "torch deploy (eager)",
        "fp32": "ORT fp32",
        "int8": "ORT int8",
    }
    rows = []
    for (kind, n_r), st in stats.items():
        if kind in names:
            label = "budget" if kind != "train" and n_r == budget else ""
            rows.append({"what": names[kind], "n_r": n_r, "label": label, **st})
            rows[-1]["speedup_vs_train"] = t_train / st["median_ms"]
    fe_rows = []
    for n_r, diff in diffs.items():
        row: dict[str, Any] = {"n_r": n_r, "label": "budget" if n_r == budget else ""}
        for kind in ("numpy", "onnx"):
            if (f"fe_{kind}", n_r) in stats:
                row[f"{kind}_ms"] = stats[(f"fe_{kind}", n_r)]["median_ms"]
                row[f"{kind}_min_ms"] = stats[(f"fe_{kind}", n_r)]["min_ms"]
        row["max_abs_diff_vs_numpy"] = diff
        fe_rows.append(row)
    return {
        "profile": p.name,
        "profile_hash": p.hash,
        "stack": stack,
        "budget_n_r": budget,
        "frames": n_frames,
        "simulate_s_per_frame": sim_s / n_frames,
        "repeats": repeats,
        "model": rows,
        "frontend": fe_rows,
    }


def markdown(res: dict[str, Any]) -> str:
    prov = res["provenance"]
    lines = [
        f"Per-frame latency over {res['repeats']} interleaved rounds, {res['threads']} "
        f"thread(s) for torch and ONNX Runtime (numpy FFT: {res['fft_backend']}, "
        f"{res['fft_workers']} workers); CPU {prov['cpu_model']}; commit {str(prov['commit'])[:10]}"
        f"{' (dirty)' if prov['dirty'] else ''}; load average "
        f"{res['loadavg_before'][0]:.1f} -> {res['loadavg_after'][0]:.1f} (a shared machine: "
        "absolute times carry its load, ratios within this run hold). Random weights of the "
        "default architecture; `budget` = round(kappa) of the design module.",
        "",
    ]
    for case in res["cases"]:
        lines += [
            f"**{case['profile']}, stack {case['stack']}**",
            "",
            "| path | n_R | ms / frame, median (min) | speed-up vs torch train (median) |",
            "|---|---:|---:|---:|",
        ]
        for r in case["model"]:
            n = f"{r['n_r']}" + (" (budget)" if r.get("label") else "")
            lines.append(
                f"| {r['what']} | {n} | {r['median_ms']:.1f} ({r['min_ms']:.1f}) | "
                f"{r['speedup_vs_train']:.2f}x |"
            )
        if case["frontend"]:
            lines += [
                "",
                "| front-end alone, n_R | numpy chain ms, median (min) | ONNX graph ms, median "
                "(min) | ONNX / numpy (median) | max abs diff |",
                "|---:|---:|---:|---:|---:|",
            ]
            for f in case["frontend"]:
                n = f"{f['n_r']}" + (" (budget)" if f.get("label") else "")
                lines.append(
                    f"| {n} | {f['numpy_ms']:.2f} ({f['numpy_min_ms']:.2f}) | "
                    f"{f['onnx_ms']:.2f} ({f['onnx_min_ms']:.2f}) | "
                    f"{f['onnx_ms'] / f['numpy_ms']:.2f}x | {f['max_abs_diff_vs_numpy']:.1e} |"
                )
        lines.append("")
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--profiles", nargs="+", default=["mini", "radial"])
    ap.add_argument("--stacks", nargs="+", default=["R"])
    ap.add_argument("--frames", type=int, default=3, help="simulated frames (cycled)")
    ap.add_argument("--repeats", type=int, default=10)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--out", type=Path, default=Path(__file__).with_name("results"))
    ap.add_argument("--markdown-only", action="store_true", help="re-render OUT/export.md")
    args = ap.parse_args()
    if args.markdown_only:
        md = markdown(json.loads((args.out / "export.json").read_text()))
        write_markdown("export", md, args.out)
        print(md)
        return
    torch.set_num_threads(args.threads)
    set_fft_workers(args.threads)
    load_before = os.getloadavg()
    with threadpool_limits(args.threads):  # numpy's BLAS too: every path on the same threads
        cases = [
            run_case(prof, stack, args.frames, args.repeats, args.threads)
            for prof in args.profiles
            for stack in args.stacks
        ]
    res = {
        "provenance": provenance(threads=args.threads),
        "threads": args.threads,
        "repeats": args.repeats,
        "fft_backend": FFT_BACKEND,
        "fft_workers": args.threads,
        "loadavg_before": load_before,
        "loadavg_after": os.getloadavg(),
        "cases": cases,
    }
    md = markdown(res)
    print(md)
    write_results("export", res, md, args.out)


if __name__ == "__main__":
    main()
