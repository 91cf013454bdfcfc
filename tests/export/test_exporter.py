"""deeperradar-export end to end on a tiny checkpoint: files, manifest, verification, errors."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import onnx
import pytest
import torch

from deeperradar.export import exporter as exporter_mod
from deeperradar.export.cli import main
from deeperradar.export.exporter import ExportConfig, held_out_frames, run_export
from deeperradar.export.graph import DeployModel, deploy_feeds, source_boxes
from deeperradar.export.onnx_io import METADATA_KEY, op_types
from deeperradar.export.verify import Agreement, compare_boxes, session
from deeperradar.hwconfig import load_profile
from deeperradar.hwconfig.channels import ChannelConfig
from deeperradar.hwconfig.errors import ExportError
from deeperradar.runtime.manifest import Manifest
from deeperradar.training.checkpoint import load_checkpoint

FAST = ["--verify-frames", "2", "--ap-frames", "2", "--quiet"]


@pytest.fixture(scope="module")
def export_dir(ckpt_r: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("exp") / "r"
    assert main([str(ckpt_r), "--out", str(out), *FAST]) == 0
    return out


def test_export_dir_holds_a_verified_graph(export_dir: Path, ckpt_r: Path) -> None:
    assert sorted(p.name for p in export_dir.iterdir()) == [
        "access.jsonl",
        "channels.json",
        "manifest.json",
        "model.onnx",
    ]
    data = (export_dir / "model.onnx").read_bytes()
    manifest = Manifest.from_json((export_dir / "manifest.json").read_text())
    manifest.check_onnx(data)
    p = load_profile("mini")
    manifest.check_profile(p)
    ckpt = load_checkpoint(ckpt_r)
    rx = tuple(ckpt.model.mimo.selected_rx())  # the default: the learned budget
    assert manifest.active_rx == rx and manifest.stack == "R"
    assert manifest.steering.shape == (p.n_angle, p.n_tx * len(rx))
    channels = ChannelConfig.from_json((export_dir / "channels.json").read_text())
    assert channels == manifest.channels == ChannelConfig.for_profile(p, rx)
    model = onnx.load_from_string(data)
    onnx.checker.check_model(model, full_check=True)
    assert model.opset_import[0].version >= 18
    # the copy in metadata_props is the manifest less the file's own hash
    meta = {e.key: e.value for e in model.metadata_props}
    inside = json.loads(meta[METADATA_KEY])
    outside = manifest.to_dict()
    assert "sha256" not in inside["onnx"]
    del outside["onnx"]["sha256"]
    assert inside == outside
    # no design module: no sampling op, no MIMO parameter; the radar input has n_R Rx
    assert not op_types(model) & {"RandomNormal", "RandomUniform", "RandomNormalLike"}
    assert not [i.name for i in model.graph.initializer if "mimo" in i.name]
    (radar,) = model.graph.input
    dims = [d.dim_value for d in radar.type.tensor_type.shape.dim]
    assert radar.name == "radar_adc" and dims == [p.n_chirp, len(rx), p.n_sample, 2]
    assert radar.type.tensor_type.elem_type == onnx.TensorProto.INT16
    m = manifest.exported_metrics
    assert m["agreement"]["max_score_diff"] <= 1e-4
    assert m["agreement"]["max_centre_diff_m"] <= 0.01
    assert m["ap_gap_fp32"] <= 0.1


def _strings(value: object) -> list[str]:
    if isinstance(value, dict):
        return [s for v in value.values() for s in _strings(v)]
    if isinstance(value, list):
        return [s for v in value for s in _strings(v)]
    return [value] if isinstance(value, str) else []


def test_the_manifest_carries_no_path_of_the_exporting_machine(
    export_dir: Path, ckpt_r: Path
) -> None:
    raw = json.loads((export_dir / "manifest.json").read_text())
    assert raw["source"]["checkpoint"] == ckpt_r.name
    absolute = [s for s in _strings(raw) if s.startswith("/") or str(ckpt_r.parent) in s]
    assert not absolute, absolute


def test_an_older_checkpoints_absolute_git_dir_is_cut_to_its_name(ckpt_r: Path) -> None:
    ckpt = load_checkpoint(ckpt_r)
    old = {"provenance": {"commit": "abc", "git_dir": "/work/wt-old/training/experiments"}}
    ckpt.metrics = old
    source = exporter_mod._source(ckpt)
    assert source["metrics"]["provenance"] == {"commit": "abc", "git_dir": "experiments"}
    assert source["checkpoint"] == ckpt_r.name


def test_onnx_runtime_matches_pytorch_on_fresh_frames(export_dir: Path, ckpt_r: Path) -> None:
    """Independently of the exporter's own check: held-out frames it did not verify on."""
    ckpt = load_checkpoint(ckpt_r)
    manifest = Manifest.from_json((export_dir / "manifest.json").read_text())
    rx = manifest.active_rx
    deploy = DeployModel(ckpt.model, rx).eval()
    sess = session((export_dir / "model.onnx").read_bytes())
    frames = held_out_frames(ckpt, "test", 4)[2:]  # the exporter used frames 0 and 1
    ours, ref = [], []
    for f in frames:
        feeds = deploy_feeds(deploy, f.iq, f.image, f.lidar)
        ours.append(sess.run(None, feeds)[0])
        ref.append(source_boxes(ckpt.model, rx, f.iq, f.image, f.lidar))
    agreement = compare_boxes(ours, ref)
    assert agreement.ok(), agreement
    assert agreement.max_score_diff <= 1e-4 and agreement.max_centre_diff_m <= 0.01
    with torch.no_grad():  # and the deploy module in eager torch is the same graph
        kw = {k: torch.from_numpy(v) for k, v in feeds.items()}
        np.testing.assert_allclose(deploy(**kw).numpy(), ours[-1], atol=1e-4)


