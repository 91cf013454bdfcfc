"""Link statistics: drops by reason, latency percentiles, fps, JSON and table forms."""

from __future__ import annotations

import json

import pytest

from deeperradar.runtime.stats import DropReason, LinkStats


def test_counts_percentiles_and_fps() -> None:
    s = LinkStats()
    for i in range(100):
        s.record_delivered(latency_s=(i + 1) / 1000.0, now_ns=i * 100_000_000)  # 10 fps
    s.record_drop(DropReason.INCOMPLETE)
    s.record_drop(DropReason.MISSING, 3)
    s.record_packets("received", 500)
    s.record_packets("duplicate")
    p50, p99 = s.radar_to_dequeue_percentiles()
    assert p50 == pytest.approx(0.0505) and p99 == pytest.approx(0.09901)
    assert s.fps() == pytest.approx(10.0)
    assert s.accounted == 104 and s.dropped == 4
    d = s.as_dict()
    json.dumps(d)
    assert d["drops"]["missing"] == 3 and d["drops"]["queue_overflow"] == 0
    assert d["packets"]["duplicate"] == 1 and d["radar_to_dequeue_p99_ms"] == pytest.approx(99.01)
    table = s.table()
    assert "dropped: missing" in table and "radar -> dequeued p50" in table and "10.00 fps" in table
    assert "queue_overflow" not in table  # zero rows stay out of the way


def test_empty_stats_print_dashes() -> None:
    s = LinkStats()
    assert s.radar_to_dequeue_percentiles() == (None, None) and s.fps() is None
    rows = dict(line.rsplit(maxsplit=1) for line in s.table().splitlines())
    assert rows["radar -> dequeued p99"] == "-" and rows["frames delivered"] == "0"
    with pytest.raises(ValueError):
        s.record_packets("bogus")
