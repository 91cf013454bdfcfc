"""Runtime benchmark: ``deeperradar-run DIR`` on real exports against the emulator process.

    python bench/runtime.py                      # the table: mini + radial, R + R+C, n_R 3/7/16
    python bench/runtime.py --soak 10000         # the mini soak (runs ~17 min at 10 Hz)
    python bench/runtime.py --quick              # few frames per case, smoke test
    python bench/runtime.py --profiles radial --stacks R --n-r 7,16 --old 31441bc
                                                 # each case again on 31441bc's code

Preparation (cached under ``--work``, default /tmp/deeperradar-bench-runtime): per profile
and stack a tiny checkpoint from ``training.loop.train`` (the weights do not change the
cost of a dense graph), exported with ``deeperradar-export --n-r N`` for each n_R; per
export a replay directory of simulated frames (``training.data.SyntheticDataset``, int16,
the export's Rx) with the camera sidecar (``runtime.sensor_replay``) for R+C.

Per case, in a throw-away network namespace (loopback only; CAN over ``udp_multicast``),
two processes: ``deeperradar-radar-emu --source REPLAY`` (paced at the profile's frame
rate: 10 Hz mini, 5 Hz radial; the emulator has no faster mode; it does not simulate: the
replay's ``--replay-frames`` frames were rendered once, and the streamer seals each once and
cycles them, re-packing only the frame header) and ``deeperradar-run DIR
--boxes-out --stats-json``. Measured, from the runtime's own records:

- latency p50/p99: ADC complete (last datagram of the frame received) -> its JSON line
  written, from the ``latency_ms`` of every line of ``--boxes-out``;
- inference p50/p99: the ONNX Runtime call alone (``--stats-json`` model section);
- sustained fps (deliveries over the run) and drops by reason;
- peak RSS of the runtime process (VmHWM from /proc, sampled every 0.1 s);
- CPU ms per delivered frame: user + system time of the runtime process (all its threads,
  start-up included) over the frames delivered, a figure the machine's load barely moves;
- the emulator's CPU ms per frame it sent (its CPU from its ready line to the runtime's
  exit over the span of radar frame counters the runtime saw): what the emulated radar
  takes from the same cores, which a real radar does not.

With ``--old COMMIT`` each case runs a second time right after, both processes on that
commit's package (``git archive`` into ``--work``, first on PYTHONPATH), so the two codes
are compared on the same machine at nearly the same load. The old code runs the same graph,
exported with ``--manifest-schema 2`` (the schema that calls the kept count ``n_rx``).

The soak runs one mini R export for ``--soak`` frames, samples the runtime's VmRSS every
second, and checks that every frame between the first and the last is accounted for
(a JSON line, or a drop with a reason). Writes bench/results/runtime.{json,md} (or
runtime_soak.{json,md}) and prints the Markdown table.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import shutil
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
from record import provenance, write_results

from deeperradar.hwconfig.can_options import DEFAULT_CHANNELS
from deeperradar.hwconfig.cli_common import add_old_spelling
from deeperradar.hwconfig.udp_packets import DEFAULT_UDP_PORT

RESULTS = Path(__file__).resolve().parent / "results"
REPO = Path(__file__).resolve().parent.parent
GROUP = DEFAULT_CHANNELS["udp_multicast"]
PORT = DEFAULT_UDP_PORT
# A starved receiver on an overloaded machine stalls for seconds: let the case finish and
# count its drops rather than end it at the runtime's default 5 s stall budget.
STALL_BUDGET_S = 30.0
# The radar's SecOC key for both processes (through the environment, as on a vehicle).
KEY_ENV = {**os.environ, "DEEPERRADAR_CAN_KEY": os.urandom(16).hex()}
N_RX = (3, 7, 16)
STACKS = ("R", "R+C")
PROFILES = ("mini", "radial")


# --------------------------------------------------------------------------- preparation
def checkpoint(work: Path, profile: str, stack: str) -> Path:
    """A tiny trained checkpoint of ``stack`` on ``profile`` (cached)."""
    out = work / f"ckpt_{profile}_{stack}"
    path = out / "checkpoint.pt"
    if path.exists():
        return path
    from deeperradar.training.config import DataConfig, TrainConfig
    from deeperradar.training.detector.config import DetectorConfig
    from deeperradar.training.loop import train
    from deeperradar.training.model import ModelConfig

    config = TrainConfig(
        profile=profile,
        model=ModelConfig(detector=DetectorConfig(stack=stack)),
        data=DataConfig(n_train=2, n_test=2),
        steps=1,
        batch_size=2,
        checkpoint_every=1,
        log_every=1,
    )
    shutil.rmtree(out, ignore_errors=True)
    train(config, out, cache_dir=work / "cache", evaluate_at_end=False)
    return path


def export(
    work: Path, ckpt: Path, profile: str, stack: str, n_r: int, schema: int | None = None
) -> Path:
    """``deeperradar-export CKPT --n-r N`` (cached); ``schema``: the manifest schema to write
    (2 for ``--old`` code from before the kept count was named n_r; the graph is the same)."""
    suffix = "" if schema is None else f"_s{schema}"
    out = work / f"export_{profile}_{stack}_{n_r}{suffix}"
    if (out / "manifest.json").exists():
        return out
    cmd = [
        sys.executable, "-m", "deeperradar.export.cli", str(ckpt), "--out", str(out),
        "--n-r", str(n_r), "--force", "--verify-frames", "1", "--ap-frames", "2", "--quiet",
    ]  # fmt: skip
    if schema is not None:
        cmd += ["--manifest-schema", str(schema)]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=1800)
    if proc.returncode != 0:
        raise SystemExit(f"export failed: {' '.join(cmd)}\n{proc.stderr[-3000:]}")
    return out


def replay(work: Path, export_dir: Path, n_frames: int) -> Path:
    """Simulated frames of the export's Rx (+ camera sidecar for C stacks), cached."""
    from deeperradar.hwconfig import load_profile
    from deeperradar.hwconfig.adc import pack_frame, quantize
    from deeperradar.hwconfig.emu.adc_sources import ReplayWriter
    from deeperradar.runtime.manifest import IMAGE_INPUT, Manifest, uses
    from deeperradar.runtime.sensor_replay import SensorReplayWriter
    from deeperradar.training.data.synthetic import SyntheticDataset

    manifest = Manifest.from_json((export_dir / "manifest.json").read_text())
    rx = list(manifest.active_rx)
    tag = "C" if uses(manifest.stack, "C") else "R"
    out = work / f"replay_{manifest.profile_name}_{tag}_{'-'.join(map(str, rx))}_{n_frames}"
    if (out / "index.json").exists():
        return out
    shutil.rmtree(out, ignore_errors=True)
    profile = load_profile(manifest.profile_name)
    ds = SyntheticDataset(profile, "test", seed=0, size=n_frames)
    writer = ReplayWriter(out, profile, rx)
    sensors = SensorReplayWriter(out) if tag == "C" else None
    image_spec = manifest.input(IMAGE_INPUT)
    for i in range(n_frames):
        sample = ds[i]
        iq = quantize(sample.adc[:, :, rx], profile)  # (C, N, R, 2) int16
        writer.append(pack_frame(iq))
        if sensors is not None:
            assert image_spec is not None and sample.image.shape == image_spec.shape
            sensors.append({"image": np.ascontiguousarray(sample.image)})
    writer.close()
    if sensors is not None:
        sensors.close()
    return out


