"""Fault drill: the emulated radar and the runtime as two processes, a damaging UDP proxy between.

    python bench/faults.py                 # every fault, about 4 s of streaming each
    python bench/faults.py --quick         # 2 s each
    python bench/faults.py --only drop,bitflip

Needs root (a throw-away network namespace with only loopback, CAN between the processes
over ``udp_multicast``; the SecOC key goes to both through ``$DEEPERRADAR_CAN_KEY``). Per
fault, in that namespace:

    deeperradar-radar-emu --udp-dest 127.0.0.1:<proxy>      (mini, simulated, seed 0)
        --UDP--> proxy (this process: damages, drops, duplicates, delays, injects, stalls)
        --UDP--> deeperradar-run --udp-port <runtime> --rx 1,4,7,10 --duration S
                 --record REC --stats-json STATS

Measured per fault: frames the radar sent (distinct frame headers the proxy saw), frames
delivered and dropped by reason (the runtime's ``--stats-json``), corrupt frames delivered
(every frame kept by ``--record`` compared byte for byte with what the emulator's seeded
simulator produces; must be 0), unaccounted frames (sent - delivered - dropped, the
``stalled`` estimate left out: the radar's frame in flight at STOP may show as 1), the exit
code and the runtime's error line. Writes bench/results/faults.{json,md} and prints the
Markdown table.
"""

from __future__ import annotations

import argparse
import contextlib
import heapq
import json
import os
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Iterator
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from record import provenance, write_results

from deeperradar.hwconfig.can_options import DEFAULT_CHANNELS
from deeperradar.hwconfig.emu.process import emulator_process

RESULTS = Path(__file__).resolve().parent / "results"
REPO = Path(__file__).resolve().parent.parent
GROUP = DEFAULT_CHANNELS["udp_multicast"]
RX = (1, 4, 7, 10)
PACKET_HEADER_NBYTES = 10
MAX_PAYLOAD = 1456


@dataclass(frozen=True)
class Fault:
    """One drill case: what the proxy does to each datagram, and what happens to the radar."""

    name: str
    what: str  # for the table
    drop: float = 0.0
    duplicate: float = 0.0
    reorder: float = 0.0  # held back and sent after up to 16 later datagrams
    delay_ms: float = 0.0  # each datagram delayed by uniform(0, delay_ms)
    truncate: float = 0.0
    bitflip: float = 0.0  # one bit of the payload (not the packet header)
    header_flip: float = 0.0  # one bit of a frame header (the first 36 payload bytes)
    garbage: float = 0.0  # per datagram: also inject random bytes at a byte count far ahead
    shift: float = 0.0  # byte count moved by one datagram slot (+-1456)
    stall_after_s: float | None = None  # the proxy forwards nothing after this
    kill_after_s: float | None = None  # the radar process is SIGKILLed
    reboot_after_s: float | None = None  # the radar reboots (SIGUSR1) to its defaults
    run_args: tuple[str, ...] = ()


FAULTS = (
    Fault("none", "no fault"),
    Fault("drop", "1 % of datagrams lost", drop=0.01),
    Fault("duplicate", "5 % sent twice", duplicate=0.05),
    Fault("reorder", "5 % held back up to 16 datagrams", reorder=0.05),
    Fault("delay", "every datagram delayed 0..40 ms (reorders too)", delay_ms=40.0),
    Fault("truncate", "0.5 % cut short", truncate=0.005),
    Fault("bitflip", "0.5 % with one payload bit flipped", bitflip=0.005),
    Fault("header_flip", "10 % of frame headers with one bit flipped", header_flip=0.10),
    Fault("garbage", "3 % extra random datagrams, byte count far ahead", garbage=0.03),
    Fault("shift", "0.5 % with the byte count shifted one slot", shift=0.005),
    Fault(
        "mixed",
        "drop 1 %, dup 5 %, reorder 5 %, flip 0.3 %, garbage 1 %, shift 0.3 %",
        drop=0.01,
        duplicate=0.05,
        reorder=0.05,
        bitflip=0.003,
        garbage=0.01,
        shift=0.003,
    ),
    Fault("reboot", "radar reboots to its defaults after 1.5 s", reboot_after_s=1.5),
    Fault(
        "stalled",
        "stream stops after 1.5 s, radar keeps running",
        stall_after_s=1.5,
        run_args=("--stall-budget", "1.5", "--outage-budget-s", "10"),
    ),
    Fault(
        "killed",
        "radar process SIGKILLed after 1.5 s",
        kill_after_s=1.5,
        run_args=("--outage-budget-s", "1.5"),
    ),
)


