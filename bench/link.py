"""Radar link benchmark: UDP frame throughput per profile and n_R, loss handling, CAN config time.

    python bench/link.py            # full run (~2-3 min on 2 cores)
    python bench/link.py --quick    # 2 s per case, smoke test
    python bench/link.py --config-only   # CAN configuration time only (~10 s)

Per case (radial 5 Hz, mini 10 Hz; n_R in {3, 7, 16}) a fresh Python process runs the
runtime's receive side (``UdpReceiver`` -> ``Reassembler`` -> ``FrameQueue`` -> a consumer
that counts deliveries) while a forked child process is the emulated radar's streamer
(``AdcStreamer`` + ``SimulatedSource``, ring pre-filled). Measured: frames sent / delivered /
dropped by reason, delivered fps vs the profile's rate, datagrams sent vs received, latency
(sensor timestamp in the frame header -> dequeued by the consumer, same-host wall clock),
and peak RSS from ``resource.getrusage`` (``ru_maxrss``) of the receiving process and of
the streamer process separately.

The loss cases (mini) inject 0.2 % datagram loss, 1 % duplicates and 2 % reordering and
check that every frame sent is accounted for (delivered or dropped with a reason) and that
no delivered frame differs from what was sent.

Configuration time: ``RadarLink.configure()`` (sync -> stop -> channels -> 3 profile pages ->
apply, each acked -> status readback verified) and ``configure() + start()`` against the
emulated radar's CAN node on a python-can ``virtual`` bus, 20 trials, without and with SecOC
authentication (each host frame followed by its RADAR_AUTH); plus the cost of one MAC.
``--config-only`` runs just that part (bench/results/link_config.{json,md}).

Writes bench/results/link.json and bench/results/link.md and prints the Markdown table.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import resource
import statistics
import subprocess
import sys
import threading
import time
import uuid
from pathlib import Path
from typing import Any

from record import provenance, write_results

RESULTS = Path(__file__).resolve().parent / "results"
N_RX = (3, 7, 16)


def layout(n_r: int, total: int = 16) -> list[int]:
    """n_r receivers spread over the array (ascending)."""
    return sorted({round(i * (total - 1) / (n_r - 1)) for i in range(n_r)})


def _stream(
    profile_name: str, rx: list[int], port: int, seconds: float, faults: dict[str, Any], out: Any
) -> None:
    from deeperradar.hwconfig import load_profile
    from deeperradar.hwconfig.emu.adc_stream import AdcStreamer, SimulatedSource, StreamFaults

    profile = load_profile(profile_name)
    src = SimulatedSource(profile, seed=0)
    tx = tuple(range(profile.n_tx))
    for i in range(src.ring_size(len(rx))):
        src.frame(i, tuple(rx), tx)  # pre-fill the ring: synthesis is not what we measure
    st = AdcStreamer(profile, src, ("127.0.0.1", port), rx=rx, faults=StreamFaults(**faults))
    st.start()
    time.sleep(seconds)
    st.stop()
    st.close()
    out.put(
        {
            "frames_sent": st.frame_counter,
            "datagrams_sent": st.packets_sent,
            "bytes_sent": st.bytes_sent,
            "overruns": st.overruns,
            "send_errors": st.send_errors,
            "peak_rss_mib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
        }
    )


def run_case(profile_name: str, n_r: int, seconds: float, faults: dict[str, Any]) -> dict[str, Any]:
    """One case, in this process: receiver here, streamer in a forked child."""
    from deeperradar.hwconfig import load_profile
    from deeperradar.hwconfig.emu.adc_sources import SimulatedSource
    from deeperradar.runtime.frame_queue import FrameQueue
    from deeperradar.runtime.pipeline import consume, drain_unconsumed
    from deeperradar.runtime.reassembly import AssembledFrame, Reassembler
    from deeperradar.runtime.stats import DropReason, LinkStats
    from deeperradar.runtime.udp_receiver import UdpReceiver

    profile = load_profile(profile_name)
    rx = layout(n_r, profile.n_rx)
    ctx = mp.get_context("fork")  # before any thread starts in this process
    result_q = ctx.Queue()
    stats = LinkStats()
    queue: FrameQueue[AssembledFrame] = FrameQueue(
        8, on_drop=lambda _f: stats.record_drop(DropReason.QUEUE_OVERFLOW)
    )
    receiver = UdpReceiver(Reassembler(profile, rx, stats=stats), queue, stats, port=0)
    child = ctx.Process(
        target=_stream, args=(profile_name, rx, receiver.address[1], seconds, faults, result_q)
    )
    child.start()
    receiver.start()
    corrupt = 0
    verify = bool(faults)
    src = SimulatedSource(profile, seed=0) if verify else None
    tx = tuple(range(profile.n_tx))

    def check_frame(f: AssembledFrame) -> None:
        nonlocal corrupt
        if src is not None and bytes(f.adc_bytes) != src.frame(f.frame_counter, tuple(rx), tx):
            corrupt += 1

    stop = threading.Event()
    consumer = threading.Thread(
        target=consume,
        args=(queue, stats, check_frame),
        kwargs={"stop": stop.is_set},
        daemon=True,
    )
    consumer.start()
    sender = result_q.get(timeout=seconds + 120)
    child.join()
    time.sleep(0.3)  # let the last frame arrive
    stop.set()
    consumer.join()
    receiver.close()
    drain_unconsumed(queue, stats)
    d = stats.as_dict()
    return {
        "profile": profile_name,
        "n_r": n_r,
        "rx": rx,
        "seconds": seconds,
        "faults": faults,
        "frame_mib": (profile.n_chirp * profile.n_sample * n_r * 4) / 2**20,
        "target_fps": profile.frame_rate_hz,
        "fps": d["fps"],
        "frames_sent": sender["frames_sent"],
        "frames_delivered": d["frames_delivered"],
        "frames_dropped": d["frames_dropped"],
        "drops": {k: v for k, v in d["drops"].items() if v},
        "accounted": d["frames_delivered"] + d["frames_dropped"],
        "corrupt_delivered": corrupt,
        "datagrams_sent": sender["datagrams_sent"],
        "datagrams_received": d["packets"]["received"],
        "datagram_kinds": d["packets"],
        "latency_p50_ms": d["radar_to_dequeue_p50_ms"],
        "latency_p99_ms": d["radar_to_dequeue_p99_ms"],
        "sender_overruns": sender["overruns"],
        "rcvbuf_bytes": receiver.rcvbuf_effective,
        "peak_rss_receiver_mib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
        "peak_rss_streamer_mib": sender["peak_rss_mib"],
    }


def config_timing(trials: int) -> dict[str, Any]:
    """Seconds from configure() call to verified readback (and to verified RUNNING).

    Per profile, without and with SecOC authentication (key shared by host and radar), on a
    fresh virtual bus per trial; also the host frames one configure() puts on the bus.
    """
    from deeperradar.hwconfig import load_profile, secoc
    from deeperradar.hwconfig.channels import ChannelConfig
    from deeperradar.hwconfig.emu.emulator import NullStreamer, RadarEmulator
    from deeperradar.runtime.can_bus import open_bus
    from deeperradar.runtime.radar_link import RadarLink

    out: dict[str, Any] = {}
    for name in ("mini", "radial"):
        profile = load_profile(name)
        for auth in (False, True):
            key = secoc.SecOcKey.generate() if auth else None
            cfg, both, host_frames = [], [], []
            for i in range(trials):
                channel = f"bench-{uuid.uuid4().hex[:8]}"
                radar_bus = open_bus("virtual", channel)
                host_bus = open_bus("virtual", channel)
                spy = open_bus("virtual", channel)
                emu = RadarEmulator(radar_bus, profile, NullStreamer(), key=key)
                emu.start()
                config = ChannelConfig.for_profile(profile, layout(N_RX[i % 3], profile.n_rx))
                link = RadarLink(host_bus, profile, config, key=key, stall_timeout_s=float("inf"))
                t0 = time.perf_counter()
                link.configure()
                t1 = time.perf_counter()
                link.start()
                t2 = time.perf_counter()
                cfg.append(t1 - t0)
                both.append(t2 - t0)
                host_ids = {0x100, 0x101, 0x102, 0x103}
                sent = []
                while (msg := spy.recv(0.0)) is not None:
                    sent.append(msg.arbitration_id in host_ids)
                host_frames.append(sum(sent))
                link.close()
                emu.stop()
                for bus in (radar_bus, host_bus, spy):
                    bus.shutdown()
            out[f"{name}{' auth' if auth else ''}"] = {
                "profile": name,
                "auth": auth,
                "trials": trials,
                "configure_ms_median": statistics.median(cfg) * 1e3,
                "configure_ms_max": max(cfg) * 1e3,
                "configure_start_ms_median": statistics.median(both) * 1e3,
                "configure_start_ms_max": max(both) * 1e3,
                "host_frames_configure_start": statistics.median(host_frames),
            }
    return out


def mac_timing(n: int = 20_000) -> dict[str, float]:
    """Microseconds per truncated AES-CMAC (host side) and per verification (radar side)."""
    from deeperradar.hwconfig import can_codec as cc
    from deeperradar.hwconfig import secoc

    key = secoc.SecOcKey.generate()
    arb, payload = cc.encode("RADAR_CMD", {"CMD": cc.Command.APPLY}, 3)
    t0 = time.perf_counter()
    for fv in range(1, n + 1):
        secoc.mac40(key, arb, payload, fv)
    t1 = time.perf_counter()
    verifier = secoc.FreshnessVerifier(key)
    macs = [secoc.mac40(key, arb, payload, fv) for fv in range(1, n + 1)]
    t2 = time.perf_counter()
    for fv, mac in zip(range(1, n + 1), macs, strict=True):
        verifier.verify(arb, payload, fv % 4096, mac)
    t3 = time.perf_counter()
    return {"mac_us": (t1 - t0) / n * 1e6, "verify_us": (t3 - t2) / n * 1e6, "n": n}


def config_markdown(config: dict[str, Any], mac: dict[str, float]) -> str:
    lines = [
        "| profile | auth | configure() verified, median / max ms "
        "| + start() verified, median / max ms | host frames |",
        "|---|---|---|---|---|",
    ]
    for t in config.values():
        lines.append(
            f"| {t['profile']} | {'SecOC' if t['auth'] else 'off'} "
            f"| {t['configure_ms_median']:.1f} / {t['configure_ms_max']:.1f} "
            f"| {t['configure_start_ms_median']:.1f} / {t['configure_start_ms_max']:.1f} "
            f"| {t['host_frames_configure_start']:.0f} |"
        )
    lines += [
        "",
        f"AES-128-CMAC (40-bit truncated): {mac['mac_us']:.1f} us per MAC, "
        f"{mac['verify_us']:.1f} us per verification ({mac['n']} each).",
    ]
    return "\n".join(lines)


def _fmt(v: float | None, spec: str = ".1f") -> str:
    return "-" if v is None else format(v, spec)


def markdown(results: dict[str, Any]) -> str:
    lines = [
        "| profile | n_R | frame MiB | target fps | fps | sent | delivered | dropped "
        "| datagrams lost | radar -> dequeued p50 / p99 ms | peak RSS rx / tx MiB |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for c in results["throughput"]:
        lost = c["datagrams_sent"] - c["datagrams_received"]
        drops = ", ".join(f"{k} {v}" for k, v in c["drops"].items()) or "0"
        lines.append(
            f"| {c['profile']} | {c['n_r']} | {c['frame_mib']:.2f} | {c['target_fps']:.0f} "
            f"| {_fmt(c['fps'], '.2f')} | {c['frames_sent']} | {c['frames_delivered']} | {drops} "
            f"| {lost} / {c['datagrams_sent']} | {_fmt(c['latency_p50_ms'])} / "
            f"{_fmt(c['latency_p99_ms'])} | {c['peak_rss_receiver_mib']:.0f} / "
            f"{c['peak_rss_streamer_mib']:.0f} |"
        )
    lines += [
        "",
        "Injected faults (mini; 0.2 % loss, 1 % duplicates, 2 % reordering):",
        "",
        "| n_R | sent | delivered | dropped by reason | accounted | corrupt delivered |",
        "|---|---|---|---|---|---|",
    ]
    for c in results["faults"]:
        drops = ", ".join(f"{k} {v}" for k, v in c["drops"].items()) or "0"
        lines.append(
            f"| {c['n_r']} | {c['frames_sent']} | {c['frames_delivered']} | {drops} "
            f"| {c['accounted']} | {c['corrupt_delivered']} |"
        )
    lines += [
        "",
        "CAN configuration on a `virtual` bus (emulated radar node):",
        "",
        config_markdown(results["config"], results["mac"]),
    ]
    return "\n".join(lines)


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true", help="2 s per case")
    p.add_argument(
        "--config-only",
        action="store_true",
        help="only the CAN configuration timing (-> link_config.json/.md)",
    )
    p.add_argument("--trials", type=int, default=20, help="configuration trials per case")
    p.add_argument("--case", help=argparse.SUPPRESS)  # internal: profile:n_r:seconds:faults
    p.add_argument("--out", type=Path, default=RESULTS)
    args = p.parse_args()
    if args.case:
        name, n, secs, faults = args.case.split(":", 3)
        print(json.dumps(run_case(name, int(n), float(secs), json.loads(faults))))
        return 0

    if args.config_only:
        results = {
            "provenance": provenance(threads="one CAN reader, one receive thread"),
            "config": config_timing(args.trials),
            "mac": mac_timing(),
            "host": {"quick": args.quick},
        }
        table = config_markdown(results["config"], results["mac"])
        print(table)
        md = "# CAN configuration time (virtual bus)\n\n" + table + "\n"
        write_results("link_config", results, md, args.out)
        return 0

    fault_spec = {"drop": 0.002, "duplicate": 0.01, "reorder": 0.02, "seed": 1}
    plan = [("radial", n, 2.0 if args.quick else 10.0, {}) for n in N_RX]
    plan += [("mini", n, 2.0 if args.quick else 5.0, {}) for n in N_RX]
    plan += [("mini", n, 2.0 if args.quick else 4.0, fault_spec) for n in N_RX]
    prov = provenance(threads="one CAN reader, one receive thread")
    results: dict[str, Any] = {"provenance": prov, "throughput": [], "faults": []}
    for name, n, secs, faults in plan:
        spec = f"{name}:{n}:{secs}:{json.dumps(faults)}"
        proc = subprocess.run(
            [sys.executable, __file__, "--case", spec], capture_output=True, text=True, check=False
        )
        if proc.returncode != 0:
            print(proc.stderr, file=sys.stderr)
            return 1
        case = json.loads(proc.stdout.strip().splitlines()[-1])
        results["faults" if faults else "throughput"].append(case)
        print(
            f"{name:6s} n_R={n:2d} {'faults' if faults else 'clean '}: "
            f"{case['frames_delivered']}/{case['frames_sent']} delivered, "
            f"fps {_fmt(case['fps'], '.2f')}",
            flush=True,
        )
    results["config"] = config_timing(args.trials)
    results["mac"] = mac_timing()
    results["host"] = {
        "quick": args.quick,
        "rss_source": "resource.getrusage ru_maxrss (peak, per process)",
        "latency": "frame header timestamp (sender time.time_ns) -> consumer dequeue",
    }
    table = markdown(results)
    print(table)
    write_results("link", results, "# Radar link benchmark\n\n" + table + "\n", args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
