"""Progress of a long loop as a user watches it: a bar on a terminal, plain lines in a log.

tqdm redraws its bar with carriage returns, which a terminal folds into one line but a log
file (CI, ``nohup``, ``| tee``) keeps as hundreds of fragments. ``progress_for`` gives a tqdm
bar only when the stream is a terminal, and otherwise a ``LineProgress`` that writes one
plain line about every tenth of the run.
"""

from __future__ import annotations

import sys
import time
from typing import Any, Protocol, TextIO


class Progress(Protocol):
    """What the loops call: ``update`` after each unit, ``set_postfix``, ``close``."""

    def update(self, n: int = 1) -> Any: ...
    def set_postfix(self, **values: Any) -> Any: ...
    def close(self) -> Any: ...


class LineProgress:
    """Plain ``DESC: 125/500 step (25%), 30 s, loss=0.41`` lines, one per ``1/lines`` of the run."""

    def __init__(
        self, total: int, desc: str, unit: str, stream: TextIO, initial: int = 0, lines: int = 10
    ) -> None:
        self.total, self.desc, self.unit, self.stream = max(1, total), desc, unit, stream
        self.n = initial
        self.every = max(1, -(-self.total // lines))
        self.postfix: dict[str, Any] = {}
        self.t0 = time.perf_counter()
        self.last = initial

    def update(self, n: int = 1) -> None:
        self.n += n
        if self.n - self.last >= self.every or self.n >= self.total:
            self._line()

    def set_postfix(self, **values: Any) -> None:
        self.postfix = values

    def close(self) -> None:
        if self.n != self.last:
            self._line()

    def _line(self) -> None:
        self.last = self.n
        extra = "".join(f", {k}={v}" for k, v in self.postfix.items())
        pct = 100 * self.n // self.total
        elapsed = time.perf_counter() - self.t0
        self.stream.write(
            f"{self.desc}: {self.n}/{self.total} {self.unit} ({pct}%), {elapsed:.0f} s{extra}\n"
        )
        self.stream.flush()


def progress_for(
    total: int, desc: str, unit: str, initial: int = 0, stream: TextIO | None = None
) -> Progress:
    """A tqdm bar when ``stream`` (stderr) is a terminal, plain periodic lines otherwise."""
    out = sys.stderr if stream is None else stream
    if out.isatty():
        from tqdm import tqdm

        return tqdm(total=total, initial=initial, desc=desc, unit=unit, file=out)  # type: ignore[no-any-return]
    return LineProgress(total, desc, unit, out, initial)
