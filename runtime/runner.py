"""The model behind the radar link: an export directory opened, checked and run per frame.

``load_export(DIR, profile, trust=...)`` reads each file of the bundle once
(``runtime.bundle_io``): with a ``signature.json`` that signature is verified and judged
first (``runtime.bundle_trust``: a trusted key, not retired, not expired, not older than
what already ran, for this target), then those very bytes are compared with the signed
hashes; only then is the manifest parsed and validated (schema, profile name and hash,
channels), the .onnx bytes checked against its sha256 and ``channels.json`` against its
channel configuration. An unsigned bundle runs only under ``TrustPolicy.allow_unsigned``
and comes back with a ``note`` the caller must show. Every refusal is an `ExportError`
raised before anything is pushed to the radar. `ModelRunner` then holds one ONNX Runtime
session made from those same bytes, tuned for a small CPU (a fixed thread count, sequential
execution, no spin waiting), refused unless the model's own metadata says it was built for
exactly this manifest (``runtime.model_binding``) and its inputs and outputs are the
manifest's, and warmed up before the first frame; `ModelRunner.run` binds the reassembled
frame's ADC bytes as the graph's radar input with ``np.frombuffer(...).reshape`` (the wire
layout *is* the input layout: no copy, no transpose) and returns the boxes ``(K, 8)`` =
score, x, y, z, w, l, h, yaw.
"""

from __future__ import annotations

import logging
import time
from collections import Counter, deque
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import onnxruntime as ort

from deeperradar.hwconfig.adc import WIRE_DTYPE
from deeperradar.hwconfig.channels import ChannelConfig
from deeperradar.hwconfig.errors import ConfigError, ExportError, FrameError
from deeperradar.hwconfig.profile import Profile, load_profile

from .bundle_io import JSON_CAP, MODEL_CAP, BundleDir, parse_json
from .bundle_trust import (
    SIGNATURE_FILE,
    TrustPolicy,
    Verdict,
    check_files,
    judge,
    model_file,
    parse_signature,
    verify_signature,
)
from .manifest import (
    BOXES_OUTPUT,
    CHANNELS_FILE,
    IMAGE_INPUT,
    LIDAR_INPUT,
    MANIFEST_FILE,
    RADAR_INPUT,
    Manifest,
    TensorSpec,
)
from .model_binding import check_binding
from .reassembly import AssembledFrame
from .sensor_replay import SensorReplay
from .sinks import Detections
from .trust_store import load_policy, record_version

log = logging.getLogger(__name__)

BoxArray = npt.NDArray[np.float32]
_ORT_TYPES = {"int16": "tensor(int16)", "uint8": "tensor(uint8)", "float32": "tensor(float)"}


@dataclass(frozen=True)
class Export:
    """A checked export directory: its manifest and the bytes of its model."""

    directory: Path
    manifest: Manifest
    onnx_bytes: bytes
    signed_by: str | None = None  # the trusted key id it was accepted under; None: unsigned
    version: int | None = None  # its signed bundle version
    note: str | None = None  # what a run must say first (unsigned, --allow-unsigned)

    @property
    def channels(self) -> ChannelConfig:
        return self.manifest.channels


@dataclass(frozen=True)
class _Bundle:
    """The bytes of an export directory, each file read once, and the trust verdict."""

    directory: Path
    manifest: Manifest
    model: bytes
    channels: bytes
    verdict: Verdict


def _manifest(data: bytes, where: Path) -> Manifest:
    return Manifest.from_dict(parse_json(data, f"manifest {where}"))


def _read_bundle(directory: str | Path, trust: TrustPolicy, now: int) -> _Bundle:
    """Read the bundle once; a signature is verified (and judged) before the manifest is
    parsed, and the bytes checked against it are the ones returned."""
    with BundleDir(directory) as bundle:
        root = bundle.path
        sig = None
        if bundle.exists(SIGNATURE_FILE):
            where = f"{root / SIGNATURE_FILE}"
            sig = parse_signature(bundle.read(SIGNATURE_FILE, JSON_CAP), where)
            verify_signature(sig, where)
        verdict = judge(sig, trust, now, str(root))
        if sig is not None:
            model_name = model_file(sig.meta, str(root))
            contents = {
                name: bundle.read(name, MODEL_CAP if name == model_name else JSON_CAP)
                for name in sorted(sig.meta.files)
            }
            check_files(sig.meta, contents, str(root))
            manifest = _manifest(contents[MANIFEST_FILE], root / MANIFEST_FILE)
            if manifest.onnx.file != model_name:
                raise ExportError(
                    f"export {root}: the manifest names model {manifest.onnx.file!r}, the "
                    f"signature covers {model_name!r}"
                )
            if verdict.meta is not None and verdict.meta.profile != manifest.profile_name:
                raise ExportError(
                    f"export {root} is signed for profile {verdict.meta.profile!r}, its "
                    f"manifest is for {manifest.profile_name!r}: refused"
                )
            model, channels = contents[model_name], contents[CHANNELS_FILE]
        else:
            manifest = _manifest(bundle.read(MANIFEST_FILE, JSON_CAP), root / MANIFEST_FILE)
            model = bundle.read(manifest.onnx.file, MODEL_CAP)
            channels = bundle.read(CHANNELS_FILE, JSON_CAP)
    return _Bundle(root, manifest, model, channels, verdict)


