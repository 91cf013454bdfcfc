"""A split under a mix of the named conditions: frame i is simulated under the condition
``MIX[i % len(MIX)]`` (every named one in turn, clear included), so a mixed split of n frames
holds n / 5 of each and frame i shows the same scene as frame i of the clear split.

Training on a mix is the usual remedy for a detector that only saw clear weather (K-Radar's
benchmark trains on all its weather classes at once); ``DataConfig(condition="mixed")``
selects it, and the frame cache names every part's parameters.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from .conditions import CONDITION_NAMES, Condition, condition

MIXED_NAME = "mixed"
MIX = CONDITION_NAMES  # the order frames cycle through


class MixedConditions:
    """Frame i of ``make(condition)`` for the i-th condition of ``MIX`` in turn.

    ``make`` builds the split's dataset under one condition (the same profile, split, seed and
    size for each), so the parts draw the same scenes; ``config`` is the clear part's (the
    scene settings the parts share), ``condition_of(i)`` names frame i's condition."""

    def __init__(self, make: Callable[[Condition], Any]) -> None:
        self.parts = [make(condition(name)) for name in MIX]
        sizes = {len(p) for p in self.parts}
        if len(sizes) != 1:
            raise ValueError(f"the parts of a mix must have one size, got {sorted(sizes)}")
        self.config = self.parts[0].config

    def condition_of(self, index: int) -> str:
        return MIX[self._at(index)[1] % len(MIX)]

    def _at(self, index: int) -> tuple[Any, int]:
        i = int(index) + (len(self) if index < 0 else 0)
        return self.parts[i % len(MIX)], i

    def __len__(self) -> int:
        return len(self.parts[0])

    def __getitem__(self, index: int) -> Any:
        part, i = self._at(index)
        return part[i]

    def labels(self, index: int) -> Any:
        part, i = self._at(index)
        return part.labels(i)

    def scene(self, index: int) -> Any:
        part, i = self._at(index)
        return part.scene(i)


def describe_mix() -> str:
    """The cache description of a mix: each part's condition with its parameters."""
    return "mixed: " + "; ".join(repr(condition(name)) for name in MIX)