# --------------------------------------------------------------------------- measurement
@contextlib.contextmanager
def netns() -> Iterator[str]:
    if os.geteuid() != 0 or shutil.which("ip") is None:
        raise SystemExit("bench/runtime.py needs root and `ip` (a network namespace for the bus)")
    name = f"drbench-{os.getpid()}"
    subprocess.run(["ip", "netns", "add", name], check=True)
    try:
        subprocess.run(["ip", "-n", name, "link", "set", "lo", "up"], check=True)
        subprocess.run(["ip", "-n", name, "route", "add", "224.0.0.0/4", "dev", "lo"], check=True)
        yield name
    finally:
        subprocess.run(["ip", "netns", "del", name], capture_output=True)


@contextlib.contextmanager
def emulator(
    ns: str, profile: str, source: Path, env: dict[str, str] | None = None
) -> Iterator[subprocess.Popen[str]]:
    from deeperradar.hwconfig.emu.process import emulator_process

    args = [
        "--profile", profile, "--can-interface", "udp_multicast", "--can-channel", GROUP,
        "--udp-dest", f"127.0.0.1:{PORT}", "--source", str(source), "--log-level", "WARNING",
    ]  # fmt: skip
    prefix = ["ip", "netns", "exec", ns]
    with emulator_process(args, env=env or KEY_ENV, prefix=prefix, stop_timeout_s=20) as emu:
        yield emu