# --------------------------------------------------------------------------- the proxy
@dataclass
class ProxyCounts:
    datagrams_in: int = 0
    datagrams_out: int = 0
    damaged: int = 0
    injected: int = 0
    frames_sent: set[int] = field(default_factory=set)  # frame counters the radar sent


class Proxy:
    """UDP from the radar to the runtime, with the fault applied to every datagram."""

    def __init__(self, fault: Fault, dest: tuple[str, int], seed: int = 0) -> None:
        self.fault = fault
        self.dest = dest
        self.rng = np.random.default_rng(seed)
        self.counts = ProxyCounts()
        self.rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.rx.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 8 << 20)
        self.rx.bind(("127.0.0.1", 0))
        self.rx.settimeout(0.05)
        self.tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.port = self.rx.getsockname()[1]
        self._held: list[tuple[int, bytes]] = []  # (release after this many datagrams, data)
        self._later: list[tuple[float, int, bytes]] = []  # (due time, n, data) for delay
        self._stop = threading.Event()
        self._t0: float | None = None
        self._thread = threading.Thread(target=self._run, name="proxy", daemon=True)

    def start(self) -> None:
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5)
        self.rx.close()
        self.tx.close()

    def _send(self, data: bytes) -> None:
        if self.fault.delay_ms > 0:
            due = time.monotonic() + self.rng.uniform(0, self.fault.delay_ms) / 1e3
            heapq.heappush(self._later, (due, self.counts.datagrams_out, data))
            return
        self._out(data)

    def _out(self, data: bytes) -> None:
        try:
            self.tx.sendto(data, self.dest)
            self.counts.datagrams_out += 1
        except OSError:
            pass  # the runtime has gone: nothing to forward to

    def _run(self) -> None:
        while not self._stop.is_set():
            now = time.monotonic()
            while self._later and self._later[0][0] <= now:
                self._out(heapq.heappop(self._later)[2])
            try:
                data = self.rx.recv(65536)
            except TimeoutError:
                continue
            except OSError:
                break
            if self._t0 is None:
                self._t0 = time.monotonic()
            self.counts.datagrams_in += 1
            payload = data[PACKET_HEADER_NBYTES:]
            if payload[:4] == b"DRF1" and len(payload) >= 12:
                self.counts.frames_sent.add(int.from_bytes(payload[8:12], "little"))
            f = self.fault
            if f.stall_after_s is not None and time.monotonic() - self._t0 > f.stall_after_s:
                continue
            self._apply(data)
            still: list[tuple[int, bytes]] = []
            for left, held in self._held:
                if left <= 1:
                    self._send(held)
                else:
                    still.append((left - 1, held))
            self._held = still

    def _apply(self, data: bytes) -> None:
        f, rng = self.fault, self.rng
        if f.garbage and rng.random() < f.garbage:
            off = int.from_bytes(data[4:10], "little") + 10**9 + int(rng.integers(0, 10**6))
            junk = rng.integers(0, 256, MAX_PAYLOAD, dtype=np.uint8).tobytes()
            head = int(rng.integers(0, 2**32)).to_bytes(4, "little") + off.to_bytes(6, "little")
            self._send(head + junk)
            self.counts.injected += 1
        if rng.random() < f.drop:
            self.counts.damaged += 1
            return
        buf = bytearray(data)
        damaged = False
        is_header = buf[PACKET_HEADER_NBYTES : PACKET_HEADER_NBYTES + 4] == b"DRF1"
        if f.truncate and rng.random() < f.truncate and len(buf) > PACKET_HEADER_NBYTES + 1:
            del buf[int(rng.integers(PACKET_HEADER_NBYTES + 1, len(buf))) :]
            damaged = True
        if f.bitflip and rng.random() < f.bitflip:
            bit = int(rng.integers(0, 8 * (len(buf) - PACKET_HEADER_NBYTES)))
            buf[PACKET_HEADER_NBYTES + bit // 8] ^= 1 << (bit % 8)
            damaged = True
        if f.header_flip and is_header and rng.random() < f.header_flip:
            bit = int(rng.integers(0, 8 * 36))
            buf[PACKET_HEADER_NBYTES + bit // 8] ^= 1 << (bit % 8)
            damaged = True
        if f.shift and rng.random() < f.shift:
            off = int.from_bytes(buf[4:10], "little")
            off = max(0, off + (MAX_PAYLOAD if rng.random() < 0.5 else -MAX_PAYLOAD))
            buf[4:10] = off.to_bytes(6, "little")
            damaged = True
        self.counts.damaged += damaged
        out = bytes(buf)
        if f.reorder and rng.random() < f.reorder:
            self._held.append((int(rng.integers(1, 17)), out))
        else:
            self._send(out)
        if f.duplicate and rng.random() < f.duplicate:
            self._send(out)


# --------------------------------------------------------------------------- one case
def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def genuine_frames() -> set[bytes]:
    """Every frame the emulated radar can send for RX: its seeded simulator's ring."""
    from deeperradar.hwconfig import load_profile
    from deeperradar.hwconfig.emu.adc_sources import SimulatedSource

    profile = load_profile("mini")
    sim = SimulatedSource(profile, seed=0)
    tx = tuple(range(profile.n_tx))
    return {sim.frame(i, RX, tx) for i in range(sim.ring_size(len(RX)))}


def run_case(fault: Fault, seconds: float, work: Path, env: dict[str, str]) -> dict[str, Any]:
    rt_port = _free_port()
    proxy = Proxy(fault, ("127.0.0.1", rt_port), seed=7)
    proxy.start()
    emu_args = [
        "--profile", "mini", "--can-interface", "udp_multicast", "--can-channel", GROUP,
        "--udp-dest", f"127.0.0.1:{proxy.port}", "--source", "sim", "--log-level", "ERROR",
    ]  # fmt: skip
    record, stats_path = work / f"{fault.name}_rec", work / f"{fault.name}_stats.json"
    try:
        with emulator_process(emu_args, env=env) as emu:
            run_cmd = [
                sys.executable, "-m", "deeperradar.runtime.cli", "--profile", "mini",
                "--can-interface", "udp_multicast", "--can-channel", GROUP,
                "--udp-port", str(rt_port), "--rx", ",".join(map(str, RX)),
                "--duration", str(seconds), "--record", str(record),
                "--stats-json", str(stats_path),
                *fault.run_args,
            ]  # fmt: skip
            t0 = time.monotonic()
            rt = subprocess.Popen(
                run_cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env
            )
            for after, action in (
                (fault.kill_after_s, lambda: emu.send_signal(signal.SIGKILL)),
                (fault.reboot_after_s, lambda: emu.send_signal(signal.SIGUSR1)),
            ):
                if after is not None:
                    # after the radar was configured: the runtime prints that line first
                    assert rt.stdout is not None
                    rt.stdout.readline()
                    time.sleep(after)
                    action()
            out, err = rt.communicate(timeout=seconds + 60)
            wall = time.monotonic() - t0
    finally:
        proxy.stop()
    stats = json.loads(stats_path.read_text()) if stats_path.exists() else {}
    corrupt, kept = _corrupt(record)
    drops = {k: v for k, v in stats.get("drops", {}).items() if v}
    real_drops = sum(v for k, v in drops.items() if k != "stalled")
    delivered = int(stats.get("frames_delivered", 0))
    errors = [ln for ln in err.splitlines() if ln.startswith("deeperradar-run: error:")]
    return {
        "fault": fault.name,
        "what": fault.what,
        "frames_sent": len(proxy.counts.frames_sent),
        "frames_delivered": delivered,
        "drops": drops,
        "unaccounted": len(proxy.counts.frames_sent) - delivered - real_drops,
        "corrupt_delivered": corrupt,
        "frames_recorded": kept,
        "exit_code": rt.returncode,
        "message": errors[-1].removeprefix("deeperradar-run: error: ") if errors else "",
        "events": stats.get("events", []),
        "link_events": stats.get("link_events", []),
        "packets": stats.get("packets", {}),
        "proxy": {k: v for k, v in asdict(proxy.counts).items() if k != "frames_sent"},
        "wall_s": round(wall, 2),
    }


_GENUINE: set[bytes] | None = None


def _corrupt(record: Path) -> tuple[int, int]:
    """(frames kept by --record that are not byte-exact radar frames, frames kept)."""
    global _GENUINE
    if not (record / "index.json").exists():
        return 0, 0
    from deeperradar.hwconfig import load_profile
    from deeperradar.hwconfig.emu.adc_sources import ReplaySource

    if _GENUINE is None:
        _GENUINE = genuine_frames()
    replay = ReplaySource(record, load_profile("mini"))
    kept = [replay.frame(i, RX, ()) for i in range(len(replay))]
    return sum(f not in _GENUINE for f in kept), len(kept)


# --------------------------------------------------------------------------- reporting
def table(rows: list[dict[str, Any]]) -> str:
    head = (
        "| fault | sent | delivered | dropped by reason | corrupt delivered | unaccounted "
        "| exit | message |\n|---|---|---|---|---|---|---|---|\n"
    )
    body = ""
    for r in rows:
        drops = ", ".join(f"{k} {v}" for k, v in sorted(r["drops"].items())) or "0"
        msg = r["message"].replace("|", "/") or "-"
        body += (
            f"| {r['fault']}: {r['what']} | {r['frames_sent']} | {r['frames_delivered']} | "
            f"{drops} | {r['corrupt_delivered']} | {r['unaccounted']} | {r['exit_code']} | "
            f"{msg} |\n"
        )
    return head + body


# --------------------------------------------------------------------------- netns + main
@contextlib.contextmanager
def netns() -> Iterator[str]:
    name = f"drfaults-{os.getpid()}"
    subprocess.run(["ip", "netns", "add", name], check=True, capture_output=True)
    try:
        subprocess.run(["ip", "-n", name, "link", "set", "lo", "up"], check=True)
        subprocess.run(["ip", "-n", name, "route", "add", "224.0.0.0/4", "dev", "lo"], check=True)
        yield name
    finally:
        subprocess.run(["ip", "netns", "del", name], capture_output=True)


def inside(args: argparse.Namespace) -> int:
    faults = [f for f in FAULTS if not args.only or f.name in args.only.split(",")]
    env = {**os.environ, "DEEPERRADAR_CAN_KEY": os.urandom(16).hex()}
    rows = []
    with tempfile.TemporaryDirectory(prefix="drfaults-") as tmp:
        for fault in faults:
            row = run_case(fault, args.seconds, Path(tmp), env)
            rows.append(row)
            print(
                f"{fault.name:12s} sent {row['frames_sent']:3d} delivered "
                f"{row['frames_delivered']:3d} drops {row['drops']} corrupt "
                f"{row['corrupt_delivered']} exit {row['exit_code']} {row['message']}",
                flush=True,
            )
    Path(args.out).write_text(json.dumps(rows, indent=1) + "\n")
    return 0


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seconds", type=float, default=4.0, help="streaming time per fault")
    p.add_argument("--quick", action="store_true", help="2 s per fault")
    p.add_argument("--only", help="comma-separated fault names")
    p.add_argument("--inside", action="store_true", help=argparse.SUPPRESS)
    p.add_argument("--out", help=argparse.SUPPRESS)
    args = p.parse_args()
    if args.quick:
        args.seconds = 2.0
    if args.inside:
        return inside(args)
    if os.geteuid() != 0:
        print("bench/faults.py: needs root for a network namespace", file=sys.stderr)
        return 2
    meta = provenance(threads="runtime defaults (--fft-threads all cores, one receive thread)")
    with tempfile.NamedTemporaryFile(suffix=".json") as tmp, netns() as ns:
        cmd = [
            "ip", "netns", "exec", ns, sys.executable, __file__, "--inside", "--out", tmp.name,
            "--seconds", str(args.seconds), *(["--only", args.only] if args.only else []),
        ]  # fmt: skip
        subprocess.run(cmd, check=True)
        rows = json.loads(Path(tmp.name).read_text())
    md = table(rows)
    print(md)
    note = (
        f"\n{args.seconds:g} s per fault, mini profile, Rx {list(RX)}, commit "
        f"{meta['commit'][:10]}, {meta['cpu_model']} ({meta['logical_cores']} cores), load "
        f"{meta['load_average_start'][0]:.1f}.\n"
    )
    doc = {"provenance": meta, "seconds_per_fault": args.seconds, "rows": rows}
    write_results("faults", doc, md + note, RESULTS)
    return 0


if __name__ == "__main__":
    sys.exit(main())
