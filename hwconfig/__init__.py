"""The radar as hardware: profiles, geometry, steering, ADC format and physics, CAN."""

from .errors import ConfigError, DeeperRadarError
from .profile import Profile, load_profile, shipped_profiles

__all__ = ["ConfigError", "DeeperRadarError", "Profile", "load_profile", "shipped_profiles"]