def read_manifest(directory: str | Path) -> Manifest:
    """The validated manifest of an export directory (not checked against a profile, nor
    its signature: for reports on an export already run, never for running one)."""
    with BundleDir(directory) as bundle:
        return _manifest(bundle.read(MANIFEST_FILE, JSON_CAP), bundle.path / MANIFEST_FILE)


def load_export(
    directory: str | Path,
    profile: Profile | str | Path | None = None,
    trust_key: Path | None = None,
    *,
    trust: TrustPolicy | None = None,
    now: int | None = None,
) -> tuple[Profile, Export]:
    """The radar profile (``profile``, else the one the manifest names) and the checked export.

    ``profile``: a name or TOML path to load, or a ``Profile`` the caller has loaded (used as
    it is).

    ``trust``: what this runtime accepts (``runtime.trust_store.load_policy``); None: the
    configured trust store, plus ``trust_key`` (an Ed25519 public key, PEM) if given, and no
    unsigned bundles. ``now``: Unix seconds for the expiry check (default: the clock).
    """
    if trust is None:
        trust = load_policy(trust_keys=() if trust_key is None else (trust_key,))
    bundle = _read_bundle(directory, trust, int(time.time()) if now is None else now)
    if isinstance(profile, Profile):
        loaded = profile
    else:
        loaded = load_profile(bundle.manifest.profile_name if profile is None else profile)
    return loaded, _checked(bundle, loaded, trust)


def open_export(directory: str | Path, profile: Profile, *, trust: TrustPolicy) -> Export:
    """Read and check an export directory made for ``profile`` (ExportError when it is not)."""
    return _checked(_read_bundle(directory, trust, int(time.time())), profile, trust)


def _checked(bundle: _Bundle, profile: Profile, trust: TrustPolicy) -> Export:
    root, manifest = bundle.directory, bundle.manifest
    manifest.check_profile(profile)
    manifest.check_onnx(bundle.model)
    try:
        raw = parse_json(bundle.channels, f"{root / CHANNELS_FILE}")
        if not isinstance(raw, dict):
            raise ConfigError(f"expected a JSON object, got {type(raw).__name__}")
        channels = ChannelConfig.from_dict(raw)
    except ConfigError as err:
        raise ExportError(f"{root / CHANNELS_FILE}: {err}") from err
    if channels != manifest.channels:
        raise ExportError(
            f"{root / CHANNELS_FILE} (rx={list(channels.rx)}, tx_mask=0x{channels.tx_mask:03X}) "
            f"is not the manifest's channel configuration (rx={list(manifest.active_rx)}, "
            f"tx_mask=0x{manifest.channels.tx_mask:03X})"
        )
    verdict = bundle.verdict
    version = None
    if verdict.key_id is not None and verdict.meta is not None:
        version = verdict.meta.version
        if trust.versions_file is not None:
            record_version(trust.versions_file, verdict.key_id, version)
    return Export(root, manifest, bundle.model, verdict.key_id, version, verdict.note)


@dataclass(frozen=True)
class SessionConfig:
    """ONNX Runtime settings for a small vehicle CPU."""

    intra_op_threads: int = 1
    inter_op_threads: int = 1
    warmup_runs: int = 1

    def __post_init__(self) -> None:
        for name in ("intra_op_threads", "inter_op_threads"):
            value = getattr(self, name)
            if not isinstance(value, int) or isinstance(value, bool) or value < 1:
                raise ConfigError(f"{name} must be a positive integer, got {value!r}")
        if not isinstance(self.warmup_runs, int) or self.warmup_runs < 0:
            raise ConfigError(f"warmup_runs must be >= 0, got {self.warmup_runs!r}")

    def session_options(self) -> ort.SessionOptions:
        opts = ort.SessionOptions()
        opts.intra_op_num_threads = self.intra_op_threads
        opts.inter_op_num_threads = self.inter_op_threads
        opts.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
        opts.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
        # Spinning threads burn a core between frames that the receiver and the DSP need.
        opts.add_session_config_entry("session.intra_op.allow_spinning", "0")
        opts.add_session_config_entry("session.inter_op.allow_spinning", "0")
        return opts


