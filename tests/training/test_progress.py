"""Progress in a log: plain lines, about one per tenth of the run, never a carriage return."""

from __future__ import annotations

import io

from deeperradar.training.progress import LineProgress, progress_for


def test_a_log_gets_plain_periodic_lines() -> None:
    stream = io.StringIO()  # not a terminal
    bar = progress_for(500, "train R+C", "step", stream=stream)
    assert isinstance(bar, LineProgress)
    for _ in range(500):
        bar.update(1)
        bar.set_postfix(loss="0.500")
    bar.close()
    text = stream.getvalue()
    assert "\r" not in text
    lines = text.splitlines()
    assert len(lines) == 10
    assert lines[0].startswith("train R+C: 50/500 step (10%), ")
    assert lines[-1].startswith("train R+C: 500/500 step (100%), ")
    assert lines[-1].endswith(", loss=0.500")


def test_a_resumed_run_counts_from_where_it_stopped() -> None:
    stream = io.StringIO()
    bar = progress_for(100, "train R", "step", initial=60, stream=stream)
    for _ in range(40):
        bar.update(1)
    bar.close()
    lines = stream.getvalue().splitlines()
    assert lines[0].startswith("train R: 70/100 step (70%)")
    assert lines[-1].startswith("train R: 100/100 step (100%)") and len(lines) == 4
