"""Issue 24.6: signing keys at rest (encrypted, passphrase from a file or the environment)
and an external signer (the key held by another program: an HSM tool, a signing service).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from deeperradar.export.cli import build_parser as export_parser
from deeperradar.export.cli_keys import main as keys_main
from deeperradar.export.cli_signing import signing_from_args
from deeperradar.export.signing import SigningConfig, load_signing_key, sign_bundle
from deeperradar.hwconfig.errors import ConfigError, ExportError
from deeperradar.runtime.bundle_trust import parse_signature, verify_signature

FILES = {"model.onnx": b"model", "manifest.json": b"{}", "channels.json": b"{}"}


def _export_args(*extra: str) -> object:
    return export_parser().parse_args(["ckpt.pt", "--out", "o", *extra])


def test_an_encrypted_key_needs_its_passphrase(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    pass_file = tmp_path / "pass"
    pass_file.write_text("correct horse\n")
    pass_file.chmod(0o600)
    key = tmp_path / "k"
    assert keys_main(["signing", str(key), "--passphrase-file", str(pass_file)]) == 0
    assert "encrypted" in capsys.readouterr().out
    assert b"ENCRYPTED PRIVATE KEY" in key.read_bytes()
    with pytest.raises(ConfigError, match="is encrypted: give its passphrase"):
        load_signing_key(key)
    with pytest.raises(ConfigError, match="wrong passphrase"):
        load_signing_key(key, b"wrong")
    # the export's flags: the passphrase from the file, or from an environment variable
    signing = signing_from_args(
        _export_args("--sign-key", str(key), "--sign-passphrase-file", str(pass_file))
    )
    assert signing is not None and signing.passphrase == b"correct horse"
    doc = sign_bundle(signing.open(), FILES, "mini")
    verify_signature(parse_signature(doc, "signature.json"), "signature.json")
    monkeypatch.setenv("SIGN_PASS", "correct horse")
    signing = signing_from_args(
        _export_args("--sign-key", str(key), "--sign-passphrase-env", "SIGN_PASS")
    )
    assert signing is not None and signing.passphrase == b"correct horse"
    assert "SIGN_PASS" not in os.environ  # read once, then gone from the environment
    # no passphrase and no terminal: one clear error, before any export work
    with pytest.raises(ConfigError, match="is encrypted"):
        signing_from_args(_export_args("--sign-key", str(key))).open()  # type: ignore[union-attr]


def test_a_passphrase_file_others_may_read_is_refused(tmp_path: Path) -> None:
    pass_file = tmp_path / "pass"
    pass_file.write_text("p\n")
    pass_file.chmod(0o644)
    assert keys_main(["signing", str(tmp_path / "k"), "--passphrase-file", str(pass_file)]) == 2


_SIGNER = """
import sys
from cryptography.hazmat.primitives import serialization
key = serialization.load_pem_private_key(open(sys.argv[1], "rb").read(), password=None)
sys.stdout.write(key.sign(sys.stdin.buffer.read()).hex())
"""


def test_an_external_signer_signs_and_a_wrong_one_is_caught(tmp_path: Path) -> None:
    hsm, other = tmp_path / "hsm", tmp_path / "other"
    assert keys_main(["signing", str(hsm)]) == 0 and keys_main(["signing", str(other)]) == 0
    script = tmp_path / "signer.py"
    script.write_text(_SIGNER)
    command = (sys.executable, str(script), str(hsm))
    signing = SigningConfig(signer_command=command, signer_public=Path(f"{hsm}.pub"))
    doc = sign_bundle(signing.open(), FILES, "mini")
    sig = parse_signature(doc, "signature.json")
    verify_signature(sig, "signature.json")
    assert json.loads(doc)["signed"]["version"] == 1
    assert (tmp_path / "hsm.pub.version").read_text() == "1\n"  # counter beside its key
    # a signer that signs with another key than it claims: refused before anything is written
    liar = SigningConfig(
        signer_command=(sys.executable, str(script), str(other)),
        signer_public=Path(f"{hsm}.pub"),
    )
    with pytest.raises(ExportError, match="does not verify with its public key"):
        sign_bundle(liar.open(), FILES, "mini")
    broken = SigningConfig(signer_command=("false",), signer_public=Path(f"{hsm}.pub"))
    with pytest.raises(ExportError, match="failed"):
        sign_bundle(broken.open(), FILES, "mini")


def test_signing_flags_are_checked(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="need a signed bundle"):
        signing_from_args(_export_args("--bundle-version", "3"))
    with pytest.raises(ConfigError, match="--signer-pub"):
        signing_from_args(_export_args("--signer", "sign-tool"))
    with pytest.raises(ConfigError, match=">= 1"):
        SigningConfig(key=tmp_path / "k", version=0)


def test_the_export_cli_refuses_an_encrypted_key_without_passphrase(tmp_path: Path) -> None:
    pass_file = tmp_path / "pass"
    pass_file.write_text("pw\n")
    pass_file.chmod(0o600)
    assert keys_main(["signing", str(tmp_path / "k"), "--passphrase-file", str(pass_file)]) == 0
    proc = subprocess.run(
        [sys.executable, "-m", "deeperradar.export.cli", str(tmp_path / "missing.pt"),
         "--out", str(tmp_path / "out"), "--sign-key", str(tmp_path / "k")],
        capture_output=True, text=True, timeout=120, stdin=subprocess.DEVNULL,
    )  # fmt: skip
    lines = proc.stderr.strip().splitlines()
    assert proc.returncode == 2 and len(lines) == 1, proc.stderr
    assert "is encrypted: give its passphrase" in lines[0]
