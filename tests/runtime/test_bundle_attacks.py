"""Issue 24: an export bundle attacked by someone with write access to its directory.

The attacker re-points the export directory (or rewrites its files) right after the
runtime checked the signature; a blind one flips the directory all the time. The runtime
must run the signed model or nothing, never the attacker's unsigned one. Hostile files
(a symlink to /dev/zero, 200,000-deep JSON, a FIFO) are one line and exit 2; a present
signature is verified whatever the configuration; unsigned needs ``--allow-unsigned``.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import time
import uuid
from pathlib import Path
from typing import Any

import pytest
from export_fixture import sign_fixture_export, write_fixture_export

from deeperradar.export.signing import write_signing_key
from deeperradar.hwconfig import load_profile
from deeperradar.hwconfig.errors import ExportError
from deeperradar.runtime import runner as runner_mod
from deeperradar.runtime.cli import main as run_main
from deeperradar.runtime.manifest import sha256_hex
from deeperradar.runtime.runner import load_export
from deeperradar.runtime.trust_store import load_policy

MINI = load_profile("mini")
GOOD_RX, EVIL_RX = (0, 3, 6, 9), (1, 2, 4, 5, 7)


@pytest.fixture
def bundles(tmp_path: Path) -> dict[str, Any]:
    """A signed export ``good``, an unsigned export ``evil`` (other Rx, other model) and a
    symlink ``current`` -> good, the path the runtime is given."""
    write_signing_key(tmp_path / "k")
    good, evil = tmp_path / "good", tmp_path / "evil"
    write_fixture_export(good, MINI, GOOD_RX)
    sign_fixture_export(good, tmp_path / "k")
    write_fixture_export(evil, MINI, EVIL_RX)
    current = tmp_path / "current"
    current.symlink_to(good)
    good_sha = json.loads((good / "manifest.json").read_text())["onnx"]["sha256"]
    evil_sha = json.loads((evil / "manifest.json").read_text())["onnx"]["sha256"]
    assert good_sha != evil_sha
    return {"pub": tmp_path / "k.pub", "good": good, "evil": evil, "current": current,
            "good_sha": good_sha, "evil_sha": evil_sha}  # fmt: skip


def _repoint(link: Path, target: Path) -> None:
    tmp = link.with_name(f".{link.name}.{uuid.uuid4().hex}")
    tmp.symlink_to(target)
    os.replace(tmp, link)  # atomic, as an attacker would do it


def _attack_after_check(monkeypatch: pytest.MonkeyPatch, attack: Any) -> list[int]:
    """Run ``attack`` right after the runtime compared the files with the signature."""
    fired: list[int] = []
    original = runner_mod.check_files

    def checked_then_attacked(*args: Any, **kwargs: Any) -> None:
        original(*args, **kwargs)
        attack()
        fired.append(1)

    monkeypatch.setattr(runner_mod, "check_files", checked_then_attacked)
    return fired


@pytest.mark.parametrize("how", ["repoint_directory", "rewrite_files"])
def test_a_swap_right_after_the_check_never_runs_the_unsigned_model(
    bundles: dict[str, Any],
    tmp_path: Path,
    how: str,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
) -> None:
    """Through ``deeperradar-run``: the check passes on the signed bundle, then the attacker
    puts the unsigned one in its place. Before issue 24 the runtime read manifest.json and
    model.onnx again after the check and ran the attacker's model (5 of 5 runs)."""
    good, evil, current = bundles["good"], bundles["evil"], bundles["current"]

    def attack() -> None:
        if how == "repoint_directory":
            _repoint(current, evil)
        else:  # the files themselves, in the directory the runtime was given
            for name in ("model.onnx", "manifest.json", "channels.json"):
                shutil.copyfile(evil / name, good / name)

    fired = _attack_after_check(monkeypatch, attack)
    stats = tmp_path / "stats.json"
    rc = run_main(
        [str(current), "--trust-key", str(bundles["pub"]), "--emulate", "--udp-port", "0",
         "--frames", "2", "--stats-json", str(stats), "--can-channel", uuid.uuid4().hex]
    )  # fmt: skip
    out, err = capsys.readouterr()
    assert fired == [1]  # the attack did happen, after the check
    if how == "repoint_directory":
        assert current.resolve() == evil.resolve()
    else:
        assert (good / "model.onnx").read_bytes() == (evil / "model.onnx").read_bytes()
    assert rc == 0, err
    summary = json.loads(stats.read_text())
    assert summary["model"]["onnx_sha256"] == bundles["good_sha"]  # the signed model ran
    assert summary["model"]["n_r"] == len(GOOD_RX)
    assert f"rx={list(GOOD_RX)}" in out  # the signed bundle's channels went to the radar


_FLIPPER = """
import os, sys, time
link, stop, targets = sys.argv[1], sys.argv[2], sys.argv[3:]
flips = 0
print("ready", flush=True)
while not os.path.exists(stop):
    for target in targets:
        tmp = f"{link}.{os.getpid()}.tmp"
        os.symlink(target, tmp)
        os.replace(tmp, link)
        flips += 1
        time.sleep(0.0002)  # a moment in each state, so the loads meet both
print(flips)
"""


