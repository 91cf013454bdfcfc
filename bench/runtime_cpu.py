"""Where a radial frame's CPU goes end to end: link path, ONNX Runtime per op, 1 vs 2 threads.

    python bench/runtime_cpu.py                    # radial R, n_R 7 and 16
    python bench/runtime_cpu.py --n-rx 16 --stacks R,R+C

Uses the exports bench/runtime.py prepares (same ``--work``, built here if missing).
Measured per frame, as CPU time of this process (``getrusage``: what a frame costs whatever
the machine's load, unlike wall time):

- the emulator's side of the link, per step: sealing the record (CRC-32 + copy behind the
  header, which the streamer now does once per replay frame), cutting it into datagrams,
  ``sendmsg`` of each;
- the runtime's side: ``recv_into`` of each datagram and ``Reassembler.push`` (parse, place,
  the frame's CRC-32 at the end), on real loopback datagrams;
- ONNX Runtime, the whole exported graph with the runtime's ``SessionConfig``: CPU and wall
  per run at intra-op 1 and 2 threads, interleaved; the per-op profile (1 thread) by op type
  and its top ops.

Writes bench/results/runtime_cpu.{json,md} with provenance and the load average.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import socket
import statistics
import sys
import tempfile
import time
import zlib
from collections import defaultdict
from pathlib import Path
from typing import Any

import numpy as np
import onnxruntime as ort
from record import load_average, provenance, write_results

from deeperradar.hwconfig import load_profile
from deeperradar.hwconfig.adc import frame_nbytes
from deeperradar.hwconfig.udp_packets import (
    FrameHeader,
    frame_record,
    indices_to_mask,
    iter_packets,
)
from deeperradar.runtime.reassembly import AssembledFrame, Reassembler
from deeperradar.runtime.runner import SessionConfig

sys.path.insert(0, str(Path(__file__).resolve().parent))
import runtime as rt_bench  # noqa: E402  (bench/runtime.py: its cached exports)

RESULTS = Path(__file__).resolve().parent / "results"


def _cpu() -> float:
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def link_costs(n_rx: int, frames: int) -> dict[str, float]:
    """CPU ms per frame of each step of the ADC link at radial ``n_rx``."""
    p = load_profile("radial")
    rx = tuple(range(n_rx))
    rng = np.random.default_rng(0)
    adc = rng.integers(-400, 400, frame_nbytes(p, n_rx) // 2).astype(np.int16).tobytes()
    out: dict[str, float] = {}
    c0 = _cpu()
    records = [
        frame_record(
            FrameHeader(i, indices_to_mask(rx), (1 << p.n_tx) - 1, len(adc), p.profile_id, i), adc
        )
        for i in range(frames)
    ]
    out["emulator: seal the record (CRC-32 + copy), now once per replay frame"] = _cpu() - c0
    c0 = _cpu()
    packets, seq, byte = [], 0, 0
    for rec in records:
        packets.append(list(iter_packets(rec, seq, byte)))
        seq, byte = seq + len(packets[-1]), byte + len(rec)
    out["emulator: cut into datagrams"] = _cpu() - c0
    recv = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    recv.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 25)
    recv.bind(("127.0.0.1", 0))
    send = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    buf = bytearray(2048)
    received: list[bytes] = []
    t_send = t_recv = 0.0
    for frame in packets:
        for i in range(0, len(frame), 64):  # bursts the receive buffer holds
            c0 = _cpu()
            for head, payload in frame[i : i + 64]:
                send.sendmsg([head, payload], [], 0, recv.getsockname())
            c1 = _cpu()
            for _ in frame[i : i + 64]:
                n = recv.recv_into(buf)
                received.append(bytes(buf[:n]))
            t_send += c1 - c0
            t_recv += _cpu() - c1
    out["emulator: sendmsg per datagram"] = t_send
    out["runtime: recv_into per datagram (+ the bytes copy)"] = t_recv
    ra = Reassembler(p, rx)
    c0 = _cpu()
    done = sum(isinstance(r, AssembledFrame) for d in received for r in ra.push(d, time.time_ns()))
    out["runtime: Reassembler.push (parse, place, CRC-32)"] = _cpu() - c0
    if done != frames:
        raise SystemExit(f"reassembled {done} of {frames} frames")
    c0 = _cpu()
    for rec in records:
        zlib.crc32(rec)
    out["  of which the frame's CRC-32"] = _cpu() - c0
    return {k: 1e3 * v / frames for k, v in out.items()}


def _feeds(sess: ort.InferenceSession) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(0)
    feeds: dict[str, np.ndarray] = {}
    for i in sess.get_inputs():
        if i.type == "tensor(float)":
            feeds[i.name] = rng.random(i.shape).astype(np.float32)
        else:
            dtype = {"tensor(int16)": np.int16, "tensor(uint8)": np.uint8}[i.type]
            feeds[i.name] = rng.integers(0, 200, i.shape).astype(dtype)
    return feeds


def ort_threads(model: bytes, rounds: int) -> dict[str, Any]:
    """CPU and wall ms per run of the whole graph at intra-op 1 and 2, interleaved."""
    sess = {
        t: ort.InferenceSession(
            model,
            SessionConfig(intra_op_threads=t).session_options(),
            providers=["CPUExecutionProvider"],
        )
        for t in (1, 2)
    }
    feeds = _feeds(sess[1])
    for s in sess.values():
        s.run(None, feeds)
    wall: dict[int, list[float]] = {1: [], 2: []}
    cpu: dict[int, list[float]] = {1: [], 2: []}
    for _ in range(rounds):
        for t, s in sess.items():
            c0, t0 = _cpu(), time.perf_counter()
            s.run(None, feeds)
            wall[t].append(1e3 * (time.perf_counter() - t0))
            cpu[t].append(1e3 * (_cpu() - c0))
    return {
        f"threads_{t}": {
            "wall_ms_median": statistics.median(wall[t]),
            "wall_ms_min": min(wall[t]),
            "cpu_ms_median": statistics.median(cpu[t]),
        }
        for t in (1, 2)
    }


def ort_ops(model: bytes, repeats: int) -> dict[str, Any]:
    """Per-op kernel time (median over runs, 1 thread): by op type and the top 12 ops."""
    opts = SessionConfig(intra_op_threads=1).session_options()
    with tempfile.TemporaryDirectory() as tmp:
        opts.enable_profiling = True
        opts.profile_file_prefix = str(Path(tmp) / "ort")
        sess = ort.InferenceSession(model, opts, providers=["CPUExecutionProvider"])
        feeds = _feeds(sess)
        for _ in range(repeats + 1):
            sess.run(None, feeds)
        events = json.loads(Path(sess.end_profiling()).read_text())
    times: dict[str, list[float]] = defaultdict(list)
    meta: dict[str, tuple[str, list[Any]]] = {}
    for e in events:
        if e.get("cat") == "Node" and e["name"].endswith("_kernel_time"):
            name = e["name"][: -len("_kernel_time")]
            times[name].append(e["dur"] / 1e3)
            shapes = [next(iter(d.values())) for d in e["args"].get("output_type_shape", [])]
            meta[name] = (e["args"].get("op_name", "?"), shapes[:1])
    per = {n: statistics.median(v[1:] or v) for n, v in times.items()}
    by_type: dict[str, float] = defaultdict(float)
    for n, ms in per.items():
        by_type[meta[n][0]] += ms
    top = sorted(per.items(), key=lambda kv: -kv[1])[:12]
    return {
        "kernel_sum_ms": sum(per.values()),
        "by_op_type_ms": dict(sorted(by_type.items(), key=lambda kv: -kv[1])),
        "top_ops": [{"node": n, "op": meta[n][0], "output": meta[n][1], "ms": ms} for n, ms in top],
    }


def markdown(doc: dict[str, Any]) -> str:
    prov = doc["provenance"]
    lines = [
        f"CPU per radial frame, end to end; commit {prov.get('commit', '?')[:7]}; load average "
        f"{prov['load_average_start'][0]:.1f} -> {prov['load_average_end'][0]:.1f} (a shared "
        "machine: CPU times barely move with the load, wall times do).",
        "",
    ]
    for case in doc["cases"]:
        lines += [f"**{case['stack']}, n_R {case['n_rx']}**", "", "| step | CPU ms / frame |"]
        lines += ["|---|---:|"] + [f"| {k} | {v:.1f} |" for k, v in case["link"].items()]
        for t in (1, 2):
            r = case["ort"][f"threads_{t}"]
            lines.append(
                f"| ONNX Runtime, whole graph, intra-op {t} (wall median {r['wall_ms_median']:.0f}"
                f", min {r['wall_ms_min']:.0f} ms) | {r['cpu_ms_median']:.1f} |"
            )
        ops = case["ops"]
        lines += [
            "",
            f"ORT per op (1 thread, profiler kernel sum {ops['kernel_sum_ms']:.0f} ms): "
            + ", ".join(f"{k} {v:.1f}" for k, v in list(ops["by_op_type_ms"].items())[:8]),
            "",
            "| op | node | output | ms |",
            "|---|---|---|---:|",
        ]
        lines += [
            f"| {o['op']} | `{o['node']}` | {o['output']} | {o['ms']:.2f} |" for o in ops["top_ops"]
        ]
        lines.append("")
    return "\n".join(lines)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--work", type=Path, default=Path("/tmp/deeperradar-bench-runtime"))
    ap.add_argument("--stacks", default="R")
    ap.add_argument("--n-rx", default="7,16")
    ap.add_argument("--frames", type=int, default=5, help="link frames per case")
    ap.add_argument("--rounds", type=int, default=8, help="ORT runs per thread count")
    ap.add_argument("--out", type=Path, default=RESULTS)
    args = ap.parse_args()
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    prov = provenance(threads="OMP_NUM_THREADS=1; ORT 1 and 2 (the table's columns)")
    cases = []
    for stack in args.stacks.split(","):
        ckpt = rt_bench.checkpoint(args.work, "radial", stack)
        for n_rx in (int(v) for v in args.n_rx.split(",")):
            model = rt_bench.export(args.work, ckpt, "radial", stack, n_rx) / "model.onnx"
            onnx_bytes = model.read_bytes()
            case = {
                "stack": stack,
                "n_rx": n_rx,
                "link": link_costs(n_rx, args.frames),
                "ort": ort_threads(onnx_bytes, args.rounds),
                "ops": ort_ops(onnx_bytes, 5),
            }
            cases.append(case)
            print(markdown({"provenance": {**prov, "load_average_end": os.getloadavg()},
                            "cases": [case]}), flush=True)  # fmt: skip
    doc = {"provenance": prov, "cases": cases}
    write_results(
        "runtime_cpu",
        doc,
        markdown({**doc, "provenance": {**prov, "load_average_end": load_average()}}),
        args.out,
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
