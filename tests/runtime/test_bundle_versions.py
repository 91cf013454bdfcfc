"""Issue 24: signed metadata (version, creation, expiry, target) and keys that rotate.

After a newer signed bundle ran, an older one of the same key is refused (the highest
version accepted per key id is kept in the state directory); an expired one is refused; a
bundle signed for another radar is refused; a trust store holds several keys and one can
be retired for good.
"""

from __future__ import annotations

import json
import os
import shutil
import time
from pathlib import Path

import pytest
from export_fixture import sign_fixture_export, write_fixture_export

from deeperradar.export.cli_keys import main as keys_main
from deeperradar.export.signing import (
    SigningConfig,
    counter_path,
    sign_bundle,
    write_signing_key,
)
from deeperradar.hwconfig import load_profile
from deeperradar.hwconfig.errors import ConfigError, ExportError
from deeperradar.runtime.cli import main as run_main
from deeperradar.runtime.runner import load_export
from deeperradar.runtime.trust_store import VERSIONS_FILE, load_policy, versions_path

MINI = load_profile("mini")
RX = (0, 3, 6, 9)


@pytest.fixture
def state(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """This test's own state directory (the version record lives there)."""
    directory = tmp_path / "state"
    monkeypatch.setenv("DEEPERRADAR_STATE_DIR", str(directory))
    return directory


def _run(export: Path, *extra: str) -> list[str]:
    return [str(export), *extra, "--emulate", "--udp-port", "0", "--frames", "1"]


def test_version_counts_up_beside_the_key_and_an_override_wins(tmp_path: Path) -> None:
    write_signing_key(tmp_path / "k")
    d = tmp_path / "e"
    write_fixture_export(d, MINI, RX)
    assert sign_fixture_export(d, tmp_path / "k")["version"] == 1
    assert sign_fixture_export(d, tmp_path / "k")["version"] == 2
    assert sign_fixture_export(d, tmp_path / "k", version=10)["version"] == 10
    assert sign_fixture_export(d, tmp_path / "k")["version"] == 11
    assert counter_path(tmp_path / "k").read_text() == "11\n"
    signed = sign_fixture_export(d, tmp_path / "k", radar="R-0042")
    assert signed["target"] == {"profile": "mini", "radar": "R-0042"}
    assert isinstance(signed["created"], int) and abs(signed["created"] - time.time()) < 60


def test_an_older_bundle_is_refused_after_a_newer_one_ran(
    tmp_path: Path, state: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    write_signing_key(tmp_path / "k")
    old, new = tmp_path / "v1", tmp_path / "v2"
    write_fixture_export(old, MINI, RX)
    write_fixture_export(new, MINI, RX)
    sign_fixture_export(old, tmp_path / "k")  # version 1
    sign_fixture_export(new, tmp_path / "k")  # version 2
    pub = ["--trust-key", str(tmp_path / "k.pub")]
    assert run_main(_run(old, *pub)) == 0  # v1 runs while nothing newer did
    assert run_main(_run(new, *pub)) == 0
    assert run_main(_run(new, *pub)) == 0  # the same version again is fine
    capsys.readouterr()
    assert run_main(_run(old, *pub)) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "is version 1" in err[0] and "version 2 already ran" in err[0]
    assert "rollback is refused" in err[0]
    record = state / VERSIONS_FILE
    assert json.loads(record.read_text()) == {
        json.loads((new / "signature.json").read_text())["key_id"]: 2
    }
    assert record.stat().st_mode & 0o777 == 0o600


def test_an_expired_bundle_is_refused(tmp_path: Path, state: Path) -> None:
    write_signing_key(tmp_path / "k")
    d = tmp_path / "e"
    write_fixture_export(d, MINI, RX)
    signed = sign_fixture_export(d, tmp_path / "k", expires_s=3600)
    created = signed["created"]
    assert isinstance(created, int) and signed["expires"] == created + 3600
    policy = load_policy(trust_keys=(tmp_path / "k.pub",))
    load_export(d, trust=policy, now=created + 3599)  # still valid
    with pytest.raises(ExportError, match="expired at"):
        load_export(d, trust=policy, now=created + 3600)
    sign_fixture_export(d, tmp_path / "k", expires_s=10, now=time.time() - 100)
    with pytest.raises(ExportError, match="expired at"):
        load_export(d, trust=policy)


def test_a_bundle_for_another_radar_or_profile_is_refused(tmp_path: Path, state: Path) -> None:
    write_signing_key(tmp_path / "k")
    d = tmp_path / "e"
    write_fixture_export(d, MINI, RX)
    sign_fixture_export(d, tmp_path / "k", radar="R-0042")
    with pytest.raises(ExportError, match="signed for radar 'R-0042'"):
        load_export(d, trust=load_policy(trust_keys=(tmp_path / "k.pub",)))
    policy = load_policy(trust_keys=(tmp_path / "k.pub",), radar_id="R-0042")
    assert load_export(d, trust=policy)[1].signed_by is not None
    # a signature whose target names another profile than the manifest it covers
    doc = json.loads((d / "signature.json").read_text())
    doc["signed"]["target"]["profile"] = "radial"
    (d / "signature.json").write_text(json.dumps(doc))
    with pytest.raises(ExportError, match="does not verify"):  # the target is signed
        load_export(d, trust=policy)
    names = ("model.onnx", "manifest.json", "channels.json")
    files = {n: (d / n).read_bytes() for n in names}
    signer = SigningConfig(key=tmp_path / "k").open()
    (d / "signature.json").write_bytes(sign_bundle(signer, files, "radial"))
    with pytest.raises(ExportError, match="signed for profile 'radial', its manifest is for"):
        load_export(d, trust=policy)


def test_two_trusted_keys_and_one_retired(
    tmp_path: Path, state: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    store = tmp_path / "trusted-keys"
    a, b = tmp_path / "a", tmp_path / "b"
    for key in (a, b):
        assert keys_main(["signing", str(key)]) == 0
        assert keys_main(["trust", str(store), f"{key}.pub"]) == 0
    kid_a = capsys.readouterr().out.split("signing key ")[1].split(":")[0]
    ea, eb = tmp_path / "ea", tmp_path / "eb"
    for export, key in ((ea, a), (eb, b)):
        write_fixture_export(export, MINI, RX)
        sign_fixture_export(export, key)
    base = ["--trust-store", str(store)]
    assert run_main(_run(ea, *base)) == 0 and run_main(_run(eb, *base)) == 0
    assert keys_main(["retire", str(store), kid_a]) == 0
    capsys.readouterr()
    assert run_main(_run(ea, *base)) == 2
    assert f"key {kid_a}, which is retired" in capsys.readouterr().err
    assert run_main(_run(eb, *base)) == 0  # the other key still runs
    shutil.copyfile(f"{a}.pub", store / "back-again.pub")  # copying it back does not help
    assert run_main(_run(ea, *base)) == 2
    assert keys_main(["trust", str(store), f"{a}.pub"]) == 2  # nor trusting it again


def test_the_default_trust_store_is_used_and_a_writable_one_refused(
    tmp_path: Path, state: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    store = tmp_path / "store"
    write_signing_key(tmp_path / "k")
    assert keys_main(["trust", str(store), str(tmp_path / "k.pub")]) == 0
    d = tmp_path / "e"
    write_fixture_export(d, MINI, RX)
    sign_fixture_export(d, tmp_path / "k")
    monkeypatch.setenv("DEEPERRADAR_TRUST_STORE", str(store))
    assert run_main(_run(d)) == 0  # no flag: the configured store trusts the key
    os.chmod(store, 0o777)
    with pytest.raises(ConfigError, match="writable by group or others"):
        load_policy()
    os.chmod(store, 0o755)


def test_a_corrupt_version_record_is_refused_not_reset(tmp_path: Path, state: Path) -> None:
    path = versions_path()
    path.write_text("[" * 100_000)
    with pytest.raises(ConfigError, match="refusing to guess"):
        load_policy()
