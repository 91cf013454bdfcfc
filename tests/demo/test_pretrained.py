"""The model the demo ships: it still loads and exports with the current code, and the
documented ``deeperradar-train`` command is the recipe run it was taken from."""

from __future__ import annotations

import dataclasses
import json
import logging
import shlex
from pathlib import Path

import numpy as np
import onnx
import pytest
from onnx import numpy_helper

from deeperradar.demo import pretrained
from deeperradar.export.exporter import ExportConfig, run_export
from deeperradar.hwconfig import load_profile
from deeperradar.hwconfig.emu.adc_sources import ReplaySource
from deeperradar.hwconfig.profile import DEFAULT_PROFILE
from deeperradar.runtime.manifest import SCHEMA_VERSION, Manifest
from deeperradar.runtime.sensor_replay import SensorReplay
from deeperradar.training.checkpoint import load_checkpoint
from deeperradar.training.cli_train import build_parser, config_from_args
from deeperradar.training.experiments.records import renamed


def test_the_install_carries_the_shipped_model() -> None:
    """Package data (pyproject): a non-editable install, as CI's, has it too."""
    assert pretrained.available(), pretrained.SHIPPED


RECIPE_RUN = Path(__file__).resolve().parents[2] / "docs/results/recipe/runs/RC-learned-3-s0"


def _documented() -> object:
    args = build_parser().parse_args([*shlex.split(pretrained.TRAIN_ARGS), "--out", "x"])
    return config_from_args(args)


def test_the_documented_command_is_the_recipe_run_it_ships() -> None:
    """TRAIN_ARGS is the recipe run of docs/results/recipe whose dump gives its test AP."""
    run = json.loads((RECIPE_RUN / "run.json").read_text())
    assert json.loads(_documented().to_json()) == run["config"]  # type: ignore[attr-defined]
    metrics = json.loads((pretrained.SHIPPED / pretrained.METRICS).read_text())
    assert metrics["mimo"]["rx"] == run["rx"]
    assert metrics["test"]["ap3d"] == pytest.approx(run["test"]["ap3d"]["ap"])
    assert metrics["test"]["apbev"] == pytest.approx(run["test"]["apbev"]["ap"])


def test_the_shipped_checkpoint_is_that_training_and_small() -> None:
    assert pretrained.shipped_config() == _documented()
    assert (pretrained.SHIPPED / pretrained.CHECKPOINT).stat().st_size < 5_000_000
    ckpt = load_checkpoint(pretrained.SHIPPED / pretrained.CHECKPOINT, DEFAULT_PROFILE)
    metrics = json.loads((pretrained.SHIPPED / pretrained.METRICS).read_text())
    assert ckpt.metrics == metrics  # the metrics beside it are the checkpoint's own
    assert metrics["steps"] == ckpt.config.steps and metrics["stack"] == "R+C"
    assert not str(metrics["provenance"]["git_dir"]).startswith("/")  # no machine path


