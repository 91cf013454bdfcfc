"""The deploy model: what the ONNX graph computes, as a torch module built from a trained model.

Inputs are what the vehicle delivers, with no batch axis: ``radar_adc`` int16 ``(n_chirp, n_R,
n_sample, 2)`` in the ``hwconfig.adc`` wire layout of the active Rx, ``image`` uint8 ``(H, W,
3)``, ``lidar_grid`` float32 ``(4, A, N)`` -- only those the stack uses. The design modules are
gone: their hard masks live on as the choice of Rx and of Tx, folded into the front-end's
steering and DDM decoding (``frontend_graph.RadarFrontendGraph``): the radar transmits only the
kept Tx (``TX_EN_MASK``), so the graph decodes with the gap they leave. The detector and its
box decoding are the trained ones, shared (not copied) with the source model. Output:
``boxes`` float32 ``(K, 8)``.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch
from torch import Tensor, nn

from deeperradar.hwconfig.adc import to_complex
from deeperradar.hwconfig.ddm_code import DecodableTx, as_decodable
from deeperradar.hwconfig.errors import ExportError
from deeperradar.runtime.manifest import IMAGE_INPUT, LIDAR_INPUT, RADAR_INPUT
from deeperradar.training.model import DeeperRadarModel

from .frontend_graph import RadarFrontendGraph


class DeployModel(nn.Module):
    """Active-Rx ADC (+ image, LiDAR grid) -> boxes (K, 8): front-end, detector, decode.

    ``tx``: the Tx the radar transmits (ascending; None: all of them), checked here unless it
    is a ``DecodableTx`` (checked already).
    """

    def __init__(
        self,
        model: DeeperRadarModel,
        rx: Sequence[int],
        tx: DecodableTx | Sequence[int] | None = None,
    ) -> None:
        super().__init__()
        cfg = model.config
        self.stack = model.stack
        self.rx = tuple(int(r) for r in rx)
        checked = as_decodable(model.profile, tx)
        self.tx = checked.tx
        self.has_radar = cfg.detector.has_radar
        self.has_camera = cfg.detector.has_camera
        self.has_lidar = cfg.detector.has_lidar
        self.frontend: RadarFrontendGraph | None = None
        if self.has_radar:
            if cfg.frontend.method != "gap":
                raise ExportError(
                    f"the model was trained with the {cfg.frontend.method!r} DDM decoding; the "
                    "deploy front-end implements the 'gap' method only"
                )
            self.frontend = RadarFrontendGraph(
                model.profile,
                self.rx,
                cfg.detector.floor_db,
                cfg.frontend.window,
                tx=checked,
            )
        self.detector = model.detector
        self.profile = model.profile
        self.image_size = cfg.detector.image_size
        self.lidar_channels = cfg.detector.lidar_channels

    @property
    def input_names(self) -> tuple[str, ...]:
        """The graph's inputs in order (the manifest's order): radar, image, LiDAR."""
        flags = (
            (self.has_radar, RADAR_INPUT),
            (self.has_camera, IMAGE_INPUT),
            (self.has_lidar, LIDAR_INPUT),
        )
        return tuple(name for used, name in flags if used)

    def input_shapes(self) -> dict[str, tuple[int, ...]]:
        p = self.profile
        shapes = {
            RADAR_INPUT: (p.n_chirp, len(self.rx), p.n_sample, 2),
            IMAGE_INPUT: (*self.image_size, 3),
            LIDAR_INPUT: (self.lidar_channels, p.n_angle, p.n_range),
        }
        return {name: shapes[name] for name in self.input_names}

    def forward(
        self,
        radar_adc: Tensor | None = None,
        image: Tensor | None = None,
        lidar_grid: Tensor | None = None,
    ) -> Tensor:
        radar = img = lidar = None
        if self.frontend is not None:
            if radar_adc is None:
                raise ExportError(f"stack {self.stack!r} needs {RADAR_INPUT}")
            radar = self.frontend(radar_adc)  # (1, A, N) in [0, 1]
        if self.has_camera:
            if image is None:
                raise ExportError(f"stack {self.stack!r} needs {IMAGE_INPUT}")
            img = image.permute(2, 0, 1)[None].to(torch.float32) / 255.0  # (1, 3, H, W)
        if self.has_lidar:
            if lidar_grid is None:
                raise ExportError(f"stack {self.stack!r} needs {LIDAR_INPUT}")
            lidar = lidar_grid[None]  # (1, 4, A, N)
        heat, reg = self.detector(radar, img, lidar)
        boxes: Tensor = self.detector.decode(heat, reg)[0]  # (K, 8)
        return boxes


def deploy_feeds(
    deploy: DeployModel, iq: np.ndarray | None, image: np.ndarray | None, lidar: np.ndarray | None
) -> dict[str, np.ndarray]:
    """The graph's feeds of one frame: int16 I/Q (C, N, 16, 2) of all Rx -> the active Rx's wire.

    ``iq`` is the quantised frame of every receiver (``hwconfig.adc.quantize``); only the
    active ones are kept, in the wire order (chirp, rx, sample, I/Q) the radar streams.
    """
    feeds: dict[str, np.ndarray] = {}
    if deploy.has_radar:
        if iq is None:
            raise ExportError(f"stack {deploy.stack!r} needs ADC frames")
        feeds[RADAR_INPUT] = np.ascontiguousarray(iq[:, :, list(deploy.rx)].transpose(0, 2, 1, 3))
    if deploy.has_camera:
        if image is None:
            raise ExportError(f"stack {deploy.stack!r} needs images")
        feeds[IMAGE_INPUT] = np.ascontiguousarray(image, dtype=np.uint8)
    if deploy.has_lidar:
        if lidar is None:
            raise ExportError(f"stack {deploy.stack!r} needs LiDAR grids")
        feeds[LIDAR_INPUT] = np.ascontiguousarray(lidar, dtype=np.float32)
    return feeds


@torch.no_grad()
def source_boxes(
    model: DeeperRadarModel,
    rx: Sequence[int],
    iq: np.ndarray | None,
    image: np.ndarray | None,
    lidar: np.ndarray | None,
    tx: Sequence[int] | None = None,
) -> np.ndarray:
    """What the source (training) model predicts for one frame with the deploy mask, (K, 8).

    The reference the export is verified against: the torch front-end on all 16 Rx under the
    hard 0/1 mask of ``rx``, the detector and its decoding. ``tx``: the Tx that transmitted
    ``iq`` (None: all): the torch twin then weighs the virtual array by their hard 0/1 Tx mask
    and decodes as the deployed radar does (``transmitted``, the gap they leave). A model
    without a Tx design on all Tx is decoded exactly as in training.
    """
    cfg = model.config.detector
    p = model.profile
    radar = img = lid = None
    if cfg.has_radar and iq is not None and model.frontend is not None:
        mask = torch.zeros(1, p.n_rx)
        mask[0, list(rx)] = 1.0
        subset = tx is not None and tuple(tx) != tuple(range(p.n_tx))
        tx_mask = None
        if subset or model.mimo_tx is not None:
            tx_mask = torch.zeros(1, p.n_tx)
            tx_mask[0, list(range(p.n_tx)) if tx is None else list(tx)] = 1.0
        transmitted = tx if subset else None  # a DecodableTx stays one: checked once
        adc = torch.from_numpy(to_complex(iq))[None]  # (1, C, N, 16) complex64
        rd = model.frontend.range_doppler(adc)  # the range-Doppler cube of all 16 Rx
        radar = model.radar_input_rd(rd, mask, tx_mask, transmitted)  # (1, A, N)
    if cfg.has_camera and image is not None:
        img = model.image_input(torch.from_numpy(np.ascontiguousarray(image))[None])
    if cfg.has_lidar and lidar is not None:
        lid = torch.from_numpy(np.ascontiguousarray(lidar, dtype=np.float32))[None]
    heat, reg = model.detector(radar, img, lid)
    out: np.ndarray = model.detector.decode(heat, reg)[0].numpy()
    return out
