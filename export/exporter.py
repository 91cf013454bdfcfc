"""The export, end to end: checkpoint + chosen Rx and Tx -> verified ONNX graph, manifest,
channels.

``run_export(ExportConfig(...))`` loads the checkpoint weights-only, picks and validates the
receivers and the transmitters (``export.select``), builds the deploy model (design modules
stripped, masks folded into the steering and the DDM decoding), exports it with the dynamo
exporter, checks the graph (``onnx.checker`` full check, no design-module operators, the radar
input has n_R receivers), runs it in ONNX Runtime against the PyTorch source model on held-out
frames simulated with only the kept Tx transmitting, as the deployed radar delivers them (every
box field within tolerance, paired one to one: ``export.verify``; AP within 0.1 points; the
torch reference decodes them with the hard Tx mask and ``transmitted``), optionally quantises
it to INT8
and gates that against the fp32 graph (``export.int8_gate``), and only then writes
``DIR/model.onnx``, ``DIR/manifest.json`` and ``DIR/channels.json`` in one atomic rename;
with ``sign_key`` (or ``signing``) also ``DIR/signature.json`` (Ed25519 over the three
files' hashes and the bundle's version, creation time, expiry and target: ``export.signing``).
The model carries its manifest (less the sha256) in its metadata, which the runtime checks
against manifest.json (``runtime.model_binding``).
"""

from __future__ import annotations

import dataclasses
import logging
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import onnx

from deeperradar.hwconfig.adc import quantize
from deeperradar.hwconfig.channels import ChannelConfig
from deeperradar.hwconfig.errors import ConfigError, ExportError
from deeperradar.hwconfig.profile import Profile
from deeperradar.runtime.bundle_trust import SIGNATURE_FILE
from deeperradar.runtime.manifest import (
    CHANNELS_FILE,
    IMAGE_INPUT,
    LIDAR_INPUT,
    MANIFEST_FILE,
    RADAR_INPUT,
    SCHEMA_VERSION,
    Manifest,
    OnnxFile,
    TensorSpec,
    boxes_output,
    sha256_hex,
    steering_for,
    velocity_for,
)
from deeperradar.training.checkpoint import Checkpoint, load_checkpoint
from deeperradar.training.eval.ap import evaluate
from deeperradar.training.selection import dataset_for
from deeperradar.training.splits import event_line, record_event

from .graph import DeployModel, deploy_feeds, source_boxes
from .graph_passes import optimise
from .int8_gate import Int8Gate, int8_agreement
from .onnx_io import (
    check_deploy_graph,
    check_model,
    check_out_dir,
    export_onnx,
    opset_of,
    to_bytes,
    with_metadata,
    write_dir,
)
from .quantize import quantize_int8
from .select import RxChoice, TxChoice, choose_rx, choose_tx
from .signing import SigningConfig, sign_bundle
from .verify import AP_TOL, ap_columns, ap_gap, ap_summary, compare_boxes, session

log = logging.getLogger(__name__)

ONNX_FILE = "model.onnx"
VERIFY_SPLIT = "test"  # held out from training
ACCESS_FILE = "access.jsonl"  # the export's read of the sealed test split (training.splits)
CALIBRATION_SPLIT = "train"


