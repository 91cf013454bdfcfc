"""Bounded drop-oldest queue: newest frames survive, every eviction is counted."""

from __future__ import annotations

import threading

import pytest

from deeperradar.hwconfig.errors import ConfigError
from deeperradar.runtime.frame_queue import FrameQueue


def test_drop_oldest_and_count() -> None:
    dropped: list[int] = []
    q: FrameQueue[int] = FrameQueue(3, on_drop=dropped.append)
    for i in range(7):
        q.put(i)
    assert len(q) == 3 and q.dropped == 4 and dropped == [0, 1, 2, 3]
    assert [q.get(0), q.get(0), q.get(0)] == [4, 5, 6]
    assert q.get(timeout=0.01) is None
    assert q.put_count == 7


def test_get_wakes_on_put_and_close() -> None:
    q: FrameQueue[str] = FrameQueue(2)
    got: list[str | None] = []
    t = threading.Thread(target=lambda: got.append(q.get(timeout=2.0)))
    t.start()
    q.put("frame")
    t.join(2.0)
    assert got == ["frame"]
    t = threading.Thread(target=lambda: got.append(q.get(timeout=5.0)))
    t.start()
    q.close()
    t.join(2.0)
    assert not t.is_alive() and got[-1] is None
    with pytest.raises(ConfigError):
        q.put("late")


def test_drain_and_bad_size() -> None:
    q: FrameQueue[int] = FrameQueue(4)
    q.put(1)
    q.put(2)
    assert q.drain() == [1, 2] and len(q) == 0
    with pytest.raises(ConfigError):
        FrameQueue(0)
