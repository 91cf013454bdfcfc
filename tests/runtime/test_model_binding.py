"""Issue 15.1: the model says what it was built for, and the runtime holds it to that.

Each tampering below keeps manifest.json, channels.json and the .onnx sha256 consistent
with each other, so the older checks pass; the model's own metadata does not move with
them, and the run is refused before anything reaches the bus. A signed bundle is refused
with another key, without a signature, or with a file changed after signing.
"""

from __future__ import annotations

import json
import shutil
from collections.abc import Callable
from pathlib import Path
from typing import Any

import can
import pytest
from emulated_radar import emulated_radar
from export_fixture import fixture_graph, fixture_inputs, write_fixture_export

from deeperradar.export.signing import sign_bundle, write_signing_key
from deeperradar.hwconfig import load_profile
from deeperradar.hwconfig.channels import ChannelConfig
from deeperradar.hwconfig.errors import ExportError
from deeperradar.runtime.bundle_trust import SIGNATURE_FILE, TrustPolicy
from deeperradar.runtime.config import RuntimeConfig
from deeperradar.runtime.manifest import CHANNELS_FILE, MANIFEST_FILE, sha256_hex
from deeperradar.runtime.runner import ModelRunner, load_export
from deeperradar.runtime.session import run

MINI = load_profile("mini")
UNSIGNED = TrustPolicy(allow_unsigned=True)  # fixture exports are not signed
RX = (0, 3, 7)


def _manifest(d: Path) -> dict[str, Any]:
    doc: dict[str, Any] = json.loads((d / MANIFEST_FILE).read_text())
    return doc


def _save(d: Path, doc: dict[str, Any]) -> None:
    doc["onnx"]["sha256"] = sha256_hex((d / "model.onnx").read_bytes())  # "fixed up"
    (d / MANIFEST_FILE).write_text(json.dumps(doc))


def rewrite_rx(d: Path) -> None:
    """Another Rx set of the same n_R, consistently in manifest.json and channels.json."""
    channels = ChannelConfig.for_profile(MINI, (1, 4, 8))
    doc = _manifest(d)
    doc["channels"], doc["active_rx"] = channels.to_dict(), list(channels.rx)
    _save(d, doc)
    (d / CHANNELS_FILE).write_text(channels.to_json())


def other_model(d: Path) -> None:
    """Another export's model.onnx (same n_R, other Rx) dropped in, its sha256 fixed up."""
    other = d.parent / "other"
    write_fixture_export(other, MINI, (2, 5, 9))
    shutil.copy(other / "model.onnx", d / "model.onnx")
    _save(d, _manifest(d))


def field(edit: Callable[[dict[str, Any]], None]) -> Callable[[Path], None]:
    def apply(d: Path) -> None:
        doc = _manifest(d)
        edit(doc)
        _save(d, doc)

    return apply


def no_metadata(d: Path) -> None:
    """A bare graph with the export's signature but no record of what it was built for."""
    (d / "model.onnx").write_bytes(fixture_graph(fixture_inputs(MINI, "R", len(RX))))
    _save(d, _manifest(d))


TAMPERINGS = {
    "rx-rewritten": (rewrite_rx, "active_rx is"),
    "other-model": (other_model, "active_rx is"),
    "precision": (field(lambda m: m.update(precision="int8")), "precision is"),
    "opset": (field(lambda m: m["onnx"].update(opset=19)), "onnx is"),
    # Sparsity follows from the steering shapes: the manifest itself refuses a wrong one.
    "sparsity": (field(lambda m: m["steering"].update(sparsity=0.5)), "does not match its shapes"),
    "steering": (field(lambda m: m["steering"].update(shape=[64, 48])), "steering shape"),
    "source": (field(lambda m: m["source"].update(step=99)), "source is"),
    "no-metadata": (no_metadata, "does not say what it was built for"),
}


@pytest.mark.parametrize("name", list(TAMPERINGS))
def test_tampered_bundle_is_refused_by_the_model_itself(tmp_path: Path, name: str) -> None:
    tamper, message = TAMPERINGS[name]
    d = tmp_path / "export"
    write_fixture_export(d, MINI, RX)
    tamper(d)
    with pytest.raises(ExportError, match=message):
        _, export = load_export(d, trust=UNSIGNED)  # manifest, sha256 and channels.json agree
        ModelRunner(export)


def test_untampered_fixture_export_runs(tmp_path: Path) -> None:
    write_fixture_export(tmp_path / "export", MINI, RX)
    _, export = load_export(tmp_path / "export", trust=UNSIGNED)
    assert ModelRunner(export).manifest.active_rx == RX


def test_a_refused_model_puts_nothing_on_the_bus(tmp_path: Path) -> None:
    d = tmp_path / "export"
    write_fixture_export(d, MINI, RX)
    rewrite_rx(d)
    with emulated_radar(stream=False, spies=1) as radar:
        report = run(
            RuntimeConfig(
                export=d, allow_unsigned=True, can_channel=radar.channel, udp_port=0, frames=1
            )
        )
        assert isinstance(report.error, ExportError) and "active_rx" in str(report.error)
        heard: list[can.Message] = []
        while (msg := radar.spies[0].recv(0.05)) is not None:
            heard.append(msg)
        host_ids = {0x100, 0x101, 0x102, 0x103}
        assert not [m for m in heard if m.arbitration_id in host_ids]
        assert radar.emu.rx_mask == 0xFFFF


def _sign(d: Path, key: Path) -> None:
    from deeperradar.export.signing import SigningConfig

    files = {n: (d / n).read_bytes() for n in ("model.onnx", MANIFEST_FILE, CHANNELS_FILE)}
    (d / SIGNATURE_FILE).write_bytes(sign_bundle(SigningConfig(key=key).open(), files, "mini"))


def test_trust_key_refusals_are_one_line_before_any_frame(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from deeperradar.runtime.cli import main

    write_signing_key(tmp_path / "k")
    write_signing_key(tmp_path / "other")
    d = tmp_path / "export"
    write_fixture_export(d, MINI, RX)
    base = ["--emulate", "--udp-port", "0", "--frames", "1", "--trust-key", str(tmp_path / "k.pub")]

    assert main([str(d), *base]) == 2  # unsigned
    _out, err = capsys.readouterr()
    assert "is not signed" in err and len(err.strip().splitlines()) == 1

    _sign(d, tmp_path / "other")
    assert main([str(d), *base]) == 2
    out, err = capsys.readouterr()
    assert "not by the trusted key" in err and "configured" not in out

    _sign(d, tmp_path / "k")
    doc = json.loads((d / SIGNATURE_FILE).read_text())
    doc["signature"] = ("0" if doc["signature"][0] != "0" else "1") + doc["signature"][1:]
    (d / SIGNATURE_FILE).write_text(json.dumps(doc))
    assert main([str(d), *base]) == 2
    assert "does not verify" in capsys.readouterr().err

    _sign(d, tmp_path / "k")
    assert main([str(d), *base]) == 0  # signed by the trusted key: runs
    assert "configured mini" in capsys.readouterr().out
