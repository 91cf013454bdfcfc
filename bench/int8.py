"""INT8 benchmark: latency of INT8 against fp32 per size and quantisation, beside the INT8 gate.

    python bench/int8.py --checkpoint RUN/checkpoint.pt     # gate + speed, mini and radial
    python bench/int8.py --profiles mini --repeats 40       # speed only

Every INT8 graph is the exported fp32 graph of ``export.graph.DeployModel`` quantised by
``export.quantize.quantize_int8`` under one ``Int8Config`` (``CONFIGS``: QDQ or QOperator,
signed or unsigned activations, per-channel or per-tensor weights, which ops, which nodes
left in float32). Times are ONNX Runtime at ``--threads`` (1) per frame, all graphs of a case
interleaved round by round on the same frames (the machine is shared: ratios within one case
hold when absolute numbers drift).

- **gate** (``--checkpoint``, a trained model): its held-out ``test`` frames, INT8 calibrated
  on its ``train`` frames, judged by ``export.int8_gate`` exactly as ``deeperradar-export
  --int8`` judges it: AP3D / APBEV fp32 vs INT8, matched-box recall and precision, frames whose
  boxes agree, and PASS or what failed; with the latency of both graphs.
- **speed** (``--profiles``): random weights of the default detector (``--widths``), stack R,
  ``--n-r`` receivers, simulated frames (calibrated on the same frames: the cost of a graph
  does not depend on its weights). No gate figures here: random weights find nothing.

Writes bench/results/int8.{json,md}: provenance (commit, versions, CPU, threads), the CPU's
int8 features (``lscpu`` flags) and the load average before and after.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
import onnxruntime as ort
import torch
from record import provenance, write_markdown, write_results

from deeperradar.export.exporter import CALIBRATION_SPLIT, VERIFY_SPLIT, held_out_frames
from deeperradar.export.graph import DeployModel, deploy_feeds
from deeperradar.export.int8_gate import int8_agreement
from deeperradar.export.onnx_io import export_onnx, to_bytes
from deeperradar.export.quantize import (
    BACKBONE_FP32,
    FRONTEND_PREFIX,
    QUANTIZED_OPS,
    Int8Config,
    quantize_int8,
)
from deeperradar.export.select import choose_rx
from deeperradar.export.verify import ap_summary, session
from deeperradar.hwconfig import load_profile
from deeperradar.hwconfig.adc import quantize
from deeperradar.hwconfig.cli_common import add_old_spelling
from deeperradar.training.checkpoint import load_checkpoint
from deeperradar.training.data.synthetic import SyntheticDataset
from deeperradar.training.detector import DetectorConfig
from deeperradar.training.eval.ap import evaluate
from deeperradar.training.model import DeeperRadarModel, ModelConfig

ALL = {"ops": QUANTIZED_OPS, "keep_fp32": (FRONTEND_PREFIX,)}  # every detector Conv/MatMul/Gemm
CONV = {"ops": ("Conv",), "keep_fp32": (FRONTEND_PREFIX,)}
BACKBONE = {"ops": ("Conv",), "keep_fp32": BACKBONE_FP32}
QDQ_S8 = {"format": "qdq", "activations": "s8"}
QOP_U8 = {"format": "qoperator", "activations": "u8"}
CONFIGS = {
    "qdq s8, all (before)": Int8Config(**QDQ_S8, **ALL),
    "qdq u8, all": Int8Config(format="qdq", activations="u8", **ALL),
    "qop u8, all": Int8Config(**QOP_U8, **ALL),
    "qop u8, conv": Int8Config(**QOP_U8, **CONV),
    "qop u8, conv per-tensor": Int8Config(**QOP_U8, **CONV, per_channel=False),
    "qdq s8, backbone": Int8Config(**QDQ_S8, **BACKBONE),
    "qop u8, backbone (default)": Int8Config(**QOP_U8, **BACKBONE),
}
INT8_FLAGS = ("avx2", "avx512f", "avx512bw", "avx512_vnni", "avx_vnni", "amx_int8")


def cpu_int8_flags() -> dict[str, bool]:
    """Which int8-relevant instruction sets this CPU reports (``/proc/cpuinfo`` flags)."""
    try:
        text = Path("/proc/cpuinfo").read_text()
    except OSError:
        return {}
    line = next((ln for ln in text.splitlines() if ln.startswith("flags")), "")
    have = set(line.split(":", 1)[-1].split())
    return {flag: flag in have for flag in INT8_FLAGS}


def interleaved(
    sessions: dict[str, Any], feeds: list[dict[str, np.ndarray]], repeats: int
) -> dict[str, dict[str, float]]:
    """Median and min ms per frame of every session, one call each per round, after a warm-up.

    ``vs_fp32`` is the median over rounds of this round's time over fp32's in the same round:
    two graphs timed back to back share the load of that moment, so the ratio holds on a busy
    machine better than a ratio of medians.
    """
    times: dict[str, list[float]] = {name: [] for name in sessions}
    for s in sessions.values():
        s.run(None, feeds[0])
    for r in range(repeats):
        for name, s in sessions.items():
            t0 = time.perf_counter()
            s.run(None, feeds[r % len(feeds)])
            times[name].append(time.perf_counter() - t0)
    ref = np.array(times["fp32"])
    return {
        name: {
            "median_ms": 1e3 * statistics.median(t),
            "min_ms": 1e3 * min(t),
            "vs_fp32": float(np.median(np.array(t) / ref)),
        }
        for name, t in times.items()
    }


def conv_share(model: bytes, feeds: list[dict[str, np.ndarray]], threads: int) -> dict[str, float]:
    """Time of the fp32 graph's Conv kernels over all its kernels (ONNX Runtime's profiler).

    The ceiling on what int8 convolutions can save (Amdahl): the front-end's matmuls and the
    rest of the graph stay float32 in every configuration that passes the gate.
    """
    opts = ort.SessionOptions()
    opts.intra_op_num_threads, opts.inter_op_num_threads = threads, 1
    opts.enable_profiling = True
    with tempfile.TemporaryDirectory(prefix="int8-prof-") as tmp:
        opts.profile_file_prefix = str(Path(tmp) / "fp32")
        sess = ort.InferenceSession(model, opts, providers=["CPUExecutionProvider"])
        for f in feeds * 3:
            sess.run(None, f)
        events = json.loads(Path(sess.end_profiling()).read_text())
    by_op: dict[str, float] = {}
    for e in events:
        if e.get("cat") == "Node" and e["name"].endswith("_kernel_time"):
            op = e["args"]["op_name"]
            by_op[op] = by_op.get(op, 0.0) + float(e["dur"])
    total = sum(by_op.values())
    top = sorted(by_op.items(), key=lambda kv: -kv[1])[:6]
    return {"conv": by_op.get("Conv", 0.0) / total, **{f"top_{k}": v / total for k, v in top}}


def _int8_sessions(
    fp32: Any, calib: list[dict[str, np.ndarray]], threads: int
) -> tuple[dict[str, Any], dict[str, float]]:
    sessions = {"fp32": session(to_bytes(fp32), threads)}
    quant_s = {}
    for name, cfg in CONFIGS.items():
        t0 = time.perf_counter()
        sessions[name] = session(quantize_int8(fp32, calib, cfg), threads)
        quant_s[name] = time.perf_counter() - t0
    return sessions, quant_s


def gate_case(path: Path, n_r: int, frames: int, calib_frames: int, args: Any) -> dict[str, Any]:
    """Every config on a trained checkpoint: the INT8 gate's figures and the latency."""
    ckpt = load_checkpoint(path)
    model = ckpt.model.eval()
    rx = choose_rx(model.mimo, n_r).rx
    deploy = DeployModel(model, rx).eval()
    test = held_out_frames(ckpt, VERIFY_SPLIT, frames)
    feeds = [deploy_feeds(deploy, f.iq, f.image, f.lidar) for f in test]
    train = held_out_frames(ckpt, CALIBRATION_SPLIT, calib_frames)
    calib = [deploy_feeds(deploy, f.iq, f.image, f.lidar) for f in train]
    gts = [f.boxes for f in test]
    fp32 = export_onnx(deploy, feeds[0])
    sessions, _ = _int8_sessions(fp32, calib, args.threads)
    boxes = {name: [np.asarray(s.run(None, f)[0]) for f in feeds] for name, s in sessions.items()}
    ap32 = ap_summary(evaluate(boxes["fp32"], gts))
    speed = interleaved(sessions, feeds, args.repeats)
    rows = []
    for name in CONFIGS:
        ap8 = ap_summary(evaluate(boxes[name], gts))
        gate = int8_agreement(boxes[name], boxes["fp32"], ap8, ap32)
        rows.append(
            {
                "config": name,
                "int8_config": vars(CONFIGS[name]),
                "gate": gate.to_dict(),
                "passes": gate.ok(),
                "failures": gate.failures(),
                "fp32": speed["fp32"],
                "int8": speed[name],
                "int8_over_fp32": speed[name]["vs_fp32"],
            }
        )
    return {
        "checkpoint": path.name,
        "checkpoint_metrics": ckpt.metrics,
        "profile": ckpt.profile.name,
        "stack": model.stack,
        "width": model.config.detector.width,
        "n_r": n_r,
        "frames": len(test),
        "calibration_frames": len(calib),
        "rows": rows,
    }