@dataclass(frozen=True)
class ExportConfig:
    """What to export and how hard to check it (the flags of ``deeperradar-export``)."""

    checkpoint: Path
    out: Path
    n_r: int | None = None  # n_R: keep the top n_R receivers (the profile's n_rx is the array)
    rx: tuple[int, ...] | None = None
    n_tx: int | None = None
    tx: tuple[int, ...] | None = None
    stack: str | None = None
    int8: bool = False
    force: bool = False
    verify_frames: int = 8
    ap_frames: int = 32
    calib_frames: int = 16
    threads: int = 1
    sign_key: Path | None = None  # Ed25519 private key (PEM, mode 600): sign the bundle
    signing: SigningConfig | None = None  # how to sign (passphrase, external signer, version)
    int8_gate: Int8Gate = field(default_factory=Int8Gate)
    # The manifest's schema: the newest (None), or 2 for a runtime from before the kept count
    # was named "n_r" (schema 2 calls it "n_rx"; the graph is the same).
    manifest_schema: int | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "checkpoint", Path(self.checkpoint))
        object.__setattr__(self, "out", Path(self.out))
        for name in ("rx", "tx"):
            if getattr(self, name) is not None:
                object.__setattr__(self, name, tuple(getattr(self, name)))
        if self.sign_key is not None and self.signing is None:
            object.__setattr__(self, "signing", SigningConfig(key=Path(self.sign_key)))
        if self.manifest_schema not in (None, 2, SCHEMA_VERSION):
            raise ConfigError(
                f"manifest schema must be 2 or {SCHEMA_VERSION}, got {self.manifest_schema!r}"
            )
        for name in ("verify_frames", "ap_frames", "calib_frames", "threads"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ConfigError(f"ExportConfig.{name} must be an integer >= 1, got {value!r}")


@dataclass
class Frame:
    """One held-out frame as both sides see it: quantised I/Q of all Rx, image, LiDAR, truth."""

    iq: np.ndarray  # (C, N, 16, 2) int16
    image: np.ndarray  # (H, W, 3) uint8
    lidar: np.ndarray  # (4, A, N) float32
    boxes: np.ndarray  # (M, 7)


@dataclass
class ExportResult:
    out: Path
    manifest: Manifest
    choice: RxChoice
    metrics: dict[str, Any] = field(default_factory=dict)
    tx_choice: TxChoice | None = None  # None only for results made before Tx selection


def _source(ckpt: Checkpoint) -> dict[str, Any]:
    """What the manifest says it came from, with no path of the exporting machine in it: the
    checkpoint by file name, and a ``git_dir`` an older checkpoint recorded by its last part."""
    metrics = dict(ckpt.metrics)
    prov = metrics.get("provenance")
    if isinstance(prov, dict) and isinstance(prov.get("git_dir"), str):
        metrics["provenance"] = {**prov, "git_dir": _no_machine_path(prov["git_dir"])}
    return {"checkpoint": ckpt.path.name, "step": ckpt.step, "metrics": metrics}


def _no_machine_path(path: str) -> str:
    return Path(path).name if Path(path).is_absolute() else path


def _plain(value: Any) -> Any:
    """JSON-safe copy of metrics: NaN and infinities become None, numpy scalars floats."""
    if isinstance(value, dict):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_plain(v) for v in value]
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def held_out_frames(
    ckpt: Checkpoint, split: str, count: int, tx: tuple[int, ...] | None = None
) -> list[Frame]:
    """The first ``count`` frames of ``split`` of the checkpoint's own data configuration.

    ``tx``: the Tx that transmit (None or all: every Tx); a subset gives what the deployed
    radar delivers (same scenes, only those Tx's echoes), which needs the simulator.
    """
    subset = None if tx is None or tx == tuple(range(ckpt.profile.n_tx)) else list(tx)
    ds = dataset_for(ckpt.config, ckpt.profile, split, subset)
    n = min(count, len(ds))
    if n < 1:
        raise ExportError(f"the checkpoint's data configuration has no {split!r} frames")
    frames = []
    for i in range(n):
        s = ds[i]
        frames.append(Frame(quantize(s.adc, ckpt.profile), s.image, s.lidar_grid, s.boxes))
    return frames


def _inputs(deploy: DeployModel) -> tuple[TensorSpec, ...]:
    dtypes = {RADAR_INPUT: "int16", IMAGE_INPUT: "uint8", LIDAR_INPUT: "float32"}
    return tuple(
        TensorSpec(name, shape, dtypes[name]) for name, shape in deploy.input_shapes().items()
    )


def _run(sess: Any, feeds: list[dict[str, np.ndarray]]) -> list[np.ndarray]:
    return [np.asarray(sess.run(None, f)[0]) for f in feeds]


def _ms_per_frame(sess: Any, feeds: list[dict[str, np.ndarray]]) -> float:
    sess.run(None, feeds[0])  # warm-up
    t0 = time.perf_counter()
    for f in feeds:
        sess.run(None, f)
    return 1000.0 * (time.perf_counter() - t0) / len(feeds)


def build_manifest(
    ckpt: Checkpoint,
    deploy: DeployModel,
    channels: ChannelConfig,
    sha256: str,
    opset: int,
    precision: str,
    exported_metrics: dict[str, Any],
    schema: int | None = None,
) -> Manifest:
    """The export's manifest (``schema``: None for the newest, or an older readable one)."""
    p = ckpt.profile
    return Manifest(
        p.name,
        p.hash,
        deploy.stack,
        channels,
        steering_for(p, channels),
        _inputs(deploy),
        (boxes_output(ckpt.model.config.detector.top_k, ckpt.model.config.detector.velocity),),
        OnnxFile(ONNX_FILE, sha256, opset),
        precision=precision,
        source=_plain(_source(ckpt)),
        exported_metrics=_plain(exported_metrics),
        max_velocity_mps=velocity_for(p, channels),  # schema 2: the manifest's Tx block
        schema_version=schema,
    )


