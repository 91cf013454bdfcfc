"""ONNX Runtime's per-op profile, summarised: the one reading of a profiling session's events.

``op_summary(events)`` takes the JSON events of ``InferenceSession.end_profiling()`` (node
kernel times of several runs, the first a warm-up) and returns the median kernel time per node,
the sum by op type and the 12 slowest nodes with their output shapes.
"""

from __future__ import annotations

import statistics
from collections import defaultdict
from typing import Any


def op_summary(events: list[dict[str, Any]]) -> dict[str, Any]:
    """Per-op kernel time (median over the runs after the first): total, by op type, top 12."""
    times: dict[str, list[float]] = defaultdict(list)
    meta: dict[str, tuple[str, list[Any]]] = {}
    for e in events:
        if e.get("cat") == "Node" and e["name"].endswith("_kernel_time"):
            name = e["name"][: -len("_kernel_time")]
            times[name].append(e["dur"] / 1e3)
            shapes = [next(iter(d.values())) for d in e["args"].get("output_type_shape", [])]
            meta[name] = (e["args"].get("op_name", "?"), shapes[:1])
    per = {n: statistics.median(v[1:] or v) for n, v in times.items()}  # first run: warm-up
    by_type: dict[str, float] = defaultdict(float)
    for n, ms in per.items():
        by_type[meta[n][0]] += ms
    top = sorted(per.items(), key=lambda kv: -kv[1])[:12]
    return {
        "kernel_sum_ms": sum(per.values()),
        "by_op_type_ms": dict(sorted(by_type.items(), key=lambda kv: -kv[1])),
        "top_ops": [{"node": n, "op": meta[n][0], "output": meta[n][1], "ms": ms} for n, ms in top],
    }