def _cpu_s(pid: int) -> float | None:
    """User + system CPU seconds a live process has used (from /proc; None once gone)."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return None
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _vm_mib(pid: int) -> tuple[float, float] | None:
    """(VmRSS, VmHWM) of a live process in MiB, from /proc (None once it is gone)."""
    values: dict[str, float] = {}
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            key = line.split(":", 1)[0]
            if key in ("VmRSS", "VmHWM"):
                values[key] = int(line.split()[1]) / 1024
    except (OSError, ValueError):
        return None
    if len(values) != 2:
        return None
    return values["VmRSS"], values["VmHWM"]


def old_code(work: Path, commit: str) -> dict[str, str]:
    """The environment that runs ``commit``'s package instead of this checkout's: its tree
    (``git archive``) under ``work``, put first on PYTHONPATH for both processes."""
    root = work / f"old_{commit}"
    tree, link = root / "tree", root / "link"
    if not (tree / "runtime").is_dir():
        shutil.rmtree(root, ignore_errors=True)
        tree.mkdir(parents=True)
        archive = subprocess.run(
            ["git", "-C", str(REPO), "archive", commit], check=True, capture_output=True
        ).stdout
        subprocess.run(["tar", "-x", "-C", str(tree)], input=archive, check=True)
        link.mkdir()
        (link / "deeperradar").symlink_to(tree)
    return {**KEY_ENV, "PYTHONPATH": str(link)}


def run_case(
    ns: str,
    export_dir: Path,
    replay_dir: Path,
    frames: int,
    threads: int,
    out: Path,
    env: dict[str, str] | None = None,
) -> dict[str, Any]:
    """One deeperradar-run against the emulator process; returns its measurements (``env``:
    both processes' environment, e.g. ``old_code``'s)."""
    env = KEY_ENV if env is None else env
    from deeperradar.runtime.manifest import Manifest, uses

    manifest = Manifest.from_json((export_dir / "manifest.json").read_text())
    out.mkdir(parents=True, exist_ok=True)
    boxes, stats_path = out / "boxes.jsonl", out / "stats.json"
    for p in (boxes, stats_path):
        p.unlink(missing_ok=True)
    cmd = [
        "ip", "netns", "exec", ns, sys.executable, "-m", "deeperradar.runtime.cli",
        str(export_dir), "--allow-unsigned",  # the bench's own exports, made just now
        "--can-interface", "udp_multicast", "--can-channel", GROUP,
        "--udp-port", str(PORT), "--frames", str(frames), "--boxes-out", str(boxes),
        "--stats-json", str(stats_path), "--ort-threads", str(threads),
        "--queue-size", "4", "--stall-budget", str(STALL_BUDGET_S),
    ]  # fmt: skip
    if uses(manifest.stack, "C"):
        cmd += ["--sensors", str(replay_dir)]
    rss: list[tuple[float, float]] = []
    hwm = [0.0]
    with emulator(ns, manifest.profile_name, replay_dir, env) as emu:
        emu_cpu0 = _cpu_s(emu.pid)
        t0 = time.monotonic()
        proc = subprocess.Popen(
            cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env
        )
        done = threading.Event()

        def sample() -> None:
            next_rss = 0.0
            while not done.wait(0.1):
                value = _vm_mib(proc.pid)
                if value is None:
                    continue
                hwm[0] = max(hwm[0], value[1])
                now = time.monotonic() - t0
                if now >= next_rss:
                    rss.append((round(now, 2), value[0]))
                    next_rss = now + 1.0

        sampler = threading.Thread(target=sample, daemon=True)
        sampler.start()
        # Peak RSS is VmHWM of the running process (sampled every 0.1 s; the high-water
        # mark is monotonic, so the last sample misses at most the final 0.1 s). Not
        # wait4's ru_maxrss: Linux carries the forking parent's high-water mark over exec.
        _, status, usage = os.wait4(proc.pid, 0)
        proc.returncode = os.waitstatus_to_exitcode(status)
        done.set()
        sampler.join()
        stdout, stderr = proc.communicate()
        emu_cpu1 = _cpu_s(emu.pid)
    error = None
    if proc.returncode != 0:  # the run's records are written on every exit: keep them
        error = stderr.strip().splitlines()[-1] if stderr.strip() else f"exit {proc.returncode}"
        print(f"deeperradar-run failed ({proc.returncode}): {error}", flush=True)
    stats = json.loads(stats_path.read_text())
    lines = [json.loads(line) for line in boxes.read_text().splitlines()] if boxes.exists() else []
    lat = np.asarray([line["latency_ms"] for line in lines] or [np.nan])
    ids = [line["frame"] for line in lines]
    span = ids[-1] - ids[0] + 1 if ids else 0
    # Frames the radar sent between the first and the last line: each is a line or a drop.
    in_between_drops = span - len(ids)
    drops = {k: v for k, v in stats["drops"].items() if v}
    return {
        "profile": manifest.profile_name,
        "error": error,
        "stack": manifest.stack,
        "n_r": manifest.n_r,
        "precision": manifest.precision,
        "frames_requested": frames,
        "frames_delivered": stats["frames_delivered"],
        "frames_inferred": stats["model"]["frames_inferred"],
        "frames_refused": stats["model"]["frames_refused"],
        "lines": len(lines),
        "frame_span": span,  # radar frame counters from the first line's to the last's
        "drops": drops,
        "frames_dropped": stats["frames_dropped"],
        "unaccounted_in_span": in_between_drops
        - sum(v for k, v in drops.items() if k not in ("unconsumed", "not_configured")),
        "latency_p50_ms": float(np.percentile(lat, 50)),
        "latency_p99_ms": float(np.percentile(lat, 99)),
        "latency_max_ms": float(np.max(lat)),
        "infer_p50_ms": stats["model"]["infer_p50_ms"],
        "infer_p99_ms": stats["model"]["infer_p99_ms"],
        "infer_cpu_p50_ms": stats["model"].get("infer_cpu_p50_ms"),
        "fps": stats["fps"],
        "peak_rss_mib": hwm[0],
        "rss_samples_mib": rss,
        "cpu_user_s": usage.ru_utime,
        "cpu_sys_s": usage.ru_stime,
        # the emulator's CPU from its ready line to the runtime's exit (streaming only)
        "emulator_cpu_s": None if emu_cpu0 is None or emu_cpu1 is None else emu_cpu1 - emu_cpu0,
        "wall_s": time.monotonic() - t0,
    }


# --------------------------------------------------------------------------- reporting
def _f(value: float | None, digits: int = 1) -> str:
    return "-" if value is None or value != value else f"{value:.{digits}f}"


def _cpu_ms(r: dict[str, Any]) -> float:
    return 1e3 * (r["cpu_user_s"] + r["cpu_sys_s"]) / max(1, r["frames_delivered"])


def table(rows: list[dict[str, Any]]) -> str:
    head = (
        "| profile | stack | n_R | frames | fps | drops | latency p50 / p99 (ms) | "
        "ORT p50 / p99 (ms) | CPU ms / frame | emulator CPU ms / frame sent | peak RSS (MiB) | "
        "aim |\n"
        "|---|---|---|---|---|---|---|---|---|---|---|---|\n"
    )
    body = ""
    for r in rows:
        rate = 5.0 if r["profile"].startswith("radial") else 10.0
        budget = 1e3 / rate
        ok = r.get("error") is None and r["frames_dropped"] == 0 and r["latency_p99_ms"] < budget
        drops = ", ".join(f"{k} {v}" for k, v in r["drops"].items()) or "0"
        # CPU time of the runtime process (all threads: receive, reassembly, ORT, sinks)
        # per delivered frame: what the run cost, however busy the machine was.
        cpu_ms = _cpu_ms(r)
        # the emulator's per frame it sent (the span of radar counters the run saw)
        emu = r.get("emulator_cpu_s")
        emu_ms = None if emu is None else 1e3 * emu / max(1, r["frame_span"])
        body += (
            f"| {r['profile']} | {r['stack']} | {r['n_r']} | {r['frames_delivered']} | "
            f"{_f(r['fps'], 2)} | {drops} | {_f(r['latency_p50_ms'])} / "
            f"{_f(r['latency_p99_ms'])} | {_f(r['infer_p50_ms'])} / {_f(r['infer_p99_ms'])} | "
            f"{cpu_ms:.0f} | {_f(emu_ms, 0)} | {r['peak_rss_mib']:.0f} | "
            f"{'keeps' if ok else 'MISSES'} {rate:g} Hz"
            f"{' (run failed: ' + r['error'] + ')' if r.get('error') else ''} |\n"
        )
    return head + body


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--work", type=Path, default=Path("/tmp/deeperradar-bench-runtime"))
    ap.add_argument("--profiles", default=",".join(PROFILES))
    ap.add_argument("--stacks", default=",".join(STACKS))
    n_r = ap.add_argument("--n-r", default=",".join(map(str, N_RX)))
    add_old_spelling(ap, "--n-rx", n_r)
    ap.add_argument("--frames-mini", type=int, default=150, help="frames per mini case (15 s)")
    ap.add_argument("--frames-radial", type=int, default=75, help="frames per radial case (15 s)")
    ap.add_argument("--replay-frames", type=int, default=8, help="distinct frames (looped)")
    ap.add_argument("--ort-threads", type=int, default=2)
    ap.add_argument("--soak", type=int, metavar="N", help="only the mini soak of N frames")
    ap.add_argument("--soak-n-r", type=int, default=7)
    ap.add_argument("--quick", action="store_true", help="20 frames per case")
    ap.add_argument("--tag", default="", help="suffix of the results files (runtime_TAG.json)")
    ap.add_argument("--table-from", type=Path, metavar="JSON", help="only print a results table")
    ap.add_argument(
        "--old",
        metavar="COMMIT",
        help="also run each case on COMMIT's code (both processes), right after this one",
    )
    args = ap.parse_args()
    if args.table_from is not None:
        print(table(json.loads(args.table_from.read_text())["cases"]))
        return 0
    args.work.mkdir(parents=True, exist_ok=True)
    prov = provenance(threads={"ort": args.ort_threads})
    cases: list[tuple[str, str, int]] = (
        [("mini", "R", args.soak_n_r)]
        if args.soak
        else [
            (p, s, n)
            for p in args.profiles.split(",")
            for s in args.stacks.split(",")
            for n in (int(v) for v in args.n_r.split(","))
        ]
    )
    prepared = []
    for profile, stack, n_r in cases:
        ckpt = checkpoint(args.work, profile, stack)
        exp = export(args.work, ckpt, profile, stack, n_r)
        old_exp = export(args.work, ckpt, profile, stack, n_r, schema=2) if args.old else None
        prepared.append((profile, exp, replay(args.work, exp, args.replay_frames), old_exp))
        print(f"prepared {exp.name}", flush=True)
    rows = []
    with netns() as ns:
        for profile, exp, rep, old_exp in prepared:
            if args.soak:
                frames = args.soak
            elif args.quick:
                frames = 20
            else:
                frames = args.frames_radial if profile == "radial" else args.frames_mini
            row = run_case(ns, exp, rep, frames, args.ort_threads, args.work / f"run_{exp.name}")
            rows.append(row)
            print(table([row]).splitlines()[-1], flush=True)
            if old_exp is not None:  # the same graph, its manifest in the old code's schema
                env = old_code(args.work, args.old)
                out_old = args.work / "run_old"
                old = run_case(ns, old_exp, rep, frames, args.ort_threads, out_old, env)
                old["code"] = args.old
                row["old"] = old
                print(table([old]).splitlines()[-1] + f" <- {args.old}", flush=True)
    name = "runtime_soak" if args.soak else ("runtime_quick" if args.quick else "runtime")
    if args.tag:
        name += f"_{args.tag}"
    doc: dict[str, Any] = {"provenance": prov, "cases": rows}
    if args.soak:
        doc["soak"] = soak_summary(rows[0])
    md = table(rows)
    old_rows = [
        {**r["old"], "profile": f"{r['profile']} @{r['old']['code']}"} for r in rows if "old" in r
    ]
    if old_rows:
        md += "\nThe same cases on the old code, each run right after the new one:\n\n"
        md += (
            table(old_rows)
            + "\n"
            + "\n".join(
                f"- {r['profile']} {r['stack']} n_R {r['n_r']}: CPU ms / frame new/old = "
                f"{_cpu_ms(r) / _cpu_ms(r['old']):.2f}"
                for r in rows
                if "old" in r
            )
            + "\n"
        )
    if args.soak:
        md += "\n" + "\n".join(f"- {k}: {v}" for k, v in doc["soak"].items()) + "\n"
    write_results(name, doc, md, RESULTS)
    print(md)
    return 0


def soak_summary(row: dict[str, Any]) -> dict[str, Any]:
    """RSS growth after warm-up and the frame accounting of a soak."""
    samples = np.asarray([v for _, v in row["rss_samples_mib"]])
    n = len(samples)
    early = float(np.median(samples[n // 10 : n // 5])) if n >= 10 else float(samples[0])
    late = float(np.median(samples[-max(1, n // 10) :]))
    return {
        "rss_early_mib (10-20 % of the run)": round(early, 1),
        "rss_late_mib (last 10 %)": round(late, 1),
        "rss_growth_pct": round(100 * (late - early) / early, 2),
        "frames_delivered": row["frames_delivered"],
        "lines_written": row["lines"],
        "frame_span": row["frame_span"],
        "frames_dropped": row["frames_dropped"],
        "unaccounted_in_span": row["unaccounted_in_span"],
    }


if __name__ == "__main__":
    sys.exit(main())