def _error(capsys: pytest.CaptureFixture[str]) -> str:
    err = capsys.readouterr().err.strip()
    assert "Traceback" not in err and len(err.splitlines()) == 1, err
    return err


@pytest.mark.parametrize(
    ("flags", "message"),
    [
        (["--n-r", "1"], "n_R must be in 2..16, got 1"),
        (["--n-r", "17"], "n_R must be in 2..16, got 17"),
        (["--rx", "3"], "n_R must be in 2..16, got 1"),
        (["--rx", "1,4,4"], r"Rx [4] listed more than once"),
        (["--rx", "0,16"], r"unknown Rx [16]"),
        (["--rx", "0,x"], "comma-separated integers"),
        (["--stack", "R+C"], "trained for stack 'R'"),
    ],
)
def test_bad_choices_fail_cleanly_and_write_nothing(
    ckpt_r: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str], flags: list[str], message: str
) -> None:
    out = tmp_path / "exp"
    assert main([str(ckpt_r), "--out", str(out), *flags, *FAST]) == 2
    err = _error(capsys)
    assert err.startswith("deeperradar-export: error:") and message in err
    assert not out.exists() and list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("content", [b"not a checkpoint\n", b""])
def test_a_file_that_is_not_a_checkpoint(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], content: bytes
) -> None:
    bad = tmp_path / "model.pt"
    bad.write_bytes(content)
    out = tmp_path / "exp"
    assert main([str(bad), "--out", str(out), *FAST]) == 2
    assert "checkpoint" in _error(capsys)
    assert not out.exists()


