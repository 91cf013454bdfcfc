"""How long the main job takes: ``deeperradar-demo`` with its defaults, stage by stage.

    python bench/demo.py [--out DIR] [-- DEMO FLAGS...]

Runs ``deeperradar-demo --out DIR`` as a user would (its own process), then reads the
run's ``stream-1/summary.json``: wall time per stage (train, export, replay, stream) and in
all, the CPU time the demo and its children used (``resource.RUSAGE_CHILDREN``: on a
machine shared with other work, wall time grows with the load but CPU time much less),
the load average before and after, learned n_R, AP of the exported model, latency and drops.
Prints a table and writes ``bench/results/demo.{json,md}`` with the commit, library
versions, CPU model and thread count.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from record import provenance, write_results

REPO = Path(__file__).resolve().parents[1]
RESULTS = REPO / "bench" / "results"


def table(doc: dict[str, Any]) -> str:
    """The markdown table of one ``demo.json`` (bench/tables.py renders the docs' copy)."""
    st = doc["stages_s"]
    n_r = doc["n_r"] if "n_r" in doc else doc["n_rx"]  # results made before the rename: "n_rx"
    ap3d = (doc["ap_onnx"] or {}).get("ap3d")
    start, end = doc["load_average_start"][0], doc["load_average_end"][0]
    return (
        "| wall (s) | CPU (s) | train / export / replay / stream (s) | n_R | AP3D (%) | "
        "load avg start / end |\n|---|---|---|---|---|---|\n"
        f"| {doc['wall_s']:.0f} | {doc['cpu_s']:.0f} | {st['train_s']:.0f} / "
        f"{st['export_s']:.0f} / {st['replay_s']:.0f} / {st['stream_s']:.0f} | {n_r} | "
        f"{'-' if ap3d is None else f'{ap3d:.1f}'} | {start:.1f} / {end:.1f} |\n"
    )


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, help="run directory (default: a temporary one)")
    ap.add_argument("demo_args", nargs="*", help="extra deeperradar-demo flags (after --)")
    args = ap.parse_args()
    import torch  # noqa: F401  (imported first, so the record names its thread count)

    prov = provenance(threads="deeperradar-demo's defaults")
    with tempfile.TemporaryDirectory() as tmp:
        out = args.out or Path(tmp) / "demo-run"
        cmd = [sys.executable, "-m", "deeperradar.demo.cli", "--out", str(out)]
        cmd += args.demo_args
        load_start = os.getloadavg()
        t0 = time.perf_counter()
        done = subprocess.run(cmd, capture_output=True, text=True)
        wall = time.perf_counter() - t0
        usage = resource.getrusage(resource.RUSAGE_CHILDREN)
        load_end = os.getloadavg()
        if done.returncode != 0:
            print(done.stderr[-2000:], file=sys.stderr)
            return 1
        summary = json.loads((out / "stream-1" / "summary.json").read_text())
    doc = {
        "provenance": prov,
        "command": " ".join(["deeperradar-demo", "--out", "DIR", *args.demo_args]),
        "wall_s": wall,
        "cpu_s": usage.ru_utime + usage.ru_stime,
        "peak_rss_mib": usage.ru_maxrss / 1024,
        "load_average_start": load_start,
        "load_average_end": load_end,
        "stages_s": summary["took_s"],
        "n_r": summary["n_r"],
        "rx": summary["rx"],
        "ap_onnx": summary["ap_onnx"],
        "ap_frames": summary["ap_frames"],
        "boxes_per_frame": summary["boxes_per_frame"],
        "latency_p50_ms": summary["latency_p50_ms"],
        "latency_p99_ms": summary["latency_p99_ms"],
        "ort_p50_ms": summary["ort_p50_ms"],
        "frames_dropped": summary["frames_dropped"],
        "stdout": [line.replace(str(out), "DIR") for line in done.stdout.splitlines()[-14:]],
    }
    md = table(doc) + (
        f"\n`{doc['command']}` on {prov['cpu_model']} ({prov['logical_cores']} cores, torch "
        f"{prov['torch_threads']} threads), commit {prov['commit'][:10]}"
        f"{' (dirty)' if prov['dirty'] else ''}.\n"
    )
    write_results("demo", doc, md, RESULTS)
    print(md)
    return 0


if __name__ == "__main__":
    sys.exit(main())
