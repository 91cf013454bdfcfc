"""INT8 static quantisation of the detector part of an exported graph (onnxruntime.quantization).

Only the detector's ops of ``Int8Config.ops`` are quantised (int8 weights, 8-bit activations
calibrated on simulated frames); how (QDQ or QOperator, signed or unsigned activations,
per-channel weights) is an ``Int8Config``, measured against each other in ``bench/int8.py``.
The radar front-end stays float32: its matmuls carry the radar's ~100 dB dynamic range
through the DFTs and the beamformer, which 8 bits cannot hold, and its cost is data movement
as much as arithmetic.
"""

from __future__ import annotations

import logging
import tempfile
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import onnx
from onnxruntime.quantization import (
    CalibrationDataReader,
    CalibrationMethod,
    QuantFormat,
    QuantType,
    quantize_static,
)

from deeperradar.hwconfig.errors import ConfigError, ExportError

log = logging.getLogger(__name__)

FRONTEND_PREFIX = "frontend."
QUANTIZED_OPS = ("Conv", "MatMul", "Gemm")
FORMATS = {"qdq": QuantFormat.QDQ, "qoperator": QuantFormat.QOperator}
ACTIVATIONS = {"s8": QuantType.QInt8, "u8": QuantType.QUInt8}
# Quantise only the sensor backbones' convs: the front-end, each grid backbone's first conv
# (it reads the log-compressed RA map or the raw LiDAR grid, whose range 8 bits flatten) and
# the head (its 1x1 convs are the scores and boxes themselves) stay float32. Quantising every
# detector op, or every conv, fails the INT8 gate on a trained default-width model; this
# passes it with room (bench/results/int8.md, docs/int8.md).
BACKBONE_FP32 = (
    FRONTEND_PREFIX,
    "detector.radar.stage1.0.",
    "detector.lidar.stage1.0.",
    "detector.head.",
)
CALIBRATIONS = {"minmax": CalibrationMethod.MinMax, "percentile": CalibrationMethod.Percentile}


@dataclass(frozen=True)
class Int8Config:
    """How the detector is quantised: graph format, activation type, weights, ops, calibration."""

    format: str = "qoperator"
    activations: str = "u8"
    per_channel: bool = True
    ops: tuple[str, ...] = ("Conv",)
    calibration: str = "minmax"
    keep_fp32: tuple[str, ...] = BACKBONE_FP32  # nodes reading these weights stay fp32

    def __post_init__(self) -> None:
        for name, allowed in (
            ("format", FORMATS),
            ("activations", ACTIVATIONS),
            ("calibration", CALIBRATIONS),
        ):
            value = getattr(self, name)
            if value not in allowed:
                raise ConfigError(
                    f"Int8Config.{name} must be one of {sorted(allowed)}, got {value!r}"
                )
        if not self.ops:
            raise ConfigError("Int8Config.ops must name at least one op type")


class _Frames(CalibrationDataReader):  # type: ignore[misc]
    def __init__(self, feeds: Sequence[dict[str, np.ndarray]]) -> None:
        self._it: Iterator[dict[str, np.ndarray]] = iter(feeds)

    def get_next(self) -> dict[str, np.ndarray] | None:
        return next(self._it, None)


def frontend_nodes(
    model: onnx.ModelProto, prefixes: Sequence[str] = (FRONTEND_PREFIX,)
) -> list[str]:
    """Names of the nodes that read a constant named with one of ``prefixes``.

    By default the front-end's constants: its DFT, gap and steering matrices.
    """
    return [
        node.name
        for node in model.graph.node
        if any(name.startswith(tuple(prefixes)) for name in node.input)
    ]


def quantize_int8(
    model: onnx.ModelProto,
    calibration: Sequence[dict[str, np.ndarray]],
    config: Int8Config | None = None,
) -> bytes:
    """Static INT8 of ``model``'s detector, calibrated on ``calibration`` feeds; the bytes."""
    cfg = config or Int8Config()
    if not calibration:
        raise ExportError("INT8 quantisation needs at least one calibration frame")
    if not any(FRONTEND_PREFIX.startswith(p) for p in cfg.keep_fp32):
        raise ConfigError("Int8Config.keep_fp32 must keep the radar front-end in float32")
    exclude = frontend_nodes(model, cfg.keep_fp32)
    with tempfile.TemporaryDirectory(prefix="deeperradar-int8-") as tmp:
        src, dst = Path(tmp) / "fp32.onnx", Path(tmp) / "int8.onnx"
        onnx.save_model(model, src)
        try:
            quantize_static(
                str(src),
                str(dst),
                _Frames(calibration),
                quant_format=FORMATS[cfg.format],
                op_types_to_quantize=list(cfg.ops),
                nodes_to_exclude=exclude,
                per_channel=cfg.per_channel,
                activation_type=ACTIVATIONS[cfg.activations],
                weight_type=QuantType.QInt8,
                calibrate_method=CALIBRATIONS[cfg.calibration],
            )
        except Exception as err:  # the quantiser raises assorted types for graphs it cannot take
            raise ExportError(f"INT8 quantisation failed: {err}") from err
        log.info("INT8: kept %d nodes in float32 (%s)", len(exclude), ", ".join(cfg.keep_fp32))
        return dst.read_bytes()
