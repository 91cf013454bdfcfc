"""The polar-BEV fusion detector (DESIGN 4.4): config, network, targets, losses, decoding."""

from ..choices import STACKS
from .config import DetectorConfig, stack_sensors
from .decode import BOX_COLUMNS, decode_boxes
from .network import FusionDetector

__all__ = [
    "BOX_COLUMNS",
    "STACKS",
    "DetectorConfig",
    "FusionDetector",
    "decode_boxes",
    "stack_sensors",
]
