"""The named choices of a training run's configuration, importable without torch.

The command-line parsers offer these (``deeperradar-train --help`` must not load torch to
print them); the configuration dataclasses validate against the same tuples.
"""

from __future__ import annotations

from deeperradar.runtime.dsp import METHODS  # DDM decoding: its one home is the numpy chain

__all__ = ["CONDITIONS", "DATA_CONDITIONS", "DATA_SOURCES", "DEVICES", "METHODS", "MODES", "STACKS"]

STACKS = ("R", "C", "L", "R+C", "R+L", "R+C+L")  # sensors the detector fuses
MODES = ("heuristic", "learned", "budget")  # the MIMO design module's modes
DATA_SOURCES = ("synthetic", "radial")
DEVICES = ("cpu", "cuda")
# The simulator's named conditions; their records are training.data.conditions.CONDITIONS
# (a test holds the two equal: importing the simulator here would slow --help).
CONDITIONS = ("clear", "fog", "rain", "night", "urban_clutter")
# What a split's data may be simulated under: one named condition, or frame i under the i-th
# of them in turn ("mixed", training.data.mixed).
DATA_CONDITIONS = (*CONDITIONS, "mixed")
