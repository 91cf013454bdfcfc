"""The named choices of a training run's configuration, importable without torch.

The command-line parsers offer these (``deeperradar-train --help`` must not load torch to
print them); the configuration dataclasses validate against the same tuples.
"""

from __future__ import annotations

STACKS = ("R", "C", "L", "R+C", "R+L", "R+C+L")  # sensors the detector fuses
MODES = ("heuristic", "learned", "budget")  # the MIMO design module's modes
METHODS = ("gap", "full")  # DDM decoding of the radar front-end
DATA_SOURCES = ("synthetic", "radial")
DEVICES = ("cpu", "cuda")
