"""Where a radial frame's CPU goes end to end: link path, ONNX Runtime per op, 1 vs 2 threads.

    python bench/runtime_cpu.py                    # radial R, n_R 7 and 16
    python bench/runtime_cpu.py --n-r 16 --stacks R,R+C

Uses the exports bench/runtime.py prepares (same ``--work``, built here if missing).
Measured per frame, as CPU time of this process (``getrusage``: what a frame costs whatever
the machine's load, unlike wall time):

- the runtime's side (median over frames), old and new on the same datagrams in the same
  run: commit 31441bc's
  receive path (``recv_into`` + a bytes copy per datagram, its ``Reassembler.push`` per
  datagram, imported from ``git show 31441bc:runtime/reassembly.py``) and today's
  (``recvmmsg`` straight into ``DatagramBatch`` slots, ``Reassembler.push_batch``), the
  latter without and with the SecOC frame MAC, and the MAC's own cost per frame;
- paced runs at 10 Hz n_R 16 and 20 Hz n_R 7 (``--paced-s``): streamer -> receiver -> ORT
  in this process, fps, drops, latency p50/p99;
- ONNX Runtime, the whole exported graph with the runtime's ``SessionConfig``: CPU and wall
  per run at intra-op 1 and 2 threads, and ``OLD_COMMIT``'s graph of the same checkpoint (its
  own export, bench/graph_speed.py's) at 1 thread, interleaved in every round; the per-op
  profile (1 thread) by op type and its top ops.

The old total is ``OLD_COMMIT`` whole: its receive path, its reassembler and its graph; the new
total is today's receive path (MAC on), reassembler and graph. This tree's graph is exported
afresh on every run (a cached export would time the graph of whichever tree made it); the old
commit's is cached under ``--work``.

Writes bench/results/runtime_cpu.{json,md} with provenance and the load average.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import importlib.util
import json
import multiprocessing
import os
import resource
import shutil
import socket
import statistics
import subprocess
import sys
import tempfile
import threading
import time
import zlib
from pathlib import Path
from typing import Any

import numpy as np
import onnxruntime as ort
from ort_profile import op_summary
from record import load_average, provenance, write_results

from deeperradar.hwconfig import load_profile
from deeperradar.hwconfig.adc import frame_nbytes
from deeperradar.hwconfig.adc_auth import AdcMacKey
from deeperradar.hwconfig.cli_common import add_old_spelling
from deeperradar.hwconfig.emu.adc_stream import AdcStreamer
from deeperradar.hwconfig.profile import Profile
from deeperradar.hwconfig.udp_packets import (
    FrameHeader,
    frame_record,
    indices_to_mask,
    packetize,
    record_mac_ok,
)
from deeperradar.runtime.datagram_batch import HAVE_RECVMMSG, SLOT_NBYTES, DatagramBatch
from deeperradar.runtime.frame_queue import FrameQueue
from deeperradar.runtime.reassembly import AssembledFrame, Reassembler
from deeperradar.runtime.runner import SessionConfig
from deeperradar.runtime.stats import DropReason, LinkStats
from deeperradar.runtime.udp_receiver import UdpReceiver

sys.path.insert(0, str(Path(__file__).resolve().parent))
import graph_speed as gs_bench  # noqa: E402  (bench/graph_speed.py: the old commit's export)

import runtime as rt_bench  # noqa: E402  (bench/runtime.py: its cached checkpoint)

RESULTS = Path(__file__).resolve().parent / "results"
REPO = Path(__file__).resolve().parent.parent


def _cpu() -> float:
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


OLD_COMMIT = "31441bc"  # the receive path and graph before issue 25


def old_reassembler(work: Path) -> Any:
    """``Reassembler`` of ``OLD_COMMIT``'s runtime/reassembly.py (``git show`` into ``work``),
    imported beside today's package: it parses with today's hwconfig, as it did then."""
    src = subprocess.run(
        ["git", "-C", str(REPO), "show", f"{OLD_COMMIT}:runtime/reassembly.py"],
        check=True, capture_output=True, text=True,
    ).stdout  # fmt: skip
    path = work / "reassembly_31441bc.py"
    path.write_text(src)
    spec = importlib.util.spec_from_file_location("deeperradar.runtime._reassembly_old", path)
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod
    spec.loader.exec_module(mod)
    return mod.Reassembler


def _datagrams(
    n_r: int, frames: int, key: AdcMacKey | None
) -> tuple[list[bytes], list[list[bytes]]]:
    """``frames`` radial records of ``n_r`` Rx (sealed with ``key``) and their datagrams."""
    p = load_profile("radial")
    rx = tuple(range(n_r))
    rng = np.random.default_rng(0)
    adc = rng.integers(-400, 400, frame_nbytes(p, n_r) // 2).astype(np.int16).tobytes()
    records = [
        frame_record(
            FrameHeader(i, indices_to_mask(rx), (1 << p.n_tx) - 1, len(adc), p.profile_id, i),
            adc,
            key,
        )
        for i in range(frames)
    ]
    wire, seq, byte = [], 0, 0
    for rec in records:
        wire.append(packetize(rec, seq, byte))
        seq, byte = seq + len(wire[-1]), byte + len(rec)
    return records, wire


def _loopback(frame: list[bytes], batch: DatagramBatch | None) -> tuple[float, list[Any]]:
    """CPU s of receiving one frame's datagrams over loopback: one recv_into per datagram
    into a buffer (the old receiver, ``batch`` None), or recvmmsg straight into the batch's
    slots (non-blocking, drained per burst, as ``UdpReceiver._fill``); returns what was
    received (datagrams, or batches as (slots copy, lengths))."""
    recv = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    recv.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 25)
    recv.bind(("127.0.0.1", 0))
    if batch is None:
        recv.settimeout(0.05)  # as the old UdpReceiver: CPython polls before each recv
    else:
        recv.setblocking(False)
    send = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    got: list[Any] = []
    t = 0.0
    burst = 64 if batch is None else batch.capacity
    for i in range(0, len(frame), burst):
        for d in frame[i : i + burst]:
            send.sendto(d, recv.getsockname())
        if batch is None:  # one buffer per datagram, made before the clock starts
            bufs = [bytearray(SLOT_NBYTES) for _ in frame[i : i + burst]]
            sizes = []
        c0 = _cpu()
        if batch is None:
            for b in bufs:
                sizes.append(recv.recv_into(b))
        elif HAVE_RECVMMSG:  # as UdpReceiver._fill: one system call per batch
            batch.clear()
            while batch.receive(recv.fileno()) and batch.n < batch.capacity:
                pass
        else:
            n = 0
            with contextlib.suppress(BlockingIOError):
                while n < batch.capacity:
                    batch.lengths[n] = recv.recv_into(batch.views[n])
                    n += 1
            batch.n = n
        t += _cpu() - c0
        if batch is None:
            got += [memoryview(b)[:n] for b, n in zip(bufs, sizes, strict=True)]
        else:
            got.append((batch.slots[: batch.n].copy(), batch.lengths[: batch.n].copy()))
    recv.close()
    send.close()
    return t, got


def _per_frame(name: str, frames: int, step: Any) -> list[float]:
    """CPU s of ``step(i)`` for each frame ``i``; ``step`` returns the frames it completed."""
    times, done = [], 0
    for i in range(frames):
        c0 = _cpu()
        done += step(i)
        times.append(_cpu() - c0)
    if done != frames:
        raise SystemExit(f"{name}: {done} of {frames} frames")
    return times


def _old_side(
    p: Profile, rx: tuple[int, ...], wire: list[list[bytes]], old: Any
) -> dict[str, list[float]]:
    received = [_loopback(f, None) for f in wire]
    ra = old(p, rx)

    def push(i: int) -> int:
        return sum(
            type(r).__name__ == "AssembledFrame" for d in received[i][1] for r in ra.push(d, 1)
        )

    return {
        f"old {OLD_COMMIT}: recv_into per datagram (socket with timeout)": [t for t, _ in received],
        f"old {OLD_COMMIT}: Reassembler.push per datagram (parse, place, CRC-32)": _per_frame(
            "old reassembler", len(wire), push
        ),
    }


def _new_side(
    p: Profile, rx: tuple[int, ...], records: list[bytes], wire: list[list[bytes]],
    mac: AdcMacKey | None,
) -> dict[str, list[float]]:  # fmt: skip
    received = [_loopback(f, DatagramBatch(256)) for f in wire]
    ra = Reassembler(p, rx)
    if mac is not None:
        ra.set_mac_key(mac)

    def push(i: int) -> int:
        batches = received[i][1]
        now = time.time_ns()
        return sum(
            isinstance(r, AssembledFrame) for s, n in batches for r in ra.push_batch(s, n, now)
        )

    def check(i: int) -> int:
        return record_mac_ok(records[i], mac) if mac is not None else zlib.crc32(records[i]) >= 0

    tag = " (MAC on)" if mac is not None else ""
    return {
        f"new: {'recvmmsg' if HAVE_RECVMMSG else 'recv_into'} into batch slots{tag}": [
            t for t, _ in received
        ],
        f"new: Reassembler.push_batch (parse, place, CRC-32{', MAC' if mac else ''})": _per_frame(
            "batch reassembler" + tag, len(wire), push
        ),
        (
            "  of which the frame's MAC (BLAKE2b one-time key + Poly1305)"
            if mac is not None
            else "  of which the frame's CRC-32"
        ): _per_frame("check", len(wire), check),
    }


def link_costs(n_r: int, frames: int, old: Any) -> dict[str, float]:
    """CPU ms per frame (median over ``frames``: robust to a loaded machine's spikes) of the
    runtime's receive side at radial ``n_r``: the old path (``OLD_COMMIT``) and the new one
    on the same datagrams, the MAC's share, in one run."""
    p = load_profile("radial")
    rx = tuple(range(n_r))
    key = AdcMacKey(os.urandom(16))
    records, wire = _datagrams(n_r, frames, None)
    out = {**_old_side(p, rx, wire, old), **_new_side(p, rx, records, wire, None)}
    records, wire = _datagrams(n_r, frames, key)
    out.update(_new_side(p, rx, records, wire, key))
    return {k: 1e3 * statistics.median(v) for k, v in out.items()}


class _FixedSource:
    """An ADC source of a few fixed frames (the streamer caches their records)."""

    def __init__(self, profile: Profile, n: int = 4) -> None:
        self.profile = profile
        self._rng = np.random.default_rng(1)
        self._frames: dict[tuple[int, tuple[int, ...]], bytes] = {}
        self._n = n

    def frame(self, index: int, rx: tuple[int, ...], tx: tuple[int, ...]) -> bytes:
        key = (index % self._n, rx)
        if key not in self._frames:
            size = frame_nbytes(self.profile, len(rx)) // 2
            self._frames[key] = self._rng.integers(-400, 400, size).astype(np.int16).tobytes()
        return self._frames[key]

    def transmitters(self, tx: tuple[int, ...]) -> tuple[int, ...]:
        return tx

    def cache_key(self, index: int, rx: tuple[int, ...]) -> tuple[int, tuple[int, ...]]:
        return index % self._n, rx


def _radar_child(
    rate_hz: float, n_r: int, key: bytes, dest: tuple[str, int], seconds: float, conn: Any
) -> None:
    """The emulated radar in its own process (fork): says its source address, waits for go,
    streams for ``seconds``, says how many frames it sent."""
    prof = dataclasses.replace(load_profile("radial"), frame_rate_hz=rate_hz)
    with AdcStreamer(prof, _FixedSource(prof), dest, rx=tuple(range(n_r))) as radar:
        radar.set_mac(AdcMacKey(key))
        conn.send(radar.source_address)
        conn.recv()
        radar.start()
        time.sleep(seconds)
        radar.stop()
        conn.send((radar.frame_counter, radar.overruns))


def paced_case(n_r: int, rate_hz: float, seconds: float, model: bytes) -> dict[str, Any]:
    """The emulated radar (a forked process) at ``rate_hz`` (radial, ``n_r``, SecOC MAC on)
    -> ``UdpReceiver`` (the new path) -> drop-oldest queue of 2 -> ONNX Runtime (1 thread) on
    every frame: fps through ORT, drops by reason, latency radar timestamp -> ORT done
    (p50/p99), and the runtime's CPU ms per frame through ORT (this process: receive,
    reassembly, MAC, ORT; not the radar's)."""
    prof = dataclasses.replace(load_profile("radial"), frame_rate_hz=rate_hz)
    rx = tuple(range(n_r))
    key = os.urandom(16)
    stats = LinkStats()
    queue: FrameQueue[AssembledFrame] = FrameQueue(
        2, on_drop=lambda _f: stats.record_drop(DropReason.QUEUE_OVERFLOW)
    )
    reasm = Reassembler(prof, rx, stats=stats)
    reasm.set_mac_key(AdcMacKey(key))
    receiver = UdpReceiver(reasm, queue, stats)
    ctx = multiprocessing.get_context("fork")  # before any thread or ORT session here
    conn, child_conn = ctx.Pipe()
    child = ctx.Process(
        target=_radar_child, args=(rate_hz, n_r, key, receiver.address, seconds, child_conn)
    )
    child.start()
    receiver.radar = conn.recv()
    sess = ort.InferenceSession(
        model,
        SessionConfig(intra_op_threads=1).session_options(),
        providers=["CPUExecutionProvider"],
    )
    feeds = _feeds(sess)
    sess.run(None, feeds)
    latency: list[float] = []
    done_ns: list[int] = []
    stop = threading.Event()

    def consume() -> None:
        while not stop.is_set():
            f = queue.get(timeout=0.1)
            if f is None:
                continue
            stats.record_delivered()
            sess.run(None, feeds)
            latency.append((time.time_ns() - f.header.timestamp_ns) / 1e6)
            done_ns.append(time.monotonic_ns())

    worker = threading.Thread(target=consume, daemon=True)
    with receiver:
        receiver.start()
        worker.start()
        c0 = _cpu()
        conn.send("go")
        sent, overruns = conn.recv()
        time.sleep(0.5)
        cpu = _cpu() - c0
        stop.set()
        worker.join()
    child.join()
    span = (done_ns[-1] - done_ns[0]) / 1e9 if len(done_ns) > 1 else 0.0
    lat = np.array(latency) if latency else np.array([np.nan])
    return {
        "n_r": n_r,
        "rate_hz": rate_hz,
        "frames_sent": sent,
        "radar_overruns": overruns,
        "frames_through_ort": len(latency),
        "fps": (len(done_ns) - 1) / span if span > 0 else None,
        "drops": {str(k): v for k, v in stats.drops.items() if v},
        "latency_ms_p50": float(np.percentile(lat, 50)),
        "latency_ms_p99": float(np.percentile(lat, 99)),
        "runtime_cpu_ms_per_frame": 1e3 * cpu / max(1, len(latency)),
    }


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


ORT_RUNS = {"threads_1": ("new", 1), "threads_2": ("new", 2), "old_threads_1": ("old", 1)}


def ort_threads(model: bytes, old_model: bytes, rounds: int) -> dict[str, Any]:
    """CPU and wall ms per run of the whole graph at intra-op 1 and 2 and of ``OLD_COMMIT``'s
    graph at 1, one run of each per round (the same load for all three); the median over rounds
    of the per-round CPU ratio new / old at 1 thread."""
    graphs = {"new": model, "old": old_model}
    sess = {
        key: ort.InferenceSession(
            graphs[which],
            SessionConfig(intra_op_threads=t).session_options(),
            providers=["CPUExecutionProvider"],
        )
        for key, (which, t) in ORT_RUNS.items()
    }
    feeds = _feeds(sess["threads_1"])
    for s in sess.values():
        s.run(None, feeds)
    wall: dict[str, list[float]] = {key: [] for key in sess}
    cpu: dict[str, list[float]] = {key: [] for key in sess}
    for _ in range(rounds):
        for key, s in sess.items():
            c0, t0 = _cpu(), time.perf_counter()
            s.run(None, feeds)
            wall[key].append(1e3 * (time.perf_counter() - t0))
            cpu[key].append(1e3 * (_cpu() - c0))
    out: dict[str, Any] = {
        key: {
            "wall_ms_median": statistics.median(wall[key]),
            "wall_ms_min": min(wall[key]),
            "cpu_ms_median": statistics.median(cpu[key]),
        }
        for key in sess
    }
    pairs = zip(cpu["threads_1"], cpu["old_threads_1"], strict=True)
    out["new_over_old_cpu"] = statistics.median(n / o for n, o in pairs if o > 0)
    return out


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
    return op_summary(events)


def markdown(doc: dict[str, Any]) -> str:
    prov = doc["provenance"]
    lines = [
        f"CPU per radial frame, end to end; commit {prov.get('commit', '?')[:7]}; load average "
        f"{prov['load_average_start'][0]:.1f} -> {prov['load_average_end'][0]:.1f} (a shared "
        "machine: CPU times barely move with the load, wall times do); CPU "
        f"{prov.get('cpu', {}).get('model', '?')} x{prov.get('cpu', {}).get('cpus', '?')}, "
        f"flags {' '.join(prov.get('cpu', {}).get('flags', []))}.",
        "",
    ]
    for case in doc["cases"]:
        lines += [f"**{case['stack']}, n_R {case['n_r']}**", "", "| step | CPU ms / frame |"]
        lines += ["|---|---:|"] + [f"| {k} | {v:.1f} |" for k, v in case["link"].items()]
        for key, (which, t) in ORT_RUNS.items():
            r = case["ort"][key]
            graph = f"old {OLD_COMMIT}: its graph" if which == "old" else "whole graph"
            lines.append(
                f"| ONNX Runtime, {graph}, intra-op {t} (wall median {r['wall_ms_median']:.0f}"
                f", min {r['wall_ms_min']:.0f} ms) | {r['cpu_ms_median']:.1f} |"
            )
        old, new, ratio = _totals(case)
        lines += [
            "",
            f"Runtime CPU per frame (recv + reassembly + ORT 1 thread): old {OLD_COMMIT} "
            f"{old:.1f} ms (its receive path, reassembler and graph), new {new:.1f} ms (MAC on), "
            f"new/old = {ratio:.2f}; ORT alone new/old = {case['ort']['new_over_old_cpu']:.2f} "
            "(median of the per-round ratios).",
        ]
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
    if doc.get("paced"):
        lines += [
            "Paced runs (emulated radar in its own process -> UdpReceiver -> queue of 2 -> ORT "
            "1 thread, MAC on; latency = radar timestamp -> ORT done; runtime CPU = this "
            "process per frame through ORT):",
            "",
            "| n_R | rate Hz | sent (radar overruns) | through ORT | fps | drops "
            "| latency p50 / p99 ms | runtime CPU ms / frame |",
            "|---:|---:|---:|---:|---:|---|---:|---:|",
        ]
        for c in doc["paced"]:
            fps = "-" if c["fps"] is None else f"{c['fps']:.1f}"
            lines.append(
                f"| {c['n_r']} | {c['rate_hz']:g} | {c['frames_sent']} ({c['radar_overruns']}) | "
                f"{c['frames_through_ort']} | {fps} | {c['drops'] or 0} | "
                f"{c['latency_ms_p50']:.0f} / {c['latency_ms_p99']:.0f} | "
                f"{c['runtime_cpu_ms_per_frame']:.0f} |"
            )
        lines.append("")
    return "\n".join(lines)


def _totals(case: dict[str, Any]) -> tuple[float, float, float]:
    """Old and new runtime CPU per frame: each side's link steps and its own graph at 1 thread."""
    link, ort_ms = case["link"], case["ort"]
    old = sum(v for k, v in link.items() if k.startswith("old "))
    old += ort_ms["old_threads_1"]["cpu_ms_median"]
    new = sum(v for k, v in link.items() if k.startswith("new") and "MAC" in k)
    new += ort_ms["threads_1"]["cpu_ms_median"]
    return old, new, new / old


def cpu_info() -> dict[str, Any]:
    """CPU model and the flags that matter for these kernels (from /proc/cpuinfo)."""
    model, flags = "?", set()
    with contextlib.suppress(OSError):
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name") and model == "?":
                model = line.split(":", 1)[1].strip()
            if line.startswith("flags") and not flags:
                flags = set(line.split(":", 1)[1].split())
    wanted = ("avx2", "avx512f", "avx512bw", "avx512_vnni", "avx_vnni", "avx512_bf16", "amx_tile",
              "sha_ni", "pclmulqdq", "vpclmulqdq", "aes")  # fmt: skip
    return {"model": model, "cpus": os.cpu_count(), "flags": [f for f in wanted if f in flags]}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--work", type=Path, default=Path("/tmp/deeperradar-bench-runtime"))
    ap.add_argument("--stacks", default="R")
    n_r = ap.add_argument("--n-r", default="7,16")
    add_old_spelling(ap, "--n-rx", n_r)
    ap.add_argument("--frames", type=int, default=5, help="link frames per case")
    ap.add_argument("--rounds", type=int, default=8, help="ORT runs per thread count")
    ap.add_argument("--out", type=Path, default=RESULTS)
    ap.add_argument("--paced-s", type=float, default=6.0, help="seconds per paced case (0: none)")
    args = ap.parse_args()
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    prov = {
        **provenance(threads="OMP_NUM_THREADS=1; ORT 1 and 2 (the table's columns)"),
        "cpu": cpu_info(),
    }
    work = Path(tempfile.mkdtemp(prefix="runtime_cpu_old_"))
    try:
        return _run(args, prov, work)
    finally:
        shutil.rmtree(work, ignore_errors=True)


def _run(args: argparse.Namespace, prov: dict[str, Any], work: Path) -> int:
    old = old_reassembler(work)
    tree = gs_bench.baseline_tree(OLD_COMMIT, work / "tree")
    cases = []
    models: dict[int, bytes] = {}
    for stack in args.stacks.split(","):
        ckpt = rt_bench.checkpoint(args.work, "radial", stack)
        for n_r in (int(v) for v in args.n_r.split(",")):
            onnx_bytes = gs_bench.export(ckpt, n_r, work / f"new_{stack}_{n_r}", None)
            old_bytes = gs_bench.export(
                ckpt, n_r, args.work / f"old_{OLD_COMMIT}_{stack}_{n_r}", tree
            )
            models.setdefault(n_r, onnx_bytes)
            case = {
                "stack": stack,
                "n_r": n_r,
                "link": link_costs(n_r, args.frames, old),
                "ort": ort_threads(onnx_bytes, old_bytes, args.rounds),
                "ops": ort_ops(onnx_bytes, 5),
            }
            cases.append(case)
            print(markdown({"provenance": {**prov, "load_average_end": os.getloadavg()},
                            "cases": [case]}), flush=True)  # fmt: skip
    paced = [
        paced_case(n_r, rate, args.paced_s, models[n_r])
        for n_r, rate in ((16, 10.0), (7, 20.0))
        if n_r in models and args.paced_s > 0
    ]
    doc = {"provenance": prov, "cases": cases, "paced": paced}
    write_results(
        "runtime_cpu",
        doc,
        markdown({**doc, "provenance": {**prov, "load_average_end": load_average()}}),
        args.out,
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
