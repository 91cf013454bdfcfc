"""The named choices of a training run's configuration, importable without torch.

The command-line parsers offer these (``deeperradar-train --help`` must not load torch to
print them); the configuration dataclasses validate against the same tuples.
"""

from __future__ import annotations

from deeperradar.runtime.dsp import METHODS  # DDM decoding: its one home is the numpy chain

__all__ = ["DATA_SOURCES", "DEVICES", "METHODS", "MODES", "STACKS"]

STACKS = ("R", "C", "L", "R+C", "R+L", "R+C+L")  # sensors the detector fuses
MODES = ("heuristic", "learned", "budget")  # the MIMO design module's modes
DATA_SOURCES = ("synthetic", "radial")
DEVICES = ("cpu", "cuda")
