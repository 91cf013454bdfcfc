"""The lean on-vehicle runtime: numpy, onnxruntime, python-can, cantools. Never torch."""

from deeperradar.hwconfig.version import package_version

__version__ = package_version()
