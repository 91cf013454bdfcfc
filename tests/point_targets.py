"""Random point targets within a profile's range and one DDM slot's velocity span."""

from __future__ import annotations

import numpy as np

from deeperradar.hwconfig.physics import Scatterers
from deeperradar.hwconfig.profile import Profile


def point_targets(p: Profile, rng: np.random.Generator, k: int) -> Scatterers:
    """k targets at 5 m .. 90 % of the range, |sin(azimuth)| <= 0.45, within one DDM slot's
    velocity span, amplitude 20..300 counts with a random phase."""
    return Scatterers(
        range_m=rng.uniform(5.0, 0.9 * p.max_range_m, k),
        azimuth_rad=np.arcsin(rng.uniform(-0.45, 0.45, k)),
        velocity_mps=rng.uniform(-0.8, 0.8, k) * p.slot_velocity_mps,
        amplitude=rng.uniform(20.0, 300.0, k) * np.exp(2j * np.pi * rng.random(k)),
    )
