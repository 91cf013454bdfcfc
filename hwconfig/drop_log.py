"""Rate-limited reports of dropped frames: counted always, logged as a few summary lines.

A node that anyone on the bus can send to must not turn each bad frame into a log line:
10,000 bad-MAC frames made 3,904 WARNING lines (half a megabyte) before this. `DropLog`
logs the first drop of each reason at once, then counts; at most one summary line per
``interval_s`` says how many frames were dropped since, by reason. Counts are never lost:
``totals`` holds them all, and `flush` logs what is still unreported (at the end of a run).
"""

from __future__ import annotations

import logging
import time
from collections import Counter
from collections.abc import Callable

DEFAULT_INTERVAL_S = 10.0


class DropLog:
    """Counts drops by reason and logs them at a bounded rate (see the module doc)."""

    def __init__(
        self,
        logger: logging.Logger,
        what: str,
        interval_s: float = DEFAULT_INTERVAL_S,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.logger = logger
        self.what = what  # e.g. "radar link drops an unauthenticated radar frame"
        self.interval_s = interval_s
        self.totals: Counter[str] = Counter()
        self._clock = clock
        self._seen: set[str] = set()  # reasons already logged once in full
        self._unreported: Counter[str] = Counter()
        self._since = clock()

    def drop(self, reason: str, detail: str = "") -> None:
        """One dropped frame for ``reason`` (``detail``: said only when it is logged in full)."""
        self.totals[reason] += 1
        now = self._clock()
        if reason not in self._seen:
            self._seen.add(reason)
            self.logger.warning(
                "%s: %s%s (more are counted, summarised every %.0f s)",
                self.what, reason, f": {detail}" if detail else "", self.interval_s,
            )  # fmt: skip
            return
        self._unreported[reason] += 1
        if now - self._since >= self.interval_s:
            self.flush()

    def flush(self) -> None:
        """Log the drops not yet reported, in one line (nothing when there are none)."""
        now = self._clock()
        if self._unreported:
            total = sum(self._unreported.values())
            by_reason = ", ".join(f"{r} {n}" for r, n in sorted(self._unreported.items()))
            self.logger.warning(
                "%s: %d more in the last %.1f s (%s)",
                self.what,
                total,
                now - self._since,
                by_reason,
            )
            self._unreported.clear()
        self._since = now
