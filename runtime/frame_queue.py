"""Bounded queue between receive and compute: when full, the oldest item goes (counted).

A vehicle runtime wants the newest frame, not a backlog: when the consumer falls behind,
the oldest queued frame is dropped and reported through ``on_drop`` (the runtime counts it
as ``queue_overflow``), and the producer never blocks.
"""

from __future__ import annotations

import threading
from collections import deque
from collections.abc import Callable
from typing import Generic, TypeVar

from deeperradar.hwconfig.errors import ConfigError

T = TypeVar("T")


class FrameQueue(Generic[T]):
    """Thread-safe drop-oldest FIFO of at most ``maxsize`` items."""

    def __init__(self, maxsize: int, on_drop: Callable[[T], None] | None = None) -> None:
        if maxsize < 1:
            raise ConfigError(f"FrameQueue maxsize must be >= 1, got {maxsize}")
        self.maxsize = maxsize
        self._items: deque[T] = deque()
        self._cond = threading.Condition()
        self._on_drop = on_drop
        self._closed = False
        self.dropped = 0
        self.put_count = 0

    def put(self, item: T) -> T | None:
        """Append ``item``; returns the item dropped to make room, if any."""
        with self._cond:
            if self._closed:
                raise ConfigError("put() on a closed FrameQueue")
            evicted = self._items.popleft() if len(self._items) >= self.maxsize else None
            if evicted is not None:
                self.dropped += 1
            self._items.append(item)
            self.put_count += 1
            self._cond.notify()
        if evicted is not None and self._on_drop is not None:
            self._on_drop(evicted)
        return evicted

    def get(self, timeout: float | None = None) -> T | None:
        """The oldest item, waiting up to ``timeout`` s (None: on timeout, or closed and empty)."""
        with self._cond:
            if not self._cond.wait_for(lambda: self._items or self._closed, timeout):
                return None
            return self._items.popleft() if self._items else None

    def drain(self) -> list[T]:
        """Remove and return everything queued."""
        with self._cond:
            items = list(self._items)
            self._items.clear()
            return items

    def close(self) -> None:
        """Wake every waiting ``get``; later ``put`` calls fail."""
        with self._cond:
            self._closed = True
            self._cond.notify_all()

    @property
    def closed(self) -> bool:
        return self._closed

    def __len__(self) -> int:
        with self._cond:
            return len(self._items)
