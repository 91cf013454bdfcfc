"""Profile of the radar front-end: ONNX Runtime per op, numpy per stage, each against its roofline.

    python bench/profile_frontend.py                      # radial, n_R 7 and 16, 1 thread
    python bench/profile_frontend.py --n-r 16 --repeats 20

In one process and one run: the machine's float32 matmul rate (numpy/OpenBLAS and ONNX
Runtime/MLAS, 1 thread, large square product) and its memory bandwidth (a 256 MB copy, read +
write); then per n_R the exported front-end graph (``export.frontend_graph``, int16 wire frame
in, RA map out) under ONNX Runtime's profiler (median kernel time per node over ``--repeats``
runs, grouped into stages) and the numpy chain (``runtime.dsp.range_azimuth``, its own stage
timers), interleaved frame by frame. Each stage gets its FLOPs and the bytes it must move per
frame (every operand read once, every result written once) and so its roofline time
``max(FLOPs / matmul rate, bytes / bandwidth)``; its share of the roofline is that time over
the measured one. Writes bench/results/profile_frontend.{json,md} with provenance and load average.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import tempfile
import time
import warnings
from collections import defaultdict
from pathlib import Path
from typing import Any

import numpy as np
import onnx
import onnxruntime as ort
import torch
from onnx import helper, numpy_helper
from record import provenance, write_results

from deeperradar.export.frontend_graph import RadarFrontendGraph
from deeperradar.export.onnx_io import to_bytes
from deeperradar.hwconfig import load_profile
from deeperradar.hwconfig.adc import to_complex
from deeperradar.hwconfig.cli_common import add_old_spelling
from deeperradar.hwconfig.profile import Profile
from deeperradar.runtime.dsp import FFT_BACKEND, log_compress, range_azimuth, set_fft_workers

FLOOR_DB = 0.0
# Buffers of the graph -> the stage their MatMul belongs to (the rest is grouped by op type).
MATMUL_STAGES = {
    "doppler_first": "Doppler DFT, stage 1",
    "doppler_second": "Doppler DFT, stage 2",
    "range_first": "range DFT, stage 1",
    "range_second": "range DFT, stage 2",
    "steering": "beamform (MatMul)",
    "dc_range": "DC side path",
    "doppler_dense": "DC side path",
    "gap": "gap test",
}


def _best(fn: Any, repeats: int) -> float:
    fn()
    out = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        out.append(time.perf_counter() - t0)
    return min(out)


def machine_limits(repeats: int) -> dict[str, float]:
    """float32 matmul GFLOP/s (numpy and ORT, 1 thread, 2048^3) and copy bandwidth GB/s."""
    rng = np.random.default_rng(0)
    n = 2048
    a = rng.standard_normal((n, n), dtype=np.float32)
    b = rng.standard_normal((n, n), dtype=np.float32)
    flops = 2.0 * n**3
    np_rate = flops / _best(lambda: a @ b, repeats) / 1e9
    node = helper.make_node("MatMul", ["a", "b"], ["y"])
    graph = helper.make_graph(
        [node],
        "mm",
        [helper.make_tensor_value_info("a", onnx.TensorProto.FLOAT, [n, n])],
        [helper.make_tensor_value_info("y", onnx.TensorProto.FLOAT, [n, n])],
        [numpy_helper.from_array(b, "b")],
    )
    sess = _session(helper.make_model(graph, opset_imports=[helper.make_opsetid("", 18)]))
    ort_rate = flops / _best(lambda: sess.run(None, {"a": a}), repeats) / 1e9
    src = np.ones(64 * 2**20, dtype=np.float32)  # 256 MB, far beyond the caches
    dst = np.empty_like(src)
    bw = 2.0 * src.nbytes / _best(lambda: np.copyto(dst, src), repeats) / 1e9
    return {"numpy_gflop_s": np_rate, "ort_gflop_s": ort_rate, "copy_gb_s": bw}


def _session(model: onnx.ModelProto, profile_dir: str | None = None) -> ort.InferenceSession:
    opts = ort.SessionOptions()
    opts.intra_op_num_threads = 1
    opts.inter_op_num_threads = 1
    opts.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    opts.add_session_config_entry("session.intra_op.allow_spinning", "0")
    if profile_dir is not None:
        opts.enable_profiling = True
        opts.profile_file_prefix = str(Path(profile_dir) / "ort")
    return ort.InferenceSession(to_bytes(model), opts, providers=["CPUExecutionProvider"])


def export_frontend(p: Profile, rx: tuple[int, ...], wire: np.ndarray) -> onnx.ModelProto:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        prog = torch.onnx.export(
            RadarFrontendGraph(p, rx, FLOOR_DB).eval(),
            (torch.from_numpy(wire),),
            input_names=["radar_adc"],
            output_names=["ra"],
            opset_version=18,
            dynamo=True,
            verbose=False,
        )
    model: onnx.ModelProto = prog.model_proto
    return model


def _numel(shape: list[int]) -> int:
    return int(np.prod(shape)) if shape else 1


_DTYPE_BYTES = {"float": 4, "int64": 8, "int32": 4, "int16": 2, "bool": 1, "int8": 1}


def _nbytes(typed_shape: dict[str, list[int]]) -> int:
    """Bytes of one ``{dtype: shape}`` entry of ORT's profile."""
    ((dtype, shape),) = typed_shape.items()
    return _DTYPE_BYTES.get(dtype, 4) * _numel(shape)