def speed_case(profile: str, width: int, n_r: int, args: Any) -> dict[str, Any]:
    """Every config on random weights of one size: latency only."""
    p = load_profile(profile)
    torch.manual_seed(0)
    cfg = ModelConfig(detector=DetectorConfig(stack="R", width=width))
    model = DeeperRadarModel(p, cfg).eval()
    ds = SyntheticDataset(p, "test", seed=0, size=args.frames)
    rx = choose_rx(model.mimo, n_r=n_r).rx
    deploy = DeployModel(model, rx).eval()
    feeds = []
    for i in range(args.frames):
        s = ds[i]
        feeds.append(deploy_feeds(deploy, quantize(s.adc, p), s.image, s.lidar_grid))
    fp32 = export_onnx(deploy, feeds[0])
    sessions, quant_s = _int8_sessions(fp32, feeds, args.threads)
    speed = interleaved(sessions, feeds, args.repeats)
    rows = [
        {
            "config": name,
            "fp32": speed["fp32"],
            "int8": speed[name],
            "int8_over_fp32": speed[name]["vs_fp32"],
            "min_over_min": speed[name]["min_ms"] / speed["fp32"]["min_ms"],
            "quantise_s": quant_s[name],
        }
        for name in CONFIGS
    ]
    share = conv_share(to_bytes(fp32), feeds, args.threads)
    return {
        "profile": profile,
        "width": width,
        "n_r": n_r,
        "frames": args.frames,
        "fp32_kernel_share": share,
        "rows": rows,
    }


