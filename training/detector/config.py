"""Configuration of the fusion detector: which sensors it fuses and how big it is (DESIGN 4.4)."""

from __future__ import annotations

from dataclasses import dataclass

from deeperradar.hwconfig.errors import ConfigError

from ..choices import STACKS

MODALITY_OF = {"R": "radar", "C": "camera", "L": "lidar"}


def stack_sensors(stack: str) -> tuple[str, ...]:
    """The sensor letters of a stack, e.g. ``"R+C"`` -> ``("R", "C")``."""
    if stack not in STACKS:
        raise ConfigError(f"stack must be one of {STACKS}, got {stack!r}")
    return tuple(stack.split("+"))


@dataclass(frozen=True)
class DetectorConfig:
    """Size and sensors of :class:`~deeperradar.training.detector.FusionDetector`.

    ``bev_stride`` divides the profile's (azimuth, range) grid into the polar BEV grid the
    queries live on; ``width`` is the feature width everywhere; ``top_k`` the fixed number of
    decoded boxes; ``floor_db`` the bottom of the fixed dB window of the radar map (the ceiling
    comes from the profile, see ``training.recon.data_range``). ``velocity`` adds the velocity
    head: each box also carries its velocity over ground (vx, vy), boxes (B, K, 10) (off: the
    model of every checkpoint made before it, boxes (B, K, 8)).
    """

    stack: str = "R+C"
    width: int = 16
    bev_stride: int = 2
    n_fusion_layers: int = 1
    decoder_depth: int = 2
    top_k: int = 32
    floor_db: float = 0.0
    image_size: tuple[int, int] = (128, 256)  # (H, W) the camera branch expects
    lidar_channels: int = 4
    velocity: bool = False

    def __post_init__(self) -> None:
        stack_sensors(self.stack)
        if self.width < 4 or self.width % 4:
            raise ConfigError(
                f"DetectorConfig.width must be a multiple of 4 >= 4, got {self.width}"
            )
        if self.bev_stride not in (1, 2, 4):
            raise ConfigError(f"DetectorConfig.bev_stride must be 1, 2 or 4, got {self.bev_stride}")
        if self.n_fusion_layers < 1 or self.decoder_depth < 1:
            raise ConfigError("DetectorConfig needs n_fusion_layers >= 1 and decoder_depth >= 1")
        if self.top_k < 1:
            raise ConfigError(f"DetectorConfig.top_k must be >= 1, got {self.top_k}")
        h, w = self.image_size
        if h % 16 or w % 16:
            raise ConfigError(f"DetectorConfig.image_size must be multiples of 16, got {h} x {w}")

    @property
    def sensors(self) -> tuple[str, ...]:
        return stack_sensors(self.stack)

    @property
    def has_radar(self) -> bool:
        return "R" in self.sensors

    @property
    def has_camera(self) -> bool:
        return "C" in self.sensors

    @property
    def has_lidar(self) -> bool:
        return "L" in self.sensors
