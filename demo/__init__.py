"""The product end to end: simulate, train, export, stream (above the four rooms)."""

from deeperradar.hwconfig.version import package_version

__version__ = package_version()
