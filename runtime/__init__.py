"""The lean on-vehicle runtime: numpy, onnxruntime, python-can, cantools. Never torch."""
