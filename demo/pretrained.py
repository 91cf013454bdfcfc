"""The model the demo ships: a converged R+C checkpoint, so the main job needs no training.

``demo/shipped_model/checkpoint.pt`` (weights only, under 1 MB) and its ``metrics.json`` are
package data: the ``RC-learned-3-s0`` run of the training recipe (``docs/results/recipe``:
its learning curve, test dump and AP), the ``deeperradar-train`` command below. Its n_R was
chosen on validation: of the recipe's runs, the n_R-3 ones reach the full array's validation
AP within the spread of its two seeds (BEV 66.3 learned / 65.4 heuristic against 67.6 and
65.9), so the demo runs 3 of 16 receivers, and the learned subset had the higher validation
AP of the two. A test (tests/demo/test_pretrained.py) proves that the checkpoint is that
command's configuration and still loads and exports with the current code. After a change
to the profile, the simulator's scenes or the model, make it again (about 45 minutes on one
core)::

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
from deeperradar.hwconfig.files import write_atomic

SHIPPED = Path(__file__).resolve().parent / "shipped_model"
CHECKPOINT = "checkpoint.pt"
METRICS = "metrics.json"
# The recipe run the demo ships (docs/results/recipe/COMMAND.md), as deeperradar-train flags.
TRAIN_ARGS = (
    "--profile mini --stack R+C --mode learned --n-r 3 --width 16 --n-train 4000 --n-val 400 "
    "--n-test 600 --data-seed 0 --batch-size 8 --lr 2e-3 --lr-warmup 500 --lr-schedule cosine "
    "--lr-final 0.05 --weight-decay 1e-4 --val-every 1000 --keep-best --log-every 50 "
    "--checkpoint-every 500 --mimo-warmup 2000 --hard-steps 2000 --anneal-noise --seed 0 "
    "--steps 10000"
)
# The shipped model's test split has 600 frames; simulating them all would make the main job
# minutes longer, so the demo scores its export on the first 60 (a trained run's on its split).
SHIPPED_AP_FRAMES = 60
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


def shipped_test_ap(metrics: dict[str, Any]) -> dict[str, Any] | None:
    """The shipped run's test AP on its whole test split, with its frame count: the ``test``
    of its metrics (what ``install_into`` returns), None when they hold none."""
    test = metrics.get("test")
    return test if isinstance(test, dict) and "ap3d" in test else None


def slim(run_dir: Path, dest: Path = SHIPPED) -> Path:
    """Write the checkpoint of a finished ``deeperradar-train`` run, without its optimizer and
    RNG state, and its metrics.json into ``dest`` (the package data folder ``shipped_model/``)."""
    import torch

    from deeperradar.training.checkpoint import read_payload, save_checkpoint
    from deeperradar.training.provenance import portable_provenance

    raw = read_payload(run_dir / CHECKPOINT)
    dest.mkdir(parents=True, exist_ok=True)
    payload = {k: v for k, v in raw.items() if k in KEEP}
    metrics = json.loads((run_dir / METRICS).read_text(encoding="utf-8"))
    metrics["provenance"] = portable_provenance(metrics.get("provenance"))  # no machine path
    if "metrics" in payload:  # the checkpoint's own copy (JSON text), made portable alike
        inner = json.loads(payload["metrics"])
        inner["provenance"] = portable_provenance(inner.get("provenance"))
        payload["metrics"] = json.dumps(inner)
    path = save_checkpoint(dest / CHECKPOINT, payload)
    prev = path.with_name(path.name + ".prev")
    prev.unlink(missing_ok=True)
    write_atomic(dest / METRICS, json.dumps(metrics, indent=1) + "\n")
    torch.load(path, map_location="cpu", weights_only=True)  # it reads back
    return path


if __name__ == "__main__":  # python -m deeperradar.demo.pretrained RUN_DIR
    if len(sys.argv) != 2:
        sys.exit("usage: python -m deeperradar.demo.pretrained RUN_DIR")
    slim(Path(sys.argv[1]))
