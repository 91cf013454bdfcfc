"""The fusion detector: backbones, polar queries, sequential cross-attention, BEV decoder, head.

``FusionDetector(profile, config)`` builds only the branches of ``config.stack``; its forward
takes the normalised radar map, the image and the LiDAR pillar grid (None for sensors the stack
does not use) and returns the heat map and regression on the polar BEV grid. ``decode`` turns
them into a fixed number of boxes.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

from deeperradar.hwconfig.errors import ConfigError
from deeperradar.hwconfig.profile import Profile

from .backbones import CameraBackbone, GridBackbone
from .config import DetectorConfig
from .decode import decode_boxes
from .fusion import FusionLayer
from .grid import PolarGrid, column_weights
from .head import PolarHead


class FusionDetector(nn.Module):
    """Polar-BEV fusion detector of the stacks R, C, L, R+C, R+L, R+C+L (DESIGN 4.4)."""

    sin_centres: Tensor  # (A',) buffers
    range_centres: Tensor  # (N',)

    def __init__(
        self,
        profile: Profile,
        config: DetectorConfig,
        camera_intrinsics: tuple[float, float, float, float] | None = None,
    ) -> None:
        super().__init__()
        self.profile = profile
        self.config = cfg = config
        self.grid = PolarGrid.for_profile(profile, cfg.bev_stride)
        n_a, n_r = self.grid.shape
        c = cfg.width
        self.register_buffer(
            "sin_centres", torch.tensor(self.grid.sin_centres, dtype=torch.float32)
        )
        self.register_buffer(
            "range_centres", torch.tensor(self.grid.range_centres, dtype=torch.float32)
        )
        # Learnable polar queries: one per BEV cell, factorised + a free part.
        self.query_az = nn.Parameter(0.02 * torch.randn(n_a, 1, c))
        self.query_range = nn.Parameter(0.02 * torch.randn(1, n_r, c))
        self.query_cell = nn.Parameter(torch.zeros(n_a, n_r, c))
        self.radar = GridBackbone(1, c, cfg.bev_stride) if cfg.has_radar else None
        self.lidar = GridBackbone(cfg.lidar_channels, c, cfg.bev_stride) if cfg.has_lidar else None
        self.camera: CameraBackbone | None = None
        if cfg.has_camera:
            if camera_intrinsics is None:
                raise ConfigError(f"stack {cfg.stack!r} needs the camera intrinsics")
            self.camera = CameraBackbone(c)
            h, w = cfg.image_size
            rows = 0
            for i, s in enumerate(CameraBackbone.STRIDES):
                wts = column_weights(self.grid.sin_centres, camera_intrinsics, w, w // s)
                self.register_buffer(f"column_w{i}", torch.from_numpy(wts))  # (A', W_l)
                rows += h // s
            self.row_embed = nn.Parameter(0.02 * torch.randn(rows, c))  # which level and row
        self.layers = nn.ModuleList(
            FusionLayer(c, n_a, cfg.has_camera, cfg.has_radar, cfg.has_lidar)
            for _ in range(cfg.n_fusion_layers)
        )
        d = torch.arange(-(n_a - 1), n_a, dtype=torch.float32)
        for layer in self.layers:  # radar attention starts local in azimuth (sigma 2 cells)
            assert isinstance(layer, FusionLayer)
            if layer.radar is not None:
                layer.radar.rel_bias.data = -0.5 * (d / 2.0) ** 2
        self.head = PolarHead(c, cfg.decoder_depth, cfg.velocity)

    # ------------------------------------------------------------------ branches
    def image_columns(self, image: Tensor) -> Tensor:
        """Image (B, 3, H, W) -> the column each azimuth sees, all levels (B, A', H_tot, C)."""
        assert self.camera is not None
        levels = self.camera(image)  # [(B, C, H_l, W_l)]
        cols = [
            torch.einsum("bchw,aw->bahc", feat, getattr(self, f"column_w{i}"))
            for i, feat in enumerate(levels)
        ]
        out: Tensor = torch.cat(cols, dim=2) + self.row_embed  # (B, A', H_tot, C)
        return out

    def _check(self, name: str, x: Tensor | None, want: tuple[int, ...], needed: bool) -> None:
        if needed and x is None:
            raise ConfigError(f"stack {self.config.stack!r} needs the {name} input, got None")
        if needed and x is not None and tuple(x.shape[1:]) != want:
            raise ConfigError(
                f"{name} input must be (B, {', '.join(map(str, want))}), got {tuple(x.shape)}"
            )

    def forward(
        self, radar: Tensor | None, image: Tensor | None, lidar: Tensor | None
    ) -> tuple[Tensor, Tensor]:
        """radar (B, A, N) in [0, 1], image (B, 3, H, W) in [0, 1], lidar (B, 4, A, N)
        -> heat logits (B, 1, A', N'), regression (B, 8, A', N')."""
        cfg, p = self.config, self.profile
        self._check("radar", radar, (p.n_angle, p.n_range), cfg.has_radar)
        self._check("image", image, (3, *cfg.image_size), cfg.has_camera)
        self._check("lidar", lidar, (cfg.lidar_channels, p.n_angle, p.n_range), cfg.has_lidar)
        feats = [x for x in (radar, image, lidar) if x is not None]
        batch = feats[0].shape[0]
        q = (self.query_az + self.query_range + self.query_cell).expand(batch, -1, -1, -1)
        r_feat = l_feat = cols = None
        if self.radar is not None and radar is not None:
            r_feat = self.radar(radar[:, None]).permute(0, 2, 3, 1)  # (B, A', N', C)
        if self.lidar is not None and lidar is not None:
            l_feat = self.lidar(lidar).permute(0, 2, 3, 1)
        if self.camera is not None and image is not None:
            cols = self.image_columns(image)
        for layer in self.layers:
            q = layer(q, cols, r_feat, l_feat)  # (B, A', N', C)
        heat, reg = self.head(q.permute(0, 3, 1, 2))
        return heat, reg

    def decode(self, heat: Tensor, reg: Tensor) -> Tensor:
        """(B, 1, A', N'), (B, 8, A', N') -> boxes (B, K, 8): score, x, y, z, w, l, h, yaw;
        with the velocity head (B, 10, A', N') -> (B, K, 10), then vx, vy over ground."""
        return decode_boxes(
            heat,
            reg,
            self.sin_centres,
            self.range_centres,
            self.grid.sin_step,
            self.grid.range_step,
            self.config.top_k,
        )
