"""Export: checkpoint + chosen receivers -> ONNX graph, manifest and channel configuration."""