def _zeros(spec: TensorSpec) -> npt.NDArray[np.generic]:
    return np.zeros(spec.shape, dtype=np.dtype(spec.dtype))


class ModelRunner:
    """One ONNX Runtime session for an `Export`; ``run`` maps a frame to boxes (K, 8)."""

    def __init__(self, export: Export, session: SessionConfig | None = None) -> None:
        self.manifest = export.manifest
        self.config = session or SessionConfig()
        try:
            self.session = ort.InferenceSession(
                export.onnx_bytes,
                sess_options=self.config.session_options(),
                providers=["CPUExecutionProvider"],
            )
        except Exception as err:  # onnxruntime raises its own untyped Fail/InvalidGraph
            raise ExportError(
                f"ONNX Runtime cannot load {export.manifest.onnx.file}: {err}"
            ) from err
        self._check_signature()
        check_binding(self.manifest, self.session.get_modelmeta().custom_metadata_map)
        radar = self.manifest.input(RADAR_INPUT)
        self._radar_shape = None if radar is None else radar.shape
        self._rx = self.manifest.active_rx
        self._tx = self.manifest.channels.tx
        self.warmup_s = self._warm_up()

    def _check_signature(self) -> None:
        """The graph's inputs and outputs must be exactly those the manifest declares."""
        got_in = {i.name: (tuple(i.shape), i.type) for i in self.session.get_inputs()}
        want_in = {s.name: (s.shape, _ORT_TYPES[s.dtype]) for s in self.manifest.inputs}
        got_out = {o.name: (tuple(o.shape), o.type) for o in self.session.get_outputs()}
        want_out = {s.name: (s.shape, _ORT_TYPES[s.dtype]) for s in self.manifest.outputs}
        if got_in != want_in or got_out != want_out:
            raise ExportError(
                f"the graph's signature differs from the manifest: inputs {got_in} vs "
                f"{want_in}, outputs {got_out} vs {want_out}"
            )

    def _warm_up(self) -> float:
        """Run the graph on zeros so the first real frame does not pay for allocation."""
        feeds = {spec.name: _zeros(spec) for spec in self.manifest.inputs}
        t0 = time.perf_counter()
        for _ in range(self.config.warmup_runs):
            self.session.run([BOXES_OUTPUT], feeds)
        return time.perf_counter() - t0

    def check_channels(self, frame: AssembledFrame) -> None:
        """FrameError unless ``frame`` carries the export's Rx and was sent by its Tx."""
        if frame.rx != self._rx:
            raise FrameError(
                f"frame {frame.frame_counter} carries Rx {list(frame.rx)}, the model was "
                f"exported for Rx {list(self._rx)}"
            )
        if frame.tx != self._tx:
            raise FrameError(
                f"frame {frame.frame_counter} was transmitted by Tx {list(frame.tx)}, the model "
                f"was exported for Tx {list(self._tx)}"
            )

    def radar_feed(self, frame: AssembledFrame) -> npt.NDArray[np.int16]:
        """The frame's ADC bytes as the radar input, zero-copy (FrameError on the wrong Rx/Tx)."""
        self.check_channels(frame)
        assert self._radar_shape is not None  # only called for stacks with R
        try:
            # (n_chirp, n_r, n_sample, 2): the hwconfig.adc wire layout, a view of the record
            return np.frombuffer(frame.adc_bytes, dtype=WIRE_DTYPE).reshape(self._radar_shape)
        except ValueError as err:
            raise FrameError(
                f"frame {frame.frame_counter} has {len(frame.adc_bytes)} ADC bytes, the model "
                f"needs {list(self._radar_shape)} int16"
            ) from err

    def run(
        self,
        frame: AssembledFrame,
        sidecar: Mapping[str, npt.NDArray[np.generic]] | None = None,
    ) -> BoxArray:
        """Boxes (K, 8) for ``frame``; ``sidecar`` holds the camera/LiDAR inputs the stack
        needs, by input name (``image`` uint8 (H, W, 3), ``lidar_grid`` float32 (4, A, N))."""
        feeds: dict[str, npt.NDArray[np.generic]] = {}
        if self._radar_shape is not None:
            feeds[RADAR_INPUT] = self.radar_feed(frame)
        # A camera-only or LiDAR-only stack still checks the Rx and Tx sets: the radar frame
        # is the clock, and a misconfigured radar is a fault worth refusing loudly.
        else:
            self.check_channels(frame)
        for name in (IMAGE_INPUT, LIDAR_INPUT):
            spec = self.manifest.input(name)
            if spec is None:
                continue
            value = None if sidecar is None else sidecar.get(name)
            if value is None:
                raise FrameError(f"frame {frame.frame_counter}: the stack needs {name!r}")
            if value.shape != spec.shape or value.dtype != np.dtype(spec.dtype):
                raise FrameError(
                    f"frame {frame.frame_counter}: {name!r} must be {spec.dtype} "
                    f"{list(spec.shape)}, got {value.dtype} {list(value.shape)}"
                )
            feeds[name] = value
        (boxes,) = self.session.run([BOXES_OUTPUT], feeds)
        return np.asarray(boxes, dtype=np.float32)  # (K, 8)


