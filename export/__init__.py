"""Export: checkpoint + chosen receivers -> ONNX graph, manifest and channel configuration."""

from deeperradar.hwconfig.version import package_version

__version__ = package_version()
