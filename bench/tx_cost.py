"""Tx cost bench: what running fewer transmitters saves under DDM, counted and measured.

    OMP_NUM_THREADS=1 python bench/tx_cost.py                 # mini + radial, n_R 7 and 16
    OMP_NUM_THREADS=1 python bench/tx_cost.py --profiles mini --repeats 30
    python bench/tx_cost.py --markdown-only                   # re-render the table

Per profile, n_R in ``--n-r`` and n_T in ``--n-tx``, with the Tx subset the Tx design's greedy rule
(``training.mimo.admissible_topk``, in ``first_decodable``) takes from a fixed spread-out ranking
(azimuth-only Tx first, so a set never repeats its slot pattern):

- ADC bytes per frame (``hwconfig.adc.frame_nbytes``): under DDM every Rx hears all enabled
  Tx at once on every chirp, so the bytes depend on n_R only and do **not** fall with n_T.
  For contrast, the same virtual array under TDM (each Tx on its own chirps, the same n_chirp
  chirps per Tx so Doppler resolution is kept) needs n_T times the chirps and bytes, and its
  unambiguous velocity is divided by n_T (a model, not measured: this radar is DDM);
- frame time: the chirp count is unchanged under DDM (n_chirp * chirp_period_s active
  time, the profile's frame period), against n_T times that for the TDM contrast;
- unambiguous velocity of the subset (``hwconfig.ddm_code.max_velocity_mps``): the gap test
  identifies the Tx0 bin over the whole Doppler span for every set that does not repeat;
- front-end FLOPs: the ONNX graph's MatMul FLOPs read from its own shapes (2 M K N per
  product, shape inference), and the numpy chain's counted stage by stage (FFTs as
  5 n log2 n real FLOPs, complex products as 8);
- measured front-end time per frame, median (min) of ``--repeats`` interleaved rounds in one
  process: the numpy chain ``runtime.dsp.range_azimuth(..., tx=)`` (int16 -> complex64
  included) and the exported ``RadarFrontendGraph(tx=)`` in ONNX Runtime, on ADC simulated
  with only those Tx transmitting; ``--threads`` for both.

Results go to bench/results/tx_cost.{json,md} with provenance and the load average; a
partial JSON is kept after each (profile, n_R) case so an interrupted run resumes
(``--resume``). Times are comparable as ratios within one run only (a shared machine).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import statistics
import time
import warnings
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import onnx
import onnxruntime as ort
import torch
from record import provenance, write_markdown, write_results
from threadpoolctl import threadpool_limits

from deeperradar.export.frontend_graph import RadarFrontendGraph
from deeperradar.hwconfig import load_profile
from deeperradar.hwconfig.adc import frame_nbytes, quantize, to_complex
from deeperradar.hwconfig.cli_common import add_old_spelling
from deeperradar.hwconfig.ddm_code import (
    empty_slots,
    is_decodable,
    max_velocity_mps,
    period_slots,
)
from deeperradar.hwconfig.emu.adc_sources import default_scene
from deeperradar.hwconfig.physics import simulate_adc
from deeperradar.hwconfig.profile import Profile
from deeperradar.runtime.dsp import FFT_BACKEND, log_compress, range_azimuth, set_fft_workers
from deeperradar.training.mimo import admissible_topk

FLOOR_DB = 0.0
# Spread along the azimuth line first (Tx 3..11 are azimuth-only), the elevated Tx last.
RANKING = (11, 3, 7, 5, 9, 4, 10, 6, 8, 0, 1, 2)
RX_SETS = {7: (1, 2, 6, 9, 10, 13, 15)}  # n_R 16 is all of them


def rx_set(profile: Profile, n_r: int) -> tuple[int, ...]:
    if n_r == profile.n_rx:
        return tuple(range(n_r))
    if n_r in RX_SETS:
        return RX_SETS[n_r]
    return tuple(int(r) for r in np.linspace(0, profile.n_rx - 1, n_r).round())


def numpy_flops(p: Profile, tx: tuple[int, ...], n_r: int) -> dict[str, float]:
    """Real FLOPs of the numpy gap chain per frame, by stage (FFT: 5 n log2 n per complex FFT)."""
    c, n, w, a = p.n_chirp, p.n_sample, p.slot_width, p.n_angle
    n_tx, n_empty = len(tx), len(empty_slots(p, tx))
    return {
        "window": 2.0 * c * n * n_r,
        "range_fft": 5.0 * n * math.log2(n) * c * n_r,
        "doppler_fft": 5.0 * c * math.log2(c) * n * n_r,
        "gap_test": 4.0 * c * n * n_r + float(n_empty) * c * n,
        "beamform": 8.0 * (n * w) * (n_tx * n_r) * a,
        "magnitude": 4.0 * (n * w) * a,
    }


def graph_matmul_flops(model: onnx.ModelProto) -> float:
    """2 M K N summed over the graph's MatMuls, batch axes included (shapes inferred)."""
    g = onnx.shape_inference.infer_shapes(model).graph
    shapes: dict[str, list[int]] = {}
    for v in [*g.input, *g.value_info, *g.output]:
        shapes[v.name] = [d.dim_value for d in v.type.tensor_type.shape.dim]
    for init in g.initializer:
        shapes[init.name] = list(init.dims)
    total = 0.0
    for node in g.node:
        if node.op_type != "MatMul":
            continue
        sa, sb = shapes.get(node.input[0]), shapes.get(node.input[1])
        so = shapes.get(node.output[0])
        if not sa or not sb or not so or 0 in sa + sb + so:
            raise RuntimeError(f"MatMul {node.name}: shape unknown ({sa}, {sb} -> {so})")
        total += 2.0 * float(np.prod(so)) * sa[-1]  # every output element: K multiply-adds
    return total