def _node_stage(node: onnx.NodeProto, inits: set[str]) -> str:
    for name in node.input:
        if name in MATMUL_STAGES:
            return MATMUL_STAGES[name]
    if node.op_type in ("Cast", "Transpose", "Reshape", "Concat", "Slice", "Split"):
        return "layout, cast"
    if node.op_type == "Mul" and "window" in node.input:
        return "window"
    if node.op_type == "Gather" and not any(i in inits for i in node.input[:1]):
        return "DDM gather"
    return "elementwise, reductions"


def _node_flops(
    node: onnx.NodeProto | None, inits: set[str], shapes_in: list[list[int]], shape_out: list[int]
) -> float:
    if node is not None and node.op_type == "MatMul" and shapes_in:
        # ORT lists only the non-constant operand when it has pre-packed the constant one
        const_left = node.input[0] in inits and len(shapes_in) == 1
        k = shapes_in[0][-2] if const_left else shapes_in[0][-1]
        return 2.0 * _numel(shape_out) * k
    return float(_numel(shape_out))  # elementwise: about one op per output


NO_COPY = ("Reshape", "Squeeze", "Unsqueeze", "Flatten")  # views: no data moves


def profile_ort(
    model: onnx.ModelProto, wire: np.ndarray, repeats: int
) -> tuple[list[dict[str, Any]], float]:
    """Per node: op, stage, shapes, median kernel ms, FLOPs, bytes; plus the median run ms."""
    inits = {i.name for i in model.graph.initializer}
    nodes = {n.name: n for n in model.graph.node}
    with tempfile.TemporaryDirectory() as tmp:
        sess = _session(model, tmp)
        runs = []
        for _ in range(repeats + 1):
            t0 = time.perf_counter()
            sess.run(None, {"radar_adc": wire})
            runs.append(time.perf_counter() - t0)
        events = json.loads(Path(sess.end_profiling()).read_text())
    per_node: dict[str, list[float]] = defaultdict(list)
    info: dict[str, dict[str, Any]] = {}
    for e in events:
        if e.get("cat") != "Node" or not e["name"].endswith("_kernel_time"):
            continue
        name = e["name"][: -len("_kernel_time")]
        per_node[name].append(e["dur"] / 1e3)
        args = e["args"]
        ins, outs = args.get("input_type_shape", []), args.get("output_type_shape", [])
        info[name] = {
            "op": args.get("op_name"),
            "in": [next(iter(d.values())) for d in ins],
            "out": [next(iter(d.values())) for d in outs],
            "bytes": sum(_nbytes(d) for d in ins) + sum(_nbytes(d) for d in outs),
        }
    rows = []
    for name, times in per_node.items():
        meta = info[name]
        node = nodes.get(name)
        stage = _node_stage(node, inits) if node is not None else "elementwise, reductions"
        out = meta["out"][0] if meta["out"] else []
        nbytes = 0 if meta["op"] in NO_COPY else meta["bytes"]
        rows.append(
            {
                "node": name,
                "op": meta["op"],
                "stage": stage,
                "inputs": meta["in"],
                "output": out,
                "ms": statistics.median(times[1:] if len(times) > 1 else times),
                "flops": _node_flops(node, inits, meta["in"], out),
                "bytes": nbytes,
            }
        )
    rows.sort(key=lambda r: -r["ms"])
    return rows, 1e3 * statistics.median(runs[1:])