def _quantize_and_gate(
    config: ExportConfig,
    ckpt: Checkpoint,
    deploy: DeployModel,
    fp32: onnx.ModelProto,
    feeds: list[dict[str, np.ndarray]],
    fp32_boxes: list[np.ndarray],
    gts: list[np.ndarray],
    fp32_metrics: dict[str, Any],
) -> tuple[onnx.ModelProto, dict[str, Any]]:
    """INT8 of the verified fp32 graph, refused unless it passes the INT8 gate; its metrics.

    The metrics returned describe the INT8 graph; the fp32 graph's own figures, which the
    gate compares against, move under ``fp32_reference``.
    """
    calib = held_out_frames(ckpt, CALIBRATION_SPLIT, config.calib_frames, deploy.tx)
    calib_feeds = [deploy_feeds(deploy, f.iq, f.image, f.lidar) for f in calib]
    final = onnx.load_from_string(quantize_int8(fp32, calib_feeds))
    check_model(final)
    check_deploy_graph(final, deploy)
    q_sess = session(to_bytes(final), config.threads)
    q_boxes = _run(q_sess, feeds)
    ap_q = ap_summary(evaluate(ap_columns(q_boxes), gts))
    gate = int8_agreement(q_boxes, fp32_boxes, ap_q, fp32_metrics["ap_onnx_fp32"], config.int8_gate)
    if not gate.ok():
        raise ExportError(
            f"the INT8 graph is refused on {len(feeds)} held-out frames: "
            + "; ".join(gate.failures())
        )
    nv = fp32_metrics["verify_frames"]
    reference = ("agreement", "ap_onnx_fp32", "ap_gap_fp32", "ms_per_frame_fp32")
    metrics = {k: v for k, v in fp32_metrics.items() if k not in reference}
    metrics.update(
        {
            "agreement": gate.to_dict(),  # INT8 against the verified fp32 graph
            "ap_onnx": ap_q,
            "ap_gap_int8": gate.ap["gap"],
            "ms_per_frame_int8": _ms_per_frame(q_sess, feeds[:nv]),
            "calibration": {"split": CALIBRATION_SPLIT, "frames": len(calib)},
            "fp32_reference": {k: fp32_metrics[k] for k in reference},
        }
    )
    return final, metrics


def run_export(config: ExportConfig, profile: Profile | None = None) -> ExportResult:
    """Export, verify and write one checkpoint (see the module docstring).

    ``profile``: the checkpoint's profile when the caller has loaded it (else loaded here)."""
    check_out_dir(config.out, config.force)  # refuse before any work
    signing = config.signing
    signer = None if signing is None else signing.open()  # a wrong passphrase fails here
    ckpt = load_checkpoint(config.checkpoint, profile)
    model = ckpt.model.eval()
    _check_request(config, ckpt)
    choice = choose_rx(model.mimo, config.n_r, config.rx)
    tx_choice = choose_tx(model.mimo_tx, ckpt.profile, config.n_tx, config.tx)
    # the Tx list was checked once, by choose_tx: the stages below take it as checked
    channels = ChannelConfig.for_profile(ckpt.profile, choice.rx, tx_choice.checked)
    deploy = DeployModel(model, choice.rx, tx_choice.checked).eval()
    log.info("export: stack %s, %d Rx %s (%s)", deploy.stack, choice.n_r, choice.rx, choice.how)
    log.info(
        "export: %d Tx %s (%s), unambiguous velocity +-%.2f m/s",
        tx_choice.n_tx, tx_choice.tx, tx_choice.how, tx_choice.max_velocity_mps,
    )  # fmt: skip

    n_frames = max(config.verify_frames, config.ap_frames)
    log.info("export: simulating %d held-out %s frames", n_frames, VERIFY_SPLIT)
    frames = held_out_frames(ckpt, VERIFY_SPLIT, n_frames, tx_choice.tx)
    feeds = [deploy_feeds(deploy, f.iq, f.image, f.lidar) for f in frames]
    torch_boxes = [
        source_boxes(model, choice.rx, f.iq, f.image, f.lidar, tx_choice.checked) for f in frames
    ]

    log.info("export: tracing the deploy model to ONNX")
    fp32, rewrites = optimise(export_onnx(deploy, feeds[0]))  # exact rewrites for ORT
    log.info("export: graph rewrites %s", rewrites)
    check_model(fp32)
    check_deploy_graph(fp32, deploy)
    log.info("export: ONNX Runtime against PyTorch on %d frames, then the AP of both", len(feeds))
    sess = session(to_bytes(fp32), config.threads)
    onnx_boxes = _run(sess, feeds)
    nv = min(config.verify_frames, len(frames))
    agreement = compare_boxes(onnx_boxes[:nv], torch_boxes[:nv])
    if not agreement.ok():
        raise ExportError(
            f"ONNX Runtime disagrees with PyTorch on {nv} held-out frames: "
            + "; ".join(agreement.failures())
        )
    gts = [f.boxes for f in frames]
    ap_torch, ap_onnx, gap = _ap_check(torch_boxes, onnx_boxes, gts)
    metrics: dict[str, Any] = {
        "verify_split": VERIFY_SPLIT,
        "verify_frames": nv,
        "ap_frames": len(frames),
        "agreement": agreement.to_dict(),
        "ap_torch": ap_torch,
        "ap_onnx_fp32": ap_onnx,
        "ap_gap_fp32": gap,
        "ms_per_frame_fp32": _ms_per_frame(sess, feeds[:nv]),
        "threads": config.threads,
        "rx_choice": {"how": choice.how, "scores": choice.scores},
        "tx_choice": tx_choice.to_dict(),  # n_T, the Tx and their unambiguous velocity
    }
    final, precision = fp32, "fp32"
    metrics["ap_onnx"] = ap_onnx  # the shipped graph's AP, whatever its precision
    if config.int8:
        final, metrics = _quantize_and_gate(
            config, ckpt, deploy, fp32, feeds, onnx_boxes, gts, metrics
        )
        precision = "int8"

    draft = build_manifest(
        ckpt, deploy, channels, "0" * 64, opset_of(final), precision, metrics,
        config.manifest_schema,
    )  # fmt: skip
    manifest, files = _bundle(final, draft, channels, signer, signing)
    files[ACCESS_FILE] = _test_reads(config, len(frames))  # not signed: no runtime reads it
    out = write_dir(config.out, files, config.force)
    return ExportResult(out, manifest, choice, metrics, tx_choice)