def frontend_session(module: torch.nn.Module, example: np.ndarray, threads: int) -> tuple[Any, Any]:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        prog = torch.onnx.export(
            module.eval(),
            (torch.from_numpy(example.copy()),),
            input_names=["radar_adc"],
            output_names=["ra"],
            opset_version=18,
            dynamo=True,
            verbose=False,
        )
    model = prog.model_proto
    opts = ort.SessionOptions()
    opts.intra_op_num_threads = opts.inter_op_num_threads = threads
    opts.add_session_config_entry("session.intra_op.allow_spinning", "0")
    sess = ort.InferenceSession(model.SerializeToString(), opts, ["CPUExecutionProvider"])
    return sess, model


def round_robin(jobs: dict[Any, Callable[[], object]], repeats: int) -> dict[Any, dict]:
    """Median and min ms of every job, one call each per round (same load for all)."""
    times: dict[Any, list[float]] = {k: [] for k in jobs}
    for fn in jobs.values():
        fn()  # warm-up
    for _ in range(repeats):
        for key, fn in jobs.items():
            t0 = time.perf_counter()
            fn()
            times[key].append(time.perf_counter() - t0)
    return {
        k: {"median_ms": 1e3 * statistics.median(t), "min_ms": 1e3 * min(t)}
        for k, t in times.items()
    }


def first_decodable(p: Profile, ranked: tuple[int, ...], n_tx: int) -> tuple[int, ...]:
    """The first ``n_tx`` Tx of ``ranked`` that the radar can decode: the Tx design's own
    rule (``training.mimo.admissible_topk``) on scores that follow the ranking."""
    scores = torch.tensor([-float(ranked.index(t)) for t in range(p.n_tx)])
    mask = admissible_topk(scores, n_tx, lambda tx: is_decodable(p, list(tx)))
    return tuple(int(i) for i in torch.nonzero(mask).flatten())