class ModelProcessor:
    """The pipeline's per-frame processor with a model: frame -> `Detections`.

    A frame the model cannot take (wrong Rx or Tx set, missing or malformed camera/LiDAR) is
    refused with its reason: logged, counted in ``refused`` and answered with None, so
    the run goes on and every delivered frame is either inferred or refused.
    """

    def __init__(self, runner: ModelRunner, sensors: SensorReplay | None = None) -> None:
        needs = [s.name for s in runner.manifest.inputs if s.name in (IMAGE_INPUT, LIDAR_INPUT)]
        if needs and sensors is None:
            raise ConfigError(
                f"stack {runner.manifest.stack!r} needs {needs}: give a replay directory "
                "with its camera/LiDAR sidecar (--sensors DIR)"
            )
        if sensors is not None:
            sensors.require(needs)
        self.runner = runner
        self.sensors = sensors if needs else None
        self.inferred = 0
        self.refused: Counter[str] = Counter()
        self._infer_s: deque[float] = deque(maxlen=100_000)
        # CPU time of the calling thread during the call: all of the inference with one
        # intra-op thread (then wall / CPU shows how much the machine's load cost), a lower
        # bound with more.
        self._cpu_s: deque[float] = deque(maxlen=100_000)

    def __call__(self, frame: AssembledFrame) -> Detections | None:
        try:
            sidecar = None if self.sensors is None else self.sensors.for_frame(frame.frame_counter)
            t0, c0 = time.perf_counter(), time.thread_time()
            boxes = self.runner.run(frame, sidecar)  # (K, 8)
            infer_s = time.perf_counter() - t0
            cpu_s = time.thread_time() - c0
        except FrameError as err:
            m = self.runner.manifest
            reason = (
                "wrong_rx"
                if frame.rx != m.active_rx
                else "wrong_tx"
                if frame.tx != m.channels.tx
                else "bad_input"
            )
            self.refused[reason] += 1
            log.warning("frame %d refused by the model (%s): %s", frame.frame_counter, reason, err)
            return None
        self.inferred += 1
        self._infer_s.append(infer_s)
        self._cpu_s.append(cpu_s)
        return Detections(
            frame.frame_counter, frame.header.timestamp_ns, frame.complete_ns, boxes, infer_s
        )

    def summary(self) -> dict[str, Any]:
        """JSON-ready: frames inferred and refused (by reason), inference time p50/p99."""
        times = np.fromiter(self._infer_s, dtype=np.float64) * 1e3
        p50, p99 = np.percentile(times, [50, 99]) if times.size else (None, None)
        cpu = np.fromiter(self._cpu_s, dtype=np.float64) * 1e3
        cpu50 = float(np.percentile(cpu, 50)) if cpu.size else None
        m = self.runner.manifest
        return {
            "stack": m.stack,
            "n_r": m.n_r,
            "n_tx": len(m.active_tx),
            "precision": m.precision,
            "onnx_sha256": m.onnx.sha256,
            "frames_inferred": self.inferred,
            "frames_refused": dict(self.refused),
            "infer_p50_ms": None if p50 is None else float(p50),
            "infer_p99_ms": None if p99 is None else float(p99),
            "infer_cpu_p50_ms": cpu50,
            "warmup_ms": self.runner.warmup_s * 1e3,
            "ort_threads": self.runner.config.intra_op_threads,
        }
