"""Training: data, the MIMO design module, the detector, evaluation and experiments."""

from deeperradar.hwconfig.version import package_version

__version__ = package_version()
