"""The trained model: MIMO design module + torch radar front-end + fusion detector.

``DeeperRadarModel`` is what training optimises and what a checkpoint rebuilds. Its parts are
the contract with the exporter: ``mimo`` and ``mimo_tx`` (dropped at deployment, replaced by
their hard masks: ``mimo.selected_rx()`` and ``selected_tx()``),
``frontend`` (re-expressed in ONNX with the mask folded into the steering), ``detector``.
``radar_input`` is exactly what the detector sees of the radar: the masked, normalised RA map
on the fixed dB window of ``training.recon.data_range``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from functools import partial
from typing import Any

import torch
from torch import Tensor, nn

from deeperradar.hwconfig.ddm_code import is_decodable
from deeperradar.hwconfig.errors import ConfigError
from deeperradar.hwconfig.profile import Profile

from .data.camera import CameraConfig
from .detector import DetectorConfig, FusionDetector
from .frontend import FrontendConfig, RadarFrontend
from .mimo import MimoConfig, MimoDesign
from .recon import data_range


@dataclass(frozen=True)
class ModelConfig:
    """Everything that fixes the model's shape: detector, design modules, front-end, camera.

    ``mimo`` chooses the receivers; ``mimo_tx`` the transmitters (None: every Tx transmits,
    the model of checkpoints from before Tx selection). A Tx is on or off for all Rx, so the
    virtual mask is the outer product of the two.
    """

    detector: DetectorConfig = field(default_factory=DetectorConfig)
    mimo: MimoConfig = field(default_factory=MimoConfig)
    frontend: FrontendConfig = field(default_factory=FrontendConfig)
    camera: CameraConfig = field(default_factory=CameraConfig)
    mimo_tx: MimoConfig | None = None

    def __post_init__(self) -> None:
        want = (self.camera.height, self.camera.width)
        if self.detector.has_camera and self.detector.image_size != want:
            raise ConfigError(
                f"detector.image_size {self.detector.image_size} must equal the camera's "
                f"(height, width) {want}"
            )

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, raw: dict[str, Any]) -> ModelConfig:
        try:
            det = dict(raw["detector"])
            det["image_size"] = tuple(det["image_size"])
            cam = dict(raw["camera"])
            cam["position_m"] = tuple(cam["position_m"])
            return cls(
                detector=DetectorConfig(**det),
                mimo=MimoConfig(**raw["mimo"]),
                frontend=FrontendConfig(**raw["frontend"]),
                camera=CameraConfig(**cam),
                mimo_tx=None if raw.get("mimo_tx") is None else MimoConfig(**raw["mimo_tx"]),
            )
        except (KeyError, TypeError) as err:
            raise ConfigError(f"model config is incomplete or has unknown fields: {err}") from err


class DeeperRadarModel(nn.Module):
    """Design module + radar front-end + detector, on one profile."""

    def __init__(self, profile: Profile, config: ModelConfig) -> None:
        super().__init__()
        self.profile = profile
        self.config = config
        self.mimo = MimoDesign(profile.rx_az, config.mimo)
        # the Tx design may keep only sets the DDM decoder can tell apart (hwconfig.ddm_code)
        self.mimo_tx = (
            None
            if config.mimo_tx is None
            else MimoDesign(profile.tx_az, config.mimo_tx, partial(is_decodable, profile))
        )
        has_radar = config.detector.has_radar
        self.frontend = RadarFrontend(profile, config.frontend) if has_radar else None
        self.window = data_range(profile, config.detector.floor_db)
        self.detector = FusionDetector(profile, config.detector, config.camera.intrinsics)

    @property
    def stack(self) -> str:
        return self.config.detector.stack

    def selected_tx(self) -> list[int]:
        """Ascending profile indices of the Tx the deployed radar runs (all without a design)."""
        if self.mimo_tx is None:
            return list(range(self.profile.n_tx))
        return self.mimo_tx.selected_rx()

    def tx_mask(self, batch: int) -> Tensor | None:
        """The Tx mask (B, T) for one step: a relaxed sample in training, the hard mask in
        eval mode; None when every Tx transmits."""
        return None if self.mimo_tx is None else self.mimo_tx(1).expand(batch, -1)

    def budget_loss(self) -> Tensor:
        """The design modules' budget terms (``lambda * kappa``), those in budget mode."""
        total = torch.zeros(())
        for design in (self.mimo, self.mimo_tx):
            if design is not None and design.config.mode == "budget":
                total = total + design.budget_loss()
        return total

    def radar_input(self, adc: Tensor, mask: Tensor, tx_mask: Tensor | None = None) -> Tensor:
        """ADC (B, C, N, R) complex + mask (B, R) -> normalised RA map (B, A, N) in [0, 1]."""
        return self.radar_input_rd(self._frontend().range_doppler(adc), mask, tx_mask)

    def radar_input_rd(
        self,
        rd: Tensor,
        mask: Tensor,
        tx_mask: Tensor | None = None,
        transmitted: Sequence[int] | None = None,
    ) -> Tensor:
        """Range-Doppler (B, N, C, R) complex + mask (B, R) [+ Tx mask (B, T)] -> normalised
        RA map (B, A, N); ``transmitted``: the Tx the radar ran (``RadarFrontend.ra_from_rd``)."""
        ra = self._frontend().ra_from_rd(rd, mask, tx_mask, transmitted)
        return self.window.compress(ra)

    @staticmethod
    def image_input(image: Tensor) -> Tensor:
        """uint8 (B, H, W, 3) -> float32 (B, 3, H, W) in [0, 1]."""
        return image.permute(0, 3, 1, 2).to(torch.float32) / 255.0

    def forward(
        self,
        rd: Tensor | None,
        image: Tensor | None,
        lidar: Tensor | None,
        mask: Tensor | None,
        tx_mask: Tensor | None = None,
        transmitted: Sequence[int] | None = None,
        radar_map: Tensor | None = None,
    ) -> tuple[Tensor, Tensor]:
        """Heat (B, 1, A', N') and regression (B, 8, A', N') from cached range-Doppler cubes
        (B, N, C, R), uint8 images (B, H, W, 3), pillar grids (B, 4, A, N), an Rx mask (B, R)
        and a Tx mask (B, T) or None for all Tx — None where the stack does not use the
        sensor. ``transmitted``: the Tx the radar ran when the cubes come from a deployed
        radar (None: all Tx, the simulated training data). ``radar_map``: the normalised RA
        maps (B, A, N) already computed for fixed masks (``training.ra_cache``), used instead
        of ``rd`` and the masks."""
        radar = radar_map
        if self.frontend is not None and radar is None:
            if rd is None or mask is None:
                raise ConfigError(f"stack {self.stack!r} needs range-Doppler cubes and a mask")
            radar = self.radar_input_rd(rd, mask, tx_mask, transmitted)
        img = None
        if self.config.detector.has_camera and image is not None:
            img = self.image_input(image)
        lid = lidar if self.config.detector.has_lidar else None
        heat, reg = self.detector(radar, img, lid)
        return heat, reg

    def predict(
        self,
        rd: Tensor | None,
        image: Tensor | None,
        lidar: Tensor | None,
        mask: Tensor | None,
        tx_mask: Tensor | None = None,
        transmitted: Sequence[int] | None = None,
    ) -> Tensor:
        """Boxes (B, K, 8) — score, x, y, z, w, l, h, yaw — from the same inputs as forward."""
        heat, reg = self(rd, image, lidar, mask, tx_mask, transmitted)
        return self.detector.decode(heat, reg)

    def _frontend(self) -> RadarFrontend:
        if self.frontend is None:
            raise ConfigError(f"stack {self.stack!r} has no radar branch")
        return self.frontend