def test_a_torch_file_of_another_kind(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bad = tmp_path / "weights.pt"
    torch.save({"weight": torch.zeros(3)}, bad)
    assert main([str(bad), "--out", str(tmp_path / "exp"), *FAST]) == 2
    assert "not a deeperradar-checkpoint" in _error(capsys)


def test_existing_output_is_kept_unless_forced(
    ckpt_r: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "exp"
    out.mkdir()
    (out / "keep.txt").write_text("mine")
    assert main([str(ckpt_r), "--out", str(out), *FAST]) == 2
    assert "--force" in _error(capsys)
    assert [p.name for p in out.iterdir()] == ["keep.txt"]
    file_out = tmp_path / "a_file"
    file_out.write_text("x")
    assert main([str(ckpt_r), "--out", str(file_out), *FAST]) == 2
    assert "not a directory" in _error(capsys)


def test_failed_verification_writes_nothing(
    ckpt_r: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Fault injection: a disagreement found after the graph is built aborts the write."""
    out = tmp_path / "exp"
    out.mkdir()
    (out / "old.txt").write_text("previous export")

    def disagree(ours: object, ref: object) -> Agreement:
        return Agreement(2, 32, 0.5, 3.0, 0.0, 0.0, 2, 0, 0)

    monkeypatch.setattr(exporter_mod, "compare_boxes", disagree)
    config = ExportConfig(ckpt_r, out, force=True, verify_frames=1, ap_frames=1)
    with pytest.raises(ExportError, match="disagrees with PyTorch"):
        run_export(config)
    assert [p.name for p in out.iterdir()] == ["old.txt"]  # the old export survives whole
    assert sorted(p.name for p in tmp_path.iterdir()) == ["exp"]  # no temp dir left


def test_force_replaces_and_rx_list_is_honoured(ckpt_r: Path, tmp_path: Path) -> None:
    out = tmp_path / "exp"
    out.mkdir()
    (out / "old.txt").write_text("previous export")
    assert main([str(ckpt_r), "--out", str(out), "--rx", "15,0,7", "--force", *FAST]) == 0
    files = ["access.jsonl", "channels.json", "manifest.json", "model.onnx"]
    assert sorted(p.name for p in out.iterdir()) == files
    manifest = Manifest.from_json((out / "manifest.json").read_text())
    assert manifest.active_rx == (0, 7, 15)
    assert manifest.channels.rx_mask == (1 << 0) | (1 << 7) | (1 << 15)
    assert manifest.inputs[0].shape[1] == 3


def test_n_r_is_the_kept_count_and_n_rx_the_arrays(
    ckpt_r: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """Two names, two meanings: the export keeps n_R = 3 of the profile's n_rx = 16 receivers.
    The old spelling --n-rx still works, with a one-line deprecation note."""
    out = tmp_path / "exp"
    assert main([str(ckpt_r), "--out", str(out), "--n-rx", "3", *FAST]) == 0
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["deeperradar-export: --n-rx is deprecated, use --n-r"]
    raw = json.loads((out / "manifest.json").read_text())
    assert raw["n_r"] == 3 and "n_rx" not in raw and len(raw["active_rx"]) == 3
    manifest = Manifest.from_json((out / "manifest.json").read_text())
    profile = load_profile(manifest.profile_name)
    assert manifest.n_r == 3 and profile.n_rx == 16
    assert manifest.inputs[0].shape[1] == manifest.n_r  # the wire carries the kept Rx only
    assert manifest.steering.full_shape[1] == profile.n_tx * profile.n_rx  # the whole array


def test_console_script_prints_one_line(tmp_path: Path) -> None:
    """The installed entry point, in its own process: a bad input is one line, exit 2."""
    import subprocess

    bad = tmp_path / "x.pt"
    bad.write_text("nope")
    proc = subprocess.run(
        ["deeperradar-export", str(bad), "--out", str(tmp_path / "exp")],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 2
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("deeperradar-export: error:"), proc.stderr
    assert proc.stdout == "" and not (tmp_path / "exp").exists()


def test_signed_export_is_trusted_only_with_its_key(
    export_dir: Path, ckpt_r: Path, tmp_path: Path
) -> None:
    """Issue 15.1: ``--sign-key`` writes signature.json; ``--trust-key`` checks it."""
    from deeperradar.export.cli_keys import main as keys_main
    from deeperradar.runtime.bundle_trust import SIGNATURE_FILE
    from deeperradar.runtime.runner import load_export

    assert keys_main(["signing", str(tmp_path / "k")]) == 0
    assert keys_main(["signing", str(tmp_path / "other")]) == 0
    assert (tmp_path / "k").stat().st_mode & 0o777 == 0o600
    out = tmp_path / "signed"
    assert main([str(ckpt_r), "--out", str(out), "--sign-key", str(tmp_path / "k"), *FAST]) == 0
    assert sorted(p.name for p in out.iterdir()) == [
        "access.jsonl",  # the export's read of the test split, not part of the signed bundle
        "channels.json",
        "manifest.json",
        "model.onnx",
        SIGNATURE_FILE,
    ]
    _, export = load_export(out, trust_key=tmp_path / "k.pub")
    assert export.manifest.active_rx
    with pytest.raises(ExportError, match="not by the trusted key"):
        load_export(out, trust_key=tmp_path / "other.pub")
    with pytest.raises(ExportError, match="is not signed"):
        load_export(export_dir, trust_key=tmp_path / "k.pub")
    # A manifest edited after signing (the Rx list, consistently) is refused.
    manifest = json.loads((out / "manifest.json").read_text())
    manifest["source"]["step"] += 1
    (out / "manifest.json").write_text(json.dumps(manifest))
    with pytest.raises(ExportError, match="manifest.json has sha256 .* changed after signing"):
        load_export(out, trust_key=tmp_path / "k.pub")


def test_signing_key_others_may_read_is_refused_before_the_export(
    ckpt_r: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from deeperradar.export.cli_keys import main as keys_main

    assert keys_main(["signing", str(tmp_path / "k")]) == 0
    (tmp_path / "k").chmod(0o644)
    out = tmp_path / "exp"
    assert main([str(ckpt_r), "--out", str(out), "--sign-key", str(tmp_path / "k"), *FAST]) == 2
    assert "chmod 600" in _error(capsys) and not out.exists()


def test_unwritable_output_is_refused_before_the_export_runs(
    ckpt_r: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    """Issue 15.6: found before the checkpoint is even loaded, not after the whole export."""

    def never(*_a: object, **_k: object) -> None:
        raise AssertionError("the export ran before its output was checked")

    monkeypatch.setattr(exporter_mod, "load_checkpoint", never)
    assert main([str(ckpt_r), "--out", "/proc/deeperradar-export/r", *FAST]) == 2
    err = _error(capsys)
    assert "output /proc/deeperradar-export/r" in err and "cannot write" in err


def test_a_schema_2_export_is_for_runtimes_that_read_n_rx(ckpt_r: Path, tmp_path: Path) -> None:
    """--manifest-schema 2 writes the kept count as "n_rx" (what runtimes before the rename
    read), in manifest.json and in the copy inside the graph alike; the graph is the same."""
    new, old = tmp_path / "new", tmp_path / "old"
    assert main([str(ckpt_r), "--out", str(new), "--n-r", "3", *FAST]) == 0
    args = [str(ckpt_r), "--out", str(old), "--n-r", "3", "--manifest-schema", "2", *FAST]
    assert main(args) == 0
    raw = json.loads((old / "manifest.json").read_text())
    assert raw["schema_version"] == 2 and raw["n_rx"] == 3 and "n_r" not in raw
    manifest = Manifest.from_json((old / "manifest.json").read_text())
    manifest.check_onnx((old / "model.onnx").read_bytes())  # the embedded copy is schema 2 too
    inside = json.loads(
        {p.key: p.value for p in onnx.load(str(old / "model.onnx")).metadata_props}[METADATA_KEY]
    )
    assert inside["schema_version"] == 2 and inside["n_rx"] == 3
    a, b = onnx.load(str(new / "model.onnx")), onnx.load(str(old / "model.onnx"))
    assert [n.op_type for n in a.graph.node] == [n.op_type for n in b.graph.node]
    assert json.loads((new / "manifest.json").read_text())["schema_version"] == 3
    with pytest.raises(SystemExit):
        main([str(ckpt_r), "--out", str(tmp_path / "x"), "--manifest-schema", "1", *FAST])


def test_the_exports_read_of_the_test_split_is_logged(
    export_dir: Path, ckpt_r: Path, tmp_path: Path
) -> None:
    """The AP check reads sealed test frames: the export says so in its access.jsonl, and in
    the access log of the process when it keeps one (an experiment's)."""
    from deeperradar.training import splits

    events = splits.read_access_log(export_dir / "access.jsonl")
    assert [e["event"] for e in events] == ["unseal-test", "read"]
    assert events[1]["split"] == "test" and events[1]["purpose"] == "final"
    assert events[1]["frames"] == 2 and events[1]["run"] == ckpt_r.parent.name
    log = tmp_path / "experiment.jsonl"
    splits.set_access_log(log)
    try:
        assert main([str(ckpt_r), "--out", str(tmp_path / "e"), *FAST]) == 0
    finally:
        splits.set_access_log(None)
    assert [e["event"] for e in splits.read_access_log(log)] == ["unseal-test", "read"]