def _ap_check(
    torch_boxes: list[np.ndarray], onnx_boxes: list[np.ndarray], gts: list[np.ndarray]
) -> tuple[dict[str, Any], dict[str, Any], float]:
    """The AP of both sides on the held-out frames and their gap; refused above ``AP_TOL``."""
    ap_torch = ap_summary(evaluate(ap_columns(torch_boxes), gts))
    ap_onnx = ap_summary(evaluate(ap_columns(onnx_boxes), gts))
    gap = ap_gap(ap_onnx, ap_torch)
    if gap > AP_TOL:
        raise ExportError(
            f"exported AP3D {ap_onnx['ap3d']} differs from PyTorch's {ap_torch['ap3d']} by "
            f"{gap:.3f} points on {len(gts)} frames (allowed {AP_TOL})"
        )
    return ap_torch, ap_onnx, gap


def _check_request(config: ExportConfig, ckpt: Checkpoint) -> None:
    """Refuse a stack the checkpoint has no model for, and a manifest schema its boxes need
    a newer runtime for, before any work."""
    model = ckpt.model
    if config.stack is not None and config.stack != model.stack:
        raise ConfigError(
            f"checkpoint {config.checkpoint} was trained for stack {model.stack!r}; it has no "
            f"{config.stack!r} model to export"
        )
    if config.manifest_schema is not None and config.manifest_schema < SCHEMA_VERSION:
        if model.config.detector.velocity:  # its boxes have columns no older runtime reads
            raise ConfigError(
                f"a model with the velocity head exports with manifest schema {SCHEMA_VERSION}: "
                f"a runtime that reads schema {config.manifest_schema} knows 8-column boxes only"
            )


def _bundle(
    final: onnx.ModelProto,
    draft: Manifest,
    channels: ChannelConfig,
    signer: Any,
    signing: SigningConfig | None,
) -> tuple[Manifest, dict[str, bytes]]:
    """The bundle's files: the graph with the manifest inside (no sha256 there), the manifest
    with the graph's sha256, the channel configuration, and the signature when signing."""
    data = to_bytes(with_metadata(final, draft))  # the copy inside holds no sha256
    opset = draft.onnx.opset
    manifest = dataclasses.replace(draft, onnx=OnnxFile(ONNX_FILE, sha256_hex(data), opset))
    files = {
        ONNX_FILE: data,
        MANIFEST_FILE: (manifest.to_json() + "\n").encode(),
        CHANNELS_FILE: (channels.to_json(indent=2) + "\n").encode(),
    }
    if signer is not None and signing is not None:
        files[SIGNATURE_FILE] = sign_bundle(
            signer,
            files,
            manifest.profile_name,
            version=signing.version,
            expires_s=signing.expires_s,
            radar=signing.radar,
        )
    return manifest, files


def _test_reads(config: ExportConfig, n_frames: int) -> bytes:
    """The export's read of the sealed test split, as access-log events (``training.splits``):
    written beside the graph, and to this process's access log when it keeps one."""
    run = config.checkpoint.parent.name
    why = "export: ONNX Runtime against PyTorch and the exported model's AP"
    events: list[tuple[str, dict[str, Any]]] = [
        ("unseal-test", {"run": run, "why": why}),
        ("read", {"split": VERIFY_SPLIT, "purpose": "final", "run": run, "frames": n_frames}),
    ]
    for event, fields in events:
        record_event(event, **fields)
    return "".join(event_line(e, **f) + "\n" for e, f in events).encode()