def numpy_stage_cost(p: Profile, n_r: int) -> dict[str, tuple[float, float]]:
    """(FLOPs, bytes) per frame of each numpy stage, minimal traffic: in once, out once."""
    c, n, t, a, w = p.n_chirp, p.n_sample, p.n_tx, p.n_angle, p.slot_width
    pts = c * n * n_r  # complex points of the cube
    fft_range = 5.0 * n * np.log2(n) * c * n_r  # the usual 5 N log2 N per complex FFT
    fft_dopp = 5.0 * c * np.log2(c) * n * n_r
    snap = n * w * t * n_r  # gathered complex snapshots
    return {
        "range_fft": (fft_range + 2.0 * pts, 16.0 * pts),  # window in, spectrum out
        "doppler_fft": (fft_dopp, 16.0 * pts),  # in place
        "ddm_decode": (4.0 * pts, 8.0 * pts + 8.0 * snap),  # power pass + gather
        "beamform": (8.0 * a * t * n_r * n * w, 8.0 * snap + 4.0 * a * n),
    }


def run_case(p: Profile, n_r: int, repeats: int, limits: dict[str, float]) -> dict[str, Any]:
    rx = tuple(int(r) for r in np.linspace(0, p.n_rx - 1, n_r).round())
    rng = np.random.default_rng(n_r)
    wire = rng.integers(-400, 400, (p.n_chirp, n_r, p.n_sample, 2)).astype(np.int16)
    model = export_frontend(p, rx, wire)
    ops, ort_ms = profile_ort(model, wire, repeats)
    stage_runs: list[dict[str, float]] = []
    totals = []
    adc = to_complex(wire.transpose(0, 2, 1, 3))  # the runtime's conversion, outside the chain
    for _ in range(repeats + 1):
        st: dict[str, float] = {}
        t0 = time.perf_counter()
        log_compress(range_azimuth(adc, p, rx=list(rx), stage_times=st), p, FLOOR_DB)
        totals.append(time.perf_counter() - t0)
        stage_runs.append(st)
    np_ms = {k: 1e3 * statistics.median(r[k] for r in stage_runs[1:]) for k in stage_runs[0]}
    costs = numpy_stage_cost(p, n_r)
    np_rows = [
        _roofline(k, np_ms[k], *costs[k], limits["numpy_gflop_s"], limits["copy_gb_s"])
        for k in costs
    ]
    stages: dict[str, dict[str, float]] = defaultdict(lambda: {"ms": 0.0, "flops": 0.0, "bytes": 0})
    for r in ops:
        s = stages[r["stage"]]
        s["ms"] += r["ms"]
        s["flops"] += r["flops"]
        s["bytes"] += r["bytes"]
    ort_rows = [
        _roofline(k, v["ms"], v["flops"], v["bytes"], limits["ort_gflop_s"], limits["copy_gb_s"])
        for k, v in sorted(stages.items(), key=lambda kv: -kv[1]["ms"])
    ]
    return {
        "n_r": n_r,
        "rx": list(rx),
        "ort_run_ms": ort_ms,
        "ort_kernel_sum_ms": sum(r["ms"] for r in ops),
        "numpy_total_ms": 1e3 * statistics.median(totals[1:]),
        "ort_stages": ort_rows,
        "numpy_stages": np_rows,
        "ort_ops": ops[:25],
    }