def test_the_shipped_checkpoint_loads_and_exports(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    caplog.set_level(logging.INFO, logger="deeperradar.export.exporter")
    result = run_export(
        ExportConfig(
            checkpoint=pretrained.SHIPPED / pretrained.CHECKPOINT,
            out=tmp_path / "export",
            verify_frames=2,
            ap_frames=2,
        )
    )
    metrics = json.loads((pretrained.SHIPPED / pretrained.METRICS).read_text())
    # at the learned budget (the shipped metrics.json predates the rename: "n_rx" there)
    assert result.manifest.n_r == renamed(metrics)["mimo"]["n_r"]
    assert {p.name for p in (tmp_path / "export").iterdir()} >= {
        "model.onnx",
        "manifest.json",
        "channels.json",
    }
    said = [r.getMessage() for r in caplog.records]  # the progress a user watches
    assert any(m.startswith("export: simulating 2 held-out") for m in said), said
    assert any(m.startswith("export: ONNX Runtime against PyTorch") for m in said), said
    _is_the_shipped_export(tmp_path / "export")


SHIPPED_EXPORT = pretrained.SHIPPED / "export"
# What an export measures on the machine that runs it, not what it is: the AP frames asked
# for, the timing, and the .onnx sha256 (the model's metadata embeds both).
MEASURED = ("verify_frames", "ap_frames", "agreement", "ap_torch", "ap_onnx_fp32", "ap_gap_fp32",
            "ms_per_frame_fp32", "ap_onnx")  # fmt: skip


def _graph(path: Path) -> onnx.ModelProto:
    model = onnx.load(str(path))
    del model.metadata_props[:]  # the embedded manifest: compared as manifest.json
    return model


def _at_most_one_ulp_apart(a: np.ndarray, b: np.ndarray) -> bool:
    """Equal, or (floats) within one unit in the last place: a constant folded from
    trigonometry (the steering) may round differently where numpy's kernels differ by CPU."""
    if a.dtype != b.dtype or a.shape != b.shape:
        return False
    if not np.issubdtype(a.dtype, np.floating):
        return bool(np.array_equal(a, b))
    ulp = np.spacing(np.maximum(np.abs(a), np.abs(b)))
    return bool(np.all(np.abs(a - b) <= ulp))


def _is_the_shipped_export(fresh: Path) -> None:
    """``fresh`` (deeperradar-export of the shipped checkpoint, now) is the shipped export."""
    shipped = Manifest.from_json((SHIPPED_EXPORT / "manifest.json").read_text())
    shipped.check_onnx((SHIPPED_EXPORT / "model.onnx").read_bytes())  # the sha, the metadata
    ours = json.loads((fresh / "manifest.json").read_text())
    # the shipped export may predate this schema (2: n_R as "n_rx"): read as the runtime reads
    # it and written in this schema, it must be the fresh export, field for field
    assert ours["schema_version"] == SCHEMA_VERSION
    theirs = json.loads(dataclasses.replace(shipped, schema_version=SCHEMA_VERSION).to_json())
    for doc in (ours, theirs):
        doc["onnx"].pop("sha256")
        for key in MEASURED:
            doc["exported_metrics"].pop(key)
    assert ours == theirs
    assert (fresh / "channels.json").read_text() == (SHIPPED_EXPORT / "channels.json").read_text()
    a, b = _graph(fresh / "model.onnx"), _graph(SHIPPED_EXPORT / "model.onnx")
    assert [(n.op_type, list(n.input), list(n.output)) for n in a.graph.node] == [
        (n.op_type, list(n.input), list(n.output)) for n in b.graph.node
    ]
    ta = {t.name: numpy_helper.to_array(t) for t in a.graph.initializer}
    tb = {t.name: numpy_helper.to_array(t) for t in b.graph.initializer}
    assert ta.keys() == tb.keys()
    differ = [k for k in ta if not _at_most_one_ulp_apart(ta[k], tb[k])]
    assert not differ, differ


def test_the_ulp_comparison_is_not_vacuous() -> None:
    a = np.array([1.0, -0.5, 1e-3], dtype=np.float32)
    assert _at_most_one_ulp_apart(a, np.nextafter(a, np.float32(2)))
    assert not _at_most_one_ulp_apart(a, a + 2 * np.spacing(a))
    assert not _at_most_one_ulp_apart(np.array([3]), np.array([4]))


def test_the_shipped_replay_is_what_the_lean_install_streams() -> None:
    """demo/shipped_model/replay: a few of the demo's test frames (all 16 Rx) and their camera,
    so the shipped R+C export runs on the lean install (.ci/lean_runtime.sh)."""
    replay = pretrained.SHIPPED / "replay"
    profile = load_profile(DEFAULT_PROFILE)
    assert len(ReplaySource(replay, profile)) == 2
    assert SensorReplay(replay).frames == 2
    manifest = Manifest.from_json((SHIPPED_EXPORT / "manifest.json").read_text())
    manifest.check_profile(profile)  # the export and the replay are of one profile


def test_the_demo_says_which_model_it_runs_and_prints_its_test_split_ap(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """The shipped model's stage line names its design (a learned 3-Rx subset), its export is
    scored on the first 60 test frames, and the summary prints its AP on its whole split."""
    from deeperradar.demo import cli as cli_demo
    from deeperradar.demo import stages

    train = pretrained.shipped_config()
    config = stages.DemoConfig(out=tmp_path / "demo", train=train, shipped=True)
    profile = load_profile(DEFAULT_PROFILE)
    line = stages._stage_lines(config, profile)["training"]
    assert "the shipped model (R+C on mini, 10000 steps on 4000 frames, learned 3-Rx subset" in line
    assert stages.ap_frames(config) == pretrained.SHIPPED_AP_FRAMES == 60
    trained = stages.DemoConfig(out=tmp_path / "t", train=cli_demo._train_config(
        cli_demo.build_parser().parse_args(["--train", "--n-test", "8"])))  # fmt: skip
    assert stages.ap_frames(trained) == 8 and "learned budget" in stages._stage_lines(
        trained, profile)["training"]  # fmt: skip
    test = pretrained.shipped_test_ap(pretrained.install_into(config.out / "train"))
    metrics = json.loads((pretrained.SHIPPED / pretrained.METRICS).read_text())
    assert test is not None and test["ap3d"] == metrics["test"]["ap3d"] and test["n_frames"] == 600
    summary = {"design": stages.design_text(train), "n_r": 3, "rx": [0, 3, 5], "ap_onnx": None,
               "ap_torch": None, "ap_frames": 60, "boxes_per_frame": 0.0, "min_score": 0.3,
               "frames_streamed": 0, "frames_dropped": {}, "frames_refused": {},
               "took_s": {"train_s": 0, "export_s": 0, "replay_s": 0, "stream_s": 0},
               "ap_test_split": test, "model": "shipped"}  # fmt: skip
    cli_demo.print_summary(summary, config, config.out, config.out / "stream-1")
    text = capsys.readouterr().out
    assert "receivers          n_R = 3, Rx [0, 3, 5] (learned 3-Rx subset)" in text
    assert f"AP3D {metrics['test']['ap3d']:.1f}" in text and "on 600 test frames" in text
