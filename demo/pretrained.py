"""The model the demo ships: a small R+C checkpoint, so the main job needs no training.

``demo/shipped_model/checkpoint.pt`` (weights only, a few MB) and its ``metrics.json`` are
package data. They were made by exactly the demo's own training (``deeperradar-demo
--train`` with its defaults), written as the ``deeperradar-train`` command below; a test
(tests/demo/test_pretrained.py) proves that they still load and export with the current code
and that the command still describes the demo's defaults. After a change to the profile,
the simulator's scenes or the model, make them again::

    deeperradar-train {TRAIN_ARGS} --out DIR
    python -m deeperradar.demo.pretrained DIR    # keeps the weights, drops the optimizer state

Beside it, so the lean install (``pip install .``, no torch) runs the runtime out of the box
(``.ci/lean_runtime.sh``): ``export/``, what ``deeperradar-export`` makes of the checkpoint
(the test re-exports it and compares), and ``replay/``, the first two of the demo's test
frames with their camera (the demo's replay stage, ``stages._replay`` with 2 frames)::

    deeperradar-export demo/shipped_model/checkpoint.pt --out demo/shipped_model/export \
        --ap-frames 60 --force
    deeperradar-run demo/shipped_model/export --emulate-replay demo/shipped_model/replay \
        --frames 10 --boxes-out boxes.jsonl
"""

from __future__ import annotations

import json
import shutil
import sys
from pathlib import Path
from typing import Any

from deeperradar.hwconfig.errors import ConfigError

SHIPPED = Path(__file__).resolve().parent / "shipped_model"
CHECKPOINT = "checkpoint.pt"
METRICS = "metrics.json"
# The demo's defaults (cli.TRAIN_DEFAULTS) as deeperradar-train flags; checkpoint_every is
# steps // 4 as the demo sets it.
TRAIN_ARGS = (
    "--profile mini --stack R+C --mode budget --lam 0.05 --width 16 --n-train 640 --n-test 60 "
    "--steps 1000 --batch-size 8 --seed 0 --checkpoint-every 250"
)
# What a shipped checkpoint keeps: enough to rebuild, export and describe the model.
KEEP = ("config", "profile", "model", "step", "metrics", "mimo")

__doc__ = (__doc__ or "").replace("{TRAIN_ARGS}", TRAIN_ARGS)


def available() -> bool:
    """Whether this install carries the shipped checkpoint and its metrics."""
    return (SHIPPED / CHECKPOINT).is_file() and (SHIPPED / METRICS).is_file()


def shipped_config() -> Any:
    """The TrainConfig the shipped checkpoint was trained with (ConfigError if none ships)."""
    from deeperradar.training.checkpoint import read_payload
    from deeperradar.training.config import TrainConfig

    if not available():
        raise ConfigError(
            f"this install has no shipped model ({SHIPPED / CHECKPOINT}); train one with "
            "deeperradar-demo --train"
        )
    return TrainConfig.from_json(read_payload(SHIPPED / CHECKPOINT)["config"])


def install_into(run_dir: Path) -> dict[str, Any]:
    """Copy the shipped checkpoint and metrics into a demo run's ``train/``; its metrics."""
    run_dir.mkdir(parents=True, exist_ok=True)
    for name in (CHECKPOINT, METRICS):
        shutil.copyfile(SHIPPED / name, run_dir / name)
    metrics: dict[str, Any] = json.loads((run_dir / METRICS).read_text(encoding="utf-8"))
    return metrics


def slim(run_dir: Path, dest: Path = SHIPPED) -> Path:
    """Write the checkpoint of a finished ``deeperradar-train`` run, without its optimizer and
    RNG state, and its metrics.json into ``dest`` (the package data folder ``shipped_model/``)."""
    import torch

    from deeperradar.training.checkpoint import read_payload, save_checkpoint

    raw = read_payload(run_dir / CHECKPOINT)
    dest.mkdir(parents=True, exist_ok=True)
    payload = {k: v for k, v in raw.items() if k in KEEP}
    path = save_checkpoint(dest / CHECKPOINT, payload)
    prev = path.with_name(path.name + ".prev")
    prev.unlink(missing_ok=True)
    shutil.copyfile(run_dir / METRICS, dest / METRICS)
    torch.load(path, map_location="cpu", weights_only=True)  # it reads back
    return path


if __name__ == "__main__":  # python -m deeperradar.demo.pretrained RUN_DIR
    if len(sys.argv) != 2:
        sys.exit("usage: python -m deeperradar.demo.pretrained RUN_DIR")
    slim(Path(sys.argv[1]))
