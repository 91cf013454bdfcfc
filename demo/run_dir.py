"""The demo's run directory: what ``demo.json`` says a run is, and which stages are done.

``run_doc`` / ``read_run`` write and read ``OUT/demo.json`` (the profile's name and hash, the
model's origin, the training configuration); ``check_profile`` refuses a run of another
profile; ``trained`` / ``exported`` / ``replayed`` tell a finished stage (``demo.stages`` picks
it up instead of redoing it); ``signing_key`` is the run's own export key and
``next_stream_dir`` the next ``stream-<k>``.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from deeperradar.hwconfig.emu.adc_sources import INDEX_NAME
from deeperradar.hwconfig.errors import ConfigError
from deeperradar.hwconfig.profile import Profile
from deeperradar.runtime.bundle_trust import SIGNATURE_FILE
from deeperradar.training.config import TrainConfig

DEMO_FORMAT = "deeperradar-demo"
DEMO_VERSION = 1
DEMO_FILE = "demo.json"
TRUTH_FILE = "truth.npz"


def run_doc(config: TrainConfig, profile: Profile, shipped: bool = False) -> dict[str, Any]:
    """What ``demo.json`` holds: the profile (name + hash), the model's origin, the training."""
    return {
        "format": DEMO_FORMAT,
        "version": DEMO_VERSION,
        "profile": profile.name,
        "profile_hash": profile.hash,
        "model": "shipped" if shipped else "trained",
        "train": json.loads(config.to_json()),
    }


def read_run(directory: Path) -> tuple[TrainConfig, dict[str, Any]]:
    """The training configuration and document of an earlier demo run (ConfigError if none)."""
    path = directory / DEMO_FILE
    if not directory.is_dir():
        raise ConfigError(f"--reuse {directory}: no such directory")
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError as err:
        raise ConfigError(
            f"--reuse {directory} is not a deeperradar-demo run (no {DEMO_FILE})"
        ) from err
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
        raise ConfigError(f"--reuse {directory}: cannot read {DEMO_FILE}: {err}") from err
    if not isinstance(doc, dict) or doc.get("format") != DEMO_FORMAT:
        raise ConfigError(f"--reuse {directory}: {DEMO_FILE} is not a {DEMO_FORMAT} document")
    if doc.get("version") != DEMO_VERSION:
        raise ConfigError(
            f"--reuse {directory}: demo run version {doc.get('version')}, expected {DEMO_VERSION}"
        )
    return TrainConfig.from_json(json.dumps(doc.get("train"))), doc


def check_profile(directory: Path, doc: dict[str, Any], profile: Profile) -> None:
    """A run made for another profile (or another version of this one) is refused."""
    name, digest = doc.get("profile"), doc.get("profile_hash")
    if name != profile.name:
        raise ConfigError(
            f"--reuse {directory} is a run of profile {name!r}, not {profile.name!r}; give "
            f"--profile {name} or start a new run with --out"
        )
    if digest != profile.hash:
        raise ConfigError(
            f"--reuse {directory} was made for profile {name} with hash {digest}; this "
            f"profile's hash is {profile.hash} (the profile changed): start a new run"
        )


def trained(out: Path) -> bool:
    """The train stage is done: its checkpoint and metrics are there."""
    return (out / "train" / "metrics.json").exists() and (out / "train" / "checkpoint.pt").exists()


def exported(out: Path) -> bool:
    """The export stage is done: its manifest and signature are there."""
    export = out / "export"
    return (export / "manifest.json").exists() and (export / SIGNATURE_FILE).exists()


def signing_key(out: Path) -> Path:
    """The demo's own Ed25519 signing key (made once, mode 600): the demo's export is signed
    and the runtime trusts exactly this key's .pub, as a vehicle trusts its factory's."""
    from deeperradar.export.signing import write_signing_key

    key = out / "keys" / "demo-signing"
    if not key.exists():
        key.parent.mkdir(mode=0o700, parents=True, exist_ok=True)
        write_signing_key(key)
    return key


def replayed(out: Path) -> bool:
    """The replay stage is done: its index and ground truth are there."""
    return (out / "replay" / INDEX_NAME).exists() and (out / "replay" / TRUTH_FILE).exists()


def next_stream_dir(out: Path) -> Path:
    """A new ``stream-<k>`` directory, k one past the last."""
    k = 1
    while (out / f"stream-{k}").exists():
        k += 1
    path = out / f"stream-{k}"
    path.mkdir()
    return path