def run_case(p: Profile, n_r: int, n_txs: list[int], repeats: int, threads: int) -> dict:
    rx = rx_set(p, n_r)
    rng = np.random.default_rng(0)
    jobs: dict[Any, Callable[[], object]] = {}
    rows = []
    for n_tx in n_txs:
        tx = first_decodable(p, RANKING, n_tx)
        iq = quantize(
            simulate_adc(p, default_scene(p), rx=list(rx), tx=list(tx), noise_std=3.0, rng=rng),
            p,
        )  # (C, N, n_R, 2) int16: only ``tx`` transmitted
        wire = np.ascontiguousarray(iq.transpose(0, 2, 1, 3))  # (C, n_R, N, 2)
        sess, model = frontend_session(RadarFrontendGraph(p, rx, FLOOR_DB, tx=tx), wire, threads)

        def chain(iq: np.ndarray = iq, tx: tuple = tx) -> np.ndarray:
            ra = range_azimuth(to_complex(iq), p, rx=list(rx), tx=list(tx))  # (A, N)
            return log_compress(ra, p, FLOOR_DB)

        jobs[("numpy", n_tx)] = chain
        jobs[("onnx", n_tx)] = lambda s=sess, w=wire: s.run(None, {"radar_adc": w})
        diff = float(np.abs(sess.run(None, {"radar_adc": wire})[0][0] - chain()).max())
        fl = numpy_flops(p, tx, n_r)
        ddm_bytes = frame_nbytes(p, n_r)
        rows.append(
            {
                "n_tx": n_tx,
                "tx": list(tx),
                "n_virtual": len(tx) * n_r,
                "adc_bytes_ddm": ddm_bytes,
                "adc_bytes_tdm_same_doppler": len(tx) * ddm_bytes,
                "chirps_ddm": p.n_chirp,
                "chirps_tdm_same_doppler": len(tx) * p.n_chirp,
                "active_ms_ddm": 1e3 * p.n_chirp * p.chirp_period_s,
                "active_ms_tdm_same_doppler": 1e3 * len(tx) * p.n_chirp * p.chirp_period_s,
                "frame_period_ms": 1e3 * p.frame_period_s,
                "period_slots": period_slots(p, tx),
                "v_max_ddm_mps": max_velocity_mps(p, tx),
                "v_max_tdm_mps": p.max_velocity_mps / len(tx),
                "numpy_mflops": sum(fl.values()) / 1e6,
                "numpy_mflops_by_stage": {k: v / 1e6 for k, v in fl.items()},
                "onnx_matmul_mflops": graph_matmul_flops(model) / 1e6,
                "max_abs_diff_onnx_vs_numpy": diff,
            }
        )
    stats = round_robin(jobs, repeats)
    for row in rows:
        for kind in ("numpy", "onnx"):
            st = stats[(kind, row["n_tx"])]
            row[f"{kind}_ms"], row[f"{kind}_min_ms"] = st["median_ms"], st["min_ms"]
    full = next((r for r in rows if r["n_tx"] == p.n_tx), rows[-1])
    for row in rows:  # ratios within this run, against the largest n_T measured
        for kind in ("numpy", "onnx"):
            row[f"{kind}_vs_full"] = row[f"{kind}_ms"] / full[f"{kind}_ms"]
            # the minimum is what other processes on a shared machine disturb least
            row[f"{kind}_min_vs_full"] = row[f"{kind}_min_ms"] / full[f"{kind}_min_ms"]
    return {"profile": p.name, "profile_hash": p.hash, "n_r": n_r, "rx": list(rx), "rows": rows}


def ratio(case: dict[str, Any], row: dict[str, Any], kind: str) -> str:
    """Min time of ``row`` over the min time of the case's largest n_T, as text."""
    full = max(case["rows"], key=lambda r: r["n_tx"])
    return f"{row[f'{kind}_min_ms'] / full[f'{kind}_min_ms']:.2f}x"


