"""The exported radial graph, this tree's beside an earlier commit's, in one ONNX Runtime run.

    python bench/graph_speed.py                      # radial R, n_R 16 and 7, vs 31441bc
    python bench/graph_speed.py --n-r 16 --rounds 40 --baseline 31441bc

One tiny trained radial checkpoint (bench/runtime.py's, cached under ``--work``) is exported
twice: by this tree and by the baseline commit's tree (``git archive`` into a temporary
folder, run with that folder first on ``PYTHONPATH``), both with ``deeperradar-export --n-rx
N`` and their own verification. Both graphs then run in this process with the runtime's
``SessionConfig`` at one intra-op thread, one after the other in every round on the same
feeds, so both see the same background load: wall and CPU ms per run (this process's
rusage), the median over rounds of the per-round ratio new / old, and each graph's per-op
profile (ORT's profiler, kernel time by op type and the top ops). The two graphs' boxes on the
same frame are compared as well (they compute the same function).

Writes bench/results/graph_speed.{json,md} with provenance, CPU model and flags, load average.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import tarfile
import tempfile
import time
from collections import defaultdict
from pathlib import Path
from typing import Any

import numpy as np
import onnxruntime as ort
from ort_profile import op_summary
from record import provenance, write_results

from deeperradar.hwconfig.cli_common import add_old_spelling
from deeperradar.runtime.runner import SessionConfig

sys.path.insert(0, str(Path(__file__).resolve().parent))
import runtime as rt_bench  # noqa: E402  (bench/runtime.py: the cached checkpoint)

ROOT = Path(__file__).resolve().parents[1]
RESULTS = Path(__file__).resolve().parent / "results"
BASELINE = "31441bc"  # the graph before issue 25
CPU_FLAGS = ("avx2", "avx512f", "avx512bw", "avx512_bf16", "avx512_vnni", "avx_vnni", "amx_bf16")


def _cpu() -> float:
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def baseline_tree(commit: str, into: Path) -> Path:
    """The package tree of ``commit`` under ``into/deeperradar``; returns ``into``."""
    archive = subprocess.run(
        ["git", "archive", "--format=tar", commit], cwd=ROOT, capture_output=True, check=True
    ).stdout
    target = into / "deeperradar"
    target.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryFile() as f:
        f.write(archive)
        f.seek(0)
        with tarfile.open(fileobj=f) as tar:
            tar.extractall(target, filter="data")
    return into


def export(ckpt: Path, n_r: int, out: Path, tree: Path | None) -> bytes:
    """``deeperradar-export CKPT --n-rx N`` by this tree or by ``tree``; the ONNX bytes."""
    if not (out / "model.onnx").exists():
        env = dict(os.environ)
        if tree is not None:
            env["PYTHONPATH"] = str(tree) + os.pathsep + env.get("PYTHONPATH", "")
        # --n-rx: the old spelling of --n-r, the one a baseline tree before the rename knows
        cmd = [
            sys.executable, "-m", "deeperradar.export.cli", str(ckpt), "--out", str(out),
            "--n-rx", str(n_r), "--force", "--verify-frames", "1", "--ap-frames", "2",
            "--quiet",
        ]  # fmt: skip
        proc = subprocess.run(
            cmd, capture_output=True, text=True, env=env, cwd=tree or ROOT, timeout=1800
        )
        if proc.returncode != 0:
            raise SystemExit(f"export failed: {' '.join(cmd)}\n{proc.stderr[-3000:]}")
    return (out / "model.onnx").read_bytes()


def _feeds(sess: ort.InferenceSession) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(0)
    feeds: dict[str, np.ndarray] = {}
    for i in sess.get_inputs():
        if i.type == "tensor(int16)":
            feeds[i.name] = rng.integers(-400, 400, i.shape).astype(np.int16)
        else:
            raise SystemExit(f"graph_speed times radar-only stacks; input {i.name} is {i.type}")
    return feeds


def _session(model: bytes, profile_dir: Path | None = None) -> ort.InferenceSession:
    opts = SessionConfig(intra_op_threads=1).session_options()
    if profile_dir is not None:
        opts.enable_profiling = True
        opts.profile_file_prefix = str(profile_dir / "ort")
    return ort.InferenceSession(model, opts, providers=["CPUExecutionProvider"])


def interleaved(models: dict[str, bytes], rounds: int) -> dict[str, Any]:
    """Wall and CPU ms per run of each graph, one run each per round, and new / old per round."""
    sess = {name: _session(m) for name, m in models.items()}
    feeds = _feeds(sess["new"])
    outs = {name: s.run(None, feeds)[0] for name, s in sess.items()}  # warm-up and answers
    wall: dict[str, list[float]] = defaultdict(list)
    cpu: dict[str, list[float]] = defaultdict(list)
    for _ in range(rounds):
        for name, s in sess.items():
            c0, t0 = _cpu(), time.perf_counter()
            s.run(None, feeds)
            wall[name].append(1e3 * (time.perf_counter() - t0))
            cpu[name].append(1e3 * (_cpu() - c0))
    res: dict[str, Any] = {
        name: {
            "wall_ms_median": statistics.median(wall[name]),
            "wall_ms_min": min(wall[name]),
            "cpu_ms_median": statistics.median(cpu[name]),
        }
        for name in sess
    }
    res["new_over_old_wall"] = statistics.median(
        n / o for n, o in zip(wall["new"], wall["old"], strict=True)
    )
    res["new_over_old_cpu"] = statistics.median(
        n / o for n, o in zip(cpu["new"], cpu["old"], strict=True) if o > 0
    )
    res["boxes_max_abs_diff"] = float(np.abs(outs["new"] - outs["old"]).max())
    return res


def op_profile(model: bytes, repeats: int) -> dict[str, Any]:
    """Per-op kernel time (median over runs, 1 thread): by op type and the top 12 ops."""
    with tempfile.TemporaryDirectory() as tmp:
        sess = _session(model, Path(tmp))
        feeds = _feeds(sess)
        for _ in range(repeats + 1):
            sess.run(None, feeds)
        events = json.loads(Path(sess.end_profiling()).read_text())
    return op_summary(events)


def markdown(doc: dict[str, Any]) -> str:
    prov = doc["provenance"]
    have = set(prov.get("cpu_flags", []))  # the shared provenance's kernel flags
    flags = ", ".join(f"{k} {'yes' if k in have else 'no'}" for k in CPU_FLAGS)
    lines = [
        f"Exported radial R graph, this tree (commit {str(prov['commit'])[:7]}"
        f"{', dirty' if prov['dirty'] else ''}) vs commit {doc['baseline']}, ONNX Runtime "
        f"{ort.__version__}, 1 intra-op thread, {doc['rounds']} interleaved rounds; "
        f"{prov['cpu_model']} ({flags}); load average {doc['load_average_start'][0]:.1f} -> "
        f"{doc['load_average_end'][0]:.1f} on {prov['logical_cores']} cores (a shared machine: "
        "the per-round ratio holds better than either time).",
        "",
        "| n_R | old wall ms (median / min) | new wall ms (median / min) | new / old wall, "
        "per round | old CPU ms | new CPU ms | new / old CPU | boxes max diff |",
        "|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for c in doc["cases"]:
        t = c["timing"]
        lines.append(
            f"| {c['n_r']} | {t['old']['wall_ms_median']:.1f} / {t['old']['wall_ms_min']:.1f} | "
            f"{t['new']['wall_ms_median']:.1f} / {t['new']['wall_ms_min']:.1f} | "
            f"{t['new_over_old_wall']:.2f}x | {t['old']['cpu_ms_median']:.1f} | "
            f"{t['new']['cpu_ms_median']:.1f} | {t['new_over_old_cpu']:.2f}x | "
            f"{t['boxes_max_abs_diff']:.2g} |"
        )
    for c in doc["cases"]:
        for which in ("old", "new"):
            ops = c["ops"][which]
            head = f"**n_R {c['n_r']}, {which} graph**: ORT kernel sum {ops['kernel_sum_ms']:.1f}"
            lines += [
                "",
                head
                + " ms; "
                + ", ".join(f"{k} {v:.1f}" for k, v in list(ops["by_op_type_ms"].items())[:8]),
                "",
                "| op | node | output | ms |",
                "|---|---|---|---:|",
            ]
            lines += [
                f"| {o['op']} | `{o['node']}` | {o['output']} | {o['ms']:.2f} |"
                for o in ops["top_ops"]
            ]
    return "\n".join(lines) + "\n"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--work", type=Path, default=Path("/tmp/deeperradar-bench-graph"))
    n_r = ap.add_argument("--n-r", default="16,7")
    add_old_spelling(ap, "--n-rx", n_r)
    ap.add_argument("--rounds", type=int, default=20)
    ap.add_argument("--baseline", default=BASELINE)
    ap.add_argument("--out", type=Path, default=RESULTS)
    args = ap.parse_args()
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    prov = provenance(threads="OMP_NUM_THREADS=1; one ORT intra-op thread")
    doc: dict[str, Any] = {
        "provenance": prov,
        "baseline": args.baseline,
        "rounds": args.rounds,
        "onnxruntime": ort.__version__,
        "load_average_start": os.getloadavg(),
        "cases": [],
    }
    ckpt = rt_bench.checkpoint(args.work, "radial", "R")
    with tempfile.TemporaryDirectory() as tmp:
        tree = baseline_tree(args.baseline, Path(tmp))
        for n_r in (int(v) for v in args.n_r.split(",")):
            models = {  # the baseline's export is cached; this tree's is made afresh
                "old": export(ckpt, n_r, args.work / f"old_{args.baseline}_{n_r}", tree),
                "new": export(ckpt, n_r, Path(tmp) / f"new_{n_r}", None),
            }
            case = {
                "n_r": n_r,
                "timing": interleaved(models, args.rounds),
                "ops": {name: op_profile(m, 5) for name, m in models.items()},
            }
            doc["cases"].append(case)
            print(f"n_R {n_r}: {json.dumps(case['timing'])}", flush=True)
    doc["load_average_end"] = os.getloadavg()
    md = markdown(doc)
    write_results("graph_speed", doc, md, args.out)
    print(md)
    return 0


if __name__ == "__main__":
    sys.exit(main())