def _roofline(
    name: str, ms: float, flops: float, nbytes: float, gflop_s: float, gb_s: float
) -> dict[str, Any]:
    t_flop, t_mem = flops / gflop_s / 1e6, nbytes / gb_s / 1e6  # ms
    limit = max(t_flop, t_mem)
    return {
        "stage": name,
        "ms": ms,
        "gflop": flops / 1e9,
        "mbytes": nbytes / 1e6,
        "bound": "compute" if t_flop >= t_mem else "memory",
        "roofline_ms": limit,
        "share_of_roofline": limit / ms if ms > 0 else float("nan"),
    }


def markdown(res: dict[str, Any]) -> str:
    lim = res["limits"]
    lines = [
        f"Front-end profile, profile `{res['profile']}`, 1 thread (ORT intra-op 1, FFT workers "
        f"1, BLAS 1); commit {res['provenance']['commit']}; CPU {res['provenance']['cpu_model']}; "
        f"load average {res['loadavg_before'][0]:.2f} -> {res['loadavg_after'][0]:.2f} "
        f"(the machine is shared: absolute times carry its load, ratios within this run hold).",
        f"Limits measured in this run: matmul {lim['ort_gflop_s']:.0f} GFLOP/s (ORT/MLAS), "
        f"{lim['numpy_gflop_s']:.0f} GFLOP/s (numpy/OpenBLAS), copy bandwidth "
        f"{lim['copy_gb_s']:.1f} GB/s. FFT: {res['fft_backend']}.",
        "",
    ]
    for case in res["cases"]:
        lines += [
            f"**n_R {case['n_r']}**: ONNX front-end {case['ort_run_ms']:.1f} ms per frame "
            f"(kernels {case['ort_kernel_sum_ms']:.1f}), numpy chain "
            f"{case['numpy_total_ms']:.1f} ms.",
            "",
            "| ONNX stage | ms | GFLOP | MB moved | bound | roofline ms | share of roofline |",
            "|---|---:|---:|---:|---|---:|---:|",
        ]
        lines += [_row(r) for r in case["ort_stages"]]
        lines += [
            "",
            "| numpy stage | ms | GFLOP | MB moved | bound | roofline ms | share of roofline |",
            "|---|---:|---:|---:|---|---:|---:|",
        ]
        lines += [_row(r) for r in case["numpy_stages"]]
        lines += ["", "| ONNX op (top 12) | stage | output | ms |", "|---|---|---|---:|"]
        for r in case["ort_ops"][:12]:
            row = f"| {r['op']} `{r['node']}` | {r['stage']} | {r['output']} | {r['ms']:.2f} |"
            lines.append(row)
        lines.append("")
    return "\n".join(lines)


def _row(r: dict[str, Any]) -> str:
    return (
        f"| {r['stage']} | {r['ms']:.2f} | {r['gflop']:.3f} | {r['mbytes']:.1f} | {r['bound']} | "
        f"{r['roofline_ms']:.2f} | {100 * r['share_of_roofline']:.0f}% |"
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--profile", default="radial")
    n_r = ap.add_argument("--n-r", type=int, nargs="+", default=[7, 16])
    add_old_spelling(ap, "--n-rx", n_r)
    ap.add_argument("--repeats", type=int, default=12)
    ap.add_argument("--out", type=Path, default=Path(__file__).with_name("results"))
    args = ap.parse_args()
    torch.set_num_threads(1)
    set_fft_workers(1)
    from threadpoolctl import threadpool_limits

    p = load_profile(args.profile)
    load_before = os.getloadavg()
    with threadpool_limits(1):
        limits = machine_limits(5)
        cases = [run_case(p, n, args.repeats, limits) for n in args.n_r]
    res = {
        "profile": p.name,
        "provenance": provenance(threads=1),
        "fft_backend": FFT_BACKEND,
        "threads": 1,
        "loadavg_before": load_before,
        "loadavg_after": os.getloadavg(),
        "limits": limits,
        "cases": cases,
        "argv": sys.argv,
    }
    md = markdown(res)
    write_results("profile_frontend", res, md, args.out)
    print(md)


if __name__ == "__main__":
    main()