def test_a_blind_flipper_never_gets_its_model_loaded(
    bundles: dict[str, Any], tmp_path: Path
) -> None:
    """Another process flips the directory between the signed and the unsigned export as
    fast as it can while ``load_export`` runs 150 times under the trust key: each load
    returns the signed model's bytes or refuses (the unsigned export is not signed), never
    the attacker's (before issue 24: 13 of 300 loads)."""
    current, stop = bundles["current"], tmp_path / "stop"
    flipper = subprocess.Popen(
        [sys.executable, "-c", _FLIPPER, str(current), str(stop), str(bundles["evil"]),
         str(bundles["good"])],
        stdout=subprocess.PIPE, text=True,
    )  # fmt: skip
    policy = load_policy(trust_keys=(bundles["pub"],))
    outcomes = {"good": 0, "refused": 0, "evil": 0}
    assert flipper.stdout is not None and flipper.stdout.readline() == "ready\n"
    deadline = time.monotonic() + 60.0
    try:
        # 300 loads at least, and on until the flipper was met in both states (a loaded
        # machine may schedule it rarely)
        while sum(outcomes.values()) < 300 or not (outcomes["good"] and outcomes["refused"]):
            assert time.monotonic() < deadline, outcomes
            try:
                _, export = load_export(current, trust=policy)
            except ExportError:
                outcomes["refused"] += 1
                continue
            sha = export.manifest.onnx.sha256
            outcomes["good" if sha == bundles["good_sha"] else "evil"] += 1
            assert sha256_hex(export.onnx_bytes) == bundles["good_sha"]
    finally:
        stop.touch()
        flips = int(flipper.communicate(timeout=30)[0])
    assert flips > 0 and outcomes["evil"] == 0, (flips, outcomes)


def _one_line_exit_2(args: list[str], capsys: pytest.CaptureFixture[str]) -> str:
    rc = run_main(args)
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert rc == 2 and len(lines) == 1 and "Traceback" not in err, err
    return lines[0]


def test_a_zeroed_signature_is_refused_without_any_trust_key(
    bundles: dict[str, Any], capsys: pytest.CaptureFixture[str]
) -> None:
    """Before issue 24, 128 zeros ran with rc 0 and nothing said when no key was given."""
    good = bundles["good"]
    doc = json.loads((good / "signature.json").read_text())
    doc["signature"] = "0" * 128
    (good / "signature.json").write_text(json.dumps(doc))
    base = [str(good), "--emulate", "--udp-port", "0", "--frames", "1"]
    for extra in ([], ["--allow-unsigned"]):
        line = _one_line_exit_2([*base, *extra], capsys)
        assert "does not verify" in line


def test_unsigned_needs_allow_unsigned_and_says_so(
    bundles: dict[str, Any], capsys: pytest.CaptureFixture[str]
) -> None:
    evil = bundles["evil"]
    base = [str(evil), "--emulate", "--udp-port", "0", "--frames", "1"]
    line = _one_line_exit_2(base, capsys)
    assert "is not signed" in line and "--allow-unsigned" in line
    assert run_main([*base, "--allow-unsigned"]) == 0
    out, err = capsys.readouterr()
    assert "UNSIGNED" in err and "--allow-unsigned" in err and "configured mini" in out
    # signed by a key nobody trusts: refused, or run as unsigned with the same warning
    line = _one_line_exit_2([str(bundles["good"]), *base[1:]], capsys)
    assert "not by the trusted key" in line
    assert run_main([str(bundles["good"]), *base[1:], "--allow-unsigned"]) == 0
    assert "does not trust: running it as UNSIGNED" in capsys.readouterr().err


def _deep(n: int) -> bytes:
    return b"[" * n + b"]" * n


@pytest.mark.parametrize(
    "hostile",
    ["model_to_dev_zero", "deep_manifest", "deep_signature", "huge_manifest", "channels_a_list"],
)
def test_hostile_files_are_one_line_and_exit_2(
    bundles: dict[str, Any], hostile: str, capsys: pytest.CaptureFixture[str]
) -> None:
    good, evil = bundles["good"], bundles["evil"]
    target, extra = evil, ["--allow-unsigned"]
    if hostile == "model_to_dev_zero":
        (evil / "model.onnx").unlink()
        (evil / "model.onnx").symlink_to("/dev/zero")
        expect = "symbolic link"
    elif hostile == "deep_manifest":
        (evil / "manifest.json").write_bytes(_deep(200_000))
        expect = "nests 200000 deep"
    elif hostile == "deep_signature":
        (good / "signature.json").write_bytes(_deep(200_000))
        target, extra, expect = good, ["--trust-key", str(bundles["pub"])], "nests 200000 deep"
    elif hostile == "huge_manifest":
        with (evil / "manifest.json").open("wb") as f:
            f.truncate(64 << 20)  # sparse: 64 MiB of zeros
        expect = "over the"
    else:
        (evil / "channels.json").write_text("[1, 2]")
        expect = "expected a JSON object, got list"
    line = _one_line_exit_2(
        [str(target), *extra, "--emulate", "--udp-port", "0", "--frames", "1"], capsys
    )
    assert expect in line, line


def test_a_fifo_manifest_does_not_hang_the_start(bundles: dict[str, Any]) -> None:
    """Before issue 24 a FIFO as manifest.json hung start-up and ignored SIGTERM."""
    evil = bundles["evil"]
    (evil / "manifest.json").unlink()
    os.mkfifo(evil / "manifest.json")
    proc = subprocess.run(
        [sys.executable, "-m", "deeperradar.runtime.cli", str(evil), "--allow-unsigned",
         "--emulate", "--udp-port", "0", "--frames", "1"],
        capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    lines = proc.stderr.strip().splitlines()
    assert proc.returncode == 2 and len(lines) == 1, proc.stderr
    assert "not a regular file (a FIFO)" in lines[0]