def markdown(res: dict[str, Any]) -> str:
    lines = [
        f"Front-end cost vs n_T, {res['repeats']} interleaved rounds per (profile, n_R), "
        f"{res['threads']} thread(s) (numpy FFT {res['fft_backend']}, ONNX Runtime "
        f"{res['provenance']['versions']['onnxruntime']}); CPU {res['provenance']['cpu_model']}; "
        f"commit {str(res['provenance']['commit'])[:10]}"
        f"{' (dirty)' if res['provenance']['dirty'] else ''}; load average "
        f"{res['loadavg_before'][0]:.1f} -> {res['loadavg_after'][0]:.1f} (a shared machine: "
        "ratios within one case hold, absolute times carry the load; the ratio of minima, in "
        "brackets, is the one other processes disturb least).",
        "",
        "DDM: ADC bytes and chirps per frame do not depend on n_T (every Rx hears all enabled Tx "
        "at once); the TDM columns are the model of the same virtual array with the same "
        "Doppler resolution per Tx (n_T times the chirps), for contrast.",
        "",
    ]
    for case in res["cases"]:
        lines += [
            f"**{case['profile']}, n_R = {case['n_r']}** (Rx {case['rx']})",
            "",
            "| n_T | Tx | ADC KiB DDM | ADC KiB TDM | active ms DDM / TDM | v_max m/s DDM / TDM "
            "| numpy MFLOP | ONNX MatMul MFLOP | numpy ms (min) | ONNX ms (min) | numpy / 12 Tx "
            "(min) | ONNX / 12 Tx (min) | max diff |",
            "|---:|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
        ]
        for r in case["rows"]:
            lines.append(
                f"| {r['n_tx']} | {r['tx']} | {r['adc_bytes_ddm'] / 1024:.0f} | "
                f"{r['adc_bytes_tdm_same_doppler'] / 1024:.0f} | {r['active_ms_ddm']:.2f} / "
                f"{r['active_ms_tdm_same_doppler']:.2f} | {r['v_max_ddm_mps']:.2f} / "
                f"{r['v_max_tdm_mps']:.2f} | {r['numpy_mflops']:.1f} | "
                f"{r['onnx_matmul_mflops']:.1f} | {r['numpy_ms']:.2f} ({r['numpy_min_ms']:.2f}) | "
                f"{r['onnx_ms']:.2f} ({r['onnx_min_ms']:.2f}) | {r['numpy_vs_full']:.2f}x "
                f"({ratio(case, r, 'numpy')}) | {r['onnx_vs_full']:.2f}x "
                f"({ratio(case, r, 'onnx')}) | {r['max_abs_diff_onnx_vs_numpy']:.1e} |"
            )
        lines.append("")
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--profiles", nargs="+", default=["mini", "radial"])
    n_r = ap.add_argument("--n-r", nargs="+", type=int, default=[7, 16])
    add_old_spelling(ap, "--n-rx", n_r)
    ap.add_argument("--n-tx", nargs="+", type=int, default=[1, 2, 3, 6, 9, 12])
    ap.add_argument("--repeats", type=int, default=None, help="default: 20 mini, 15 radial")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--out", type=Path, default=Path(__file__).with_name("results"))
    ap.add_argument("--resume", action="store_true", help="keep cases of OUT/tx_cost.partial.json")
    ap.add_argument("--markdown-only", action="store_true", help="re-render OUT/tx_cost.md")
    args = ap.parse_args()
    out_json, partial = args.out / "tx_cost.json", args.out / "tx_cost.partial.json"
    if args.markdown_only:
        md = markdown(json.loads(out_json.read_text()))
        write_markdown("tx_cost", md, args.out)
        print(md)
        return
    prov = provenance(
        threads=args.threads
    )  # at the start: the code that ran, whatever changes in the tree later
    torch.set_num_threads(args.threads)
    set_fft_workers(args.threads)
    args.out.mkdir(parents=True, exist_ok=True)
    resume = args.resume and partial.exists()
    done: dict[str, Any] = json.loads(partial.read_text()) if resume else {}
    cases: list[dict] = done.get("cases", [])
    load_before = done.get("loadavg_before", os.getloadavg())
    # a partial file written before the rename names n_R "n_rx"
    have = {(c["profile"], c["n_r"] if "n_r" in c else c["n_rx"]) for c in cases}
    with threadpool_limits(args.threads):
        for name in args.profiles:
            p = load_profile(name)
            repeats = args.repeats or (20 if name == "mini" else 15)
            for n_r in args.n_r:
                if (name, n_r) in have:
                    continue
                t0 = time.perf_counter()
                case = run_case(p, n_r, args.n_tx, repeats, args.threads)
                case["repeats"], case["wall_s"] = repeats, time.perf_counter() - t0
                cases.append(case)
                keep = {"cases": cases, "loadavg_before": load_before, "provenance": prov}
                write_results("tx_cost.partial", keep, None, args.out)
                print(f"{name} n_R={n_r}: {case['wall_s']:.0f} s", flush=True)
    res = {
        "provenance": done.get("provenance", prov),
        "threads": args.threads,
        "repeats": sorted({c["repeats"] for c in cases}),
        "fft_backend": FFT_BACKEND,
        "versions": {"onnx": onnx.__version__, "torch": torch.__version__},
        "loadavg_before": load_before,
        "loadavg_after": os.getloadavg(),
        "cases": cases,
    }
    md = markdown(res)
    write_results("tx_cost", res, md, args.out)
    partial.unlink(missing_ok=True)
    print(md)


if __name__ == "__main__":
    main()