def _gate_cell(row: dict[str, Any]) -> str:
    return "PASS" if row["passes"] else "FAIL: " + "; ".join(row["failures"])


def markdown(res: dict[str, Any]) -> str:
    flags = ", ".join(f"{k} {'yes' if v else 'no'}" for k, v in res["cpu_int8_flags"].items())
    prov = res["provenance"]
    lines = [
        f"INT8 vs fp32, ONNX Runtime {prov['versions']['onnxruntime']} at {res['threads']} "
        f"thread(s), median (min) ms per frame over {res['repeats']} interleaved rounds (int8 / "
        "fp32: the median of the per-round ratios); CPU "
        f"{prov['cpu_model']} ({flags}); commit {str(prov['commit'])[:10]}"
        f"{' (dirty)' if prov['dirty'] else ''}; load {res['loadavg_before'][0]:.1f} -> "
        f"{res['loadavg_after'][0]:.1f} on {prov['logical_cores']} cores.",
        "",
    ]
    for case in res["gate"]:
        lines += [
            f"**gate: trained {case['profile']} {case['stack']} (width {case['width']}), "
            f"n_R {case['n_r']}, {case['frames']} held-out frames, "
            f"{case['calibration_frames']} calibration frames**",
            "",
            "| config | fp32 ms | int8 ms | int8 / fp32, paired | AP3D fp32 | AP3D int8 | "
            "APBEV fp32 | APBEV int8 | recall | precision | same frames | count changed | gate |",
            "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---|",
        ]
        for r in case["rows"]:
            g, ap = r["gate"], r["gate"]["ap"]
            lines.append(
                f"| {r['config']} | {r['fp32']['median_ms']:.2f} ({r['fp32']['min_ms']:.2f}) | "
                f"{r['int8']['median_ms']:.2f} ({r['int8']['min_ms']:.2f}) | "
                f"{r['int8_over_fp32']:.2f}x | {ap['ap3d_fp32']:.2f} | {ap['ap3d_int8']:.2f} | "
                f"{ap['apbev_fp32']:.2f} | {ap['apbev_int8']:.2f} | {g['recall']:.3f} | "
                f"{g['precision']:.3f} | {g['same_frames']:.2f} | "
                f"{g['count_changed_frames']}/{g['frames']} | {_gate_cell(r)} |"
            )
        lines.append("")
    for case in res["speed"]:
        lines += [
            f"**speed: {case['profile']}, random weights, width {case['width']}, "
            f"n_R {case['n_r']}**: Conv kernels are "
            f"{100 * case['fp32_kernel_share']['conv']:.0f} % of the fp32 graph's kernel time",
            "",
            "| config | fp32 ms | int8 ms | int8 / fp32, paired | min / min |",
            "|---|---:|---:|---:|---:|",
        ]
        for r in case["rows"]:
            lines.append(
                f"| {r['config']} | {r['fp32']['median_ms']:.2f} ({r['fp32']['min_ms']:.2f}) | "
                f"{r['int8']['median_ms']:.2f} ({r['int8']['min_ms']:.2f}) | "
                f"{r['int8_over_fp32']:.2f}x | {r['min_over_min']:.2f}x |"
            )
        lines.append("")
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--checkpoint", type=Path, action="append", default=[], help="trained model")
    ap.add_argument("--gate-frames", type=int, default=64, help="held-out frames for the gate")
    ap.add_argument("--calib-frames", type=int, default=16)
    ap.add_argument("--profiles", nargs="*", default=["mini", "radial"])
    ap.add_argument("--widths", type=int, nargs="+", default=[16], help="detector widths")
    n_r = ap.add_argument("--n-r", type=int, default=7)
    add_old_spelling(ap, "--n-rx", n_r)
    ap.add_argument("--frames", type=int, default=3, help="simulated frames per speed case")
    ap.add_argument("--repeats", type=int, default=20)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--out", type=Path, default=Path(__file__).with_name("results"))
    ap.add_argument("--markdown-only", action="store_true", help="re-render OUT/int8.md")
    args = ap.parse_args()
    if args.markdown_only:
        md = markdown(json.loads((args.out / "int8.json").read_text()))
        write_markdown("int8", md, args.out)
        print(md)
        return
    torch.set_num_threads(args.threads)
    load_before = os.getloadavg()
    gate = [
        gate_case(path, args.n_r, args.gate_frames, args.calib_frames, args)
        for path in args.checkpoint
    ]
    speed = [
        speed_case(prof, width, args.n_r, args) for prof in args.profiles for width in args.widths
    ]
    res = {
        "provenance": provenance(threads=args.threads),
        "cpu_int8_flags": cpu_int8_flags(),
        "threads": args.threads,
        "repeats": args.repeats,
        "loadavg_before": load_before,
        "loadavg_after": os.getloadavg(),
        "gate": gate,
        "speed": speed,
    }
    md = markdown(res)
    print(md)
    write_results("int8", res, md, args.out)


if __name__ == "__main__":
    main()
