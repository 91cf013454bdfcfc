"""The radar as hardware: profiles, geometry, steering, ADC format and physics, CAN."""

from .errors import ConfigError, DeeperRadarError
from .profile import DEFAULT_PROFILE, Profile, load_profile, shipped_profiles
from .version import package_version

__version__ = package_version()

__all__ = [
    "DEFAULT_PROFILE",
    "ConfigError",
    "DeeperRadarError",
    "Profile",
    "load_profile",
    "shipped_profiles",
    "__version__",
]
