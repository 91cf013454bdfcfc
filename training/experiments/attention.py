"""The attention pictures of the paper's Fig. 6, from trained R+C checkpoints at several n_R.

Top row: image-to-polar attention. For the queries at the ground-truth box centres of one test
frame, the weights ``A_i`` puts on the rows of the image column each query's azimuth projects
to, painted back into the image (every FPN level, at its own row resolution) over the frame.
Bottom: per range row, the variance over azimuth of the radar attention ``A_r`` (averaged over
the queries of that row): a sharp, local attention has a high variance; a flat one, which the
radar map cannot support, has a low one.

    python -m deeperradar.training.experiments.attention \
        --names RC-learned-3-s0,RC-learned-7-s0,RC-heuristic-16-s0
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import torch

from deeperradar.hwconfig.cli_common import module_parser
from deeperradar.hwconfig.errors import DeeperRadarError

from ..checkpoint import load_checkpoint
from ..detector.backbones import CameraBackbone
from ..detector.fusion import FusionLayer
from ..detector.targets import encode_targets
from ..model import DeeperRadarModel
from ..selection import to_tensors
from ..splits import read_test_outside_experiment


def _last_layer(model: DeeperRadarModel) -> FusionLayer:
    layer = model.detector.layers[-1]
    if not isinstance(layer, FusionLayer):
        raise TypeError(f"expected a FusionLayer, got {type(layer).__name__}")
    return layer


def image_attention_map(
    model: DeeperRadarModel, heat_target: np.ndarray, height: int, width: int
) -> np.ndarray:
    """(H, W) image map of the image attention of the queries at box centres (last forward)."""
    det = model.detector
    image_att = _last_layer(model).image
    if image_att is None:
        raise ValueError("the model has no camera branch")
    att = image_att.last_attention[0].numpy()  # (A', N', H_tot)
    centres = np.argwhere(heat_target == 1.0)  # (M, 2) (a, r)
    out = np.zeros((height, width))
    if len(centres) == 0:
        return out
    rows = []
    for s in CameraBackbone.STRIDES:
        rows += [(s, h) for h in range(height // s)]
    for a, r in centres:
        w_a = [getattr(det, f"column_w{i}")[a].numpy() for i in range(3)]  # (W_l,) per level
        for (s, h), weight in zip(rows, att[a, r], strict=True):
            level = CameraBackbone.STRIDES.index(s)
            col = np.repeat(w_a[level], s)[:width]  # (W,)
            out[h * s : (h + 1) * s, :] += weight * col[None, :]
    return out


def radar_attention_variance(model: DeeperRadarModel) -> np.ndarray:
    """(N',) mean over queries of the variance over azimuth keys of A_r, per range row."""
    radar_att = _last_layer(model).radar
    if radar_att is None:
        raise ValueError("the model has no radar branch")
    att = radar_att.last_attention[0].numpy()  # (N', A'_q, A'_k)
    out: np.ndarray = att.var(axis=-1).mean(axis=-1)
    return out


def main(argv: list[str] | None = None) -> int:
    ap = module_parser(
        "deeperradar.training.experiments.attention", "Fig. 6 attention pictures of R+C checkpoints"
    )
    ap.add_argument("--runs", type=Path, default=Path("docs/results/detect/runs"))
    ap.add_argument("--names", default="RC-learned-3-s0,RC-learned-7-s0,RC-heuristic-16-s0")
    ap.add_argument("--cache-dir", type=Path, default=Path("runs/cache"))
    ap.add_argument("--frame", type=int, default=0, help="test frame to show")
    ap.add_argument("--out", type=Path, default=Path("docs/results/detect/attention.png"))
    args = ap.parse_args(argv)
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = args.names.split(",")
    try:
        cks = [load_checkpoint(args.runs / n / "checkpoint.pt") for n in names]
    except DeeperRadarError:
        return 2
    why = "attention figure of one test frame"
    log_path = args.out.parent / "access.jsonl"
    cfg, prof = cks[0].config, cks[0].profile
    frames = read_test_outside_experiment(cfg, prof, args.cache_dir, "attention", log_path, why)
    fig, axes = plt.subplots(2, len(cks), figsize=(4.2 * len(cks), 5.4), squeeze=False)
    for j, (name, ck) in enumerate(zip(names, cks, strict=True)):
        model = ck.model
        b = to_tensors(frames, [args.frame], model, torch.device("cpu"))
        mask = model.mimo.hard_mask()[None]
        with torch.no_grad():
            model(b["rd"], b["image"], b["lidar"], mask)
        heat, _, _ = encode_targets(frames.boxes[args.frame], model.detector.grid)
        image = np.asarray(frames.image[args.frame])
        h, w = image.shape[:2]
        amap = image_attention_map(model, heat, h, w)
        ax = axes[0, j]
        ax.imshow(image)
        shown = ax.imshow(amap, cmap="magma", alpha=0.55)
        label = "attention weight, summed over the box centres"
        fig.colorbar(shown, ax=ax, label=label, shrink=0.7)
        n_r = int(mask.sum())
        ax.set_title(f"{name}: n_R={n_r}\nimage-to-polar attention at the box centres", fontsize=8)
        ax.axis("off")
        var = radar_attention_variance(model)
        ax = axes[1, j]
        ax.plot(model.detector.grid.range_centres, var)
        ax.set_xlabel("range (m)")
        ax.set_ylabel("variance of A_r over azimuth")
        ax.grid(alpha=0.3)
    fig.tight_layout()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out, dpi=120)
    return 0


if __name__ == "__main__":
    sys.exit(main())
