"""Issue 24.6: the SecOC state at rest.

A state directory (or a file in it) that group or others may write is repaired; a deleted
or copied-back (rewound) freshness file is noticed, reported and does not roll the counter
back; the SecOC key given by environment leaves the process's environment once read, the
initial block that /proc/PID/environ shows included.
"""

from __future__ import annotations

import logging
import os
import shutil
import subprocess
import sys
import uuid
from pathlib import Path

import pytest

from deeperradar.hwconfig import secoc
from deeperradar.hwconfig.freshness_store import host_store, secure_state_dir


def test_a_writable_state_directory_and_files_are_repaired(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    state = tmp_path / "state"
    state.mkdir()
    state.chmod(0o777)
    env = {"DEEPERRADAR_STATE_DIR": str(state)}
    key = secoc.SecOcKey.generate()
    first = host_store(key, env)
    first.save(3)
    first.path.chmod(0o666)
    state.chmod(0o777)
    caplog.clear()
    with caplog.at_level(logging.WARNING):
        store = host_store(key, env)
    assert state.stat().st_mode & 0o777 == 0o700
    assert store.path.stat().st_mode & 0o777 == 0o600
    assert sum("repaired" in r.getMessage() for r in caplog.records) == 2
    assert store.load() == 3


def test_a_state_directory_that_is_a_symlink_or_a_file_is_refused(tmp_path: Path) -> None:
    (tmp_path / "file").write_text("")
    with pytest.raises(secoc.ConfigError):
        secure_state_dir({"DEEPERRADAR_STATE_DIR": str(tmp_path / "file")})
    (tmp_path / "real").mkdir(mode=0o700)
    (tmp_path / "link").symlink_to(tmp_path / "real")
    with pytest.raises(secoc.ConfigError, match="not a directory"):
        secure_state_dir({"DEEPERRADAR_STATE_DIR": str(tmp_path / "link")})


@pytest.mark.parametrize("how", ["deleted", "rewound"])
def test_freshness_loss_is_reported_and_never_rolls_back(
    tmp_path: Path, how: str, caplog: pytest.LogCaptureFixture
) -> None:
    path = tmp_path / "host-freshness"
    store = secoc.FreshnessStore(path)
    store.save(8)
    shutil.copyfile(path, tmp_path / "saved")  # the attacker's copy at 8
    for value in range(9, 17):
        store.save(value)
    if how == "deleted":
        path.unlink()
    else:
        shutil.copyfile(tmp_path / "saved", path)
    again = secoc.FreshnessStore(path)
    with caplog.at_level(logging.WARNING):
        assert again.load() == 16  # 9..16 are never handed out again
    assert again.loss is not None and how in again.loss
    assert any(how in r.getMessage() for r in caplog.records)
    counter = secoc.FreshnessCounter(again)
    counter.sync(0)
    assert counter.next() == 17


def test_a_clean_store_reports_no_loss(tmp_path: Path) -> None:
    store = secoc.FreshnessStore(tmp_path / "f")
    assert store.load() == 0 and store.loss is None
    store.save(5)
    again = secoc.FreshnessStore(tmp_path / "f")
    assert again.load() == 5 and again.loss is None


_CHILD = """
import os, sys
from deeperradar.runtime.cli import config_from_args, build_parser
from deeperradar.hwconfig.secoc import scrub_key_env
args = build_parser().parse_args(["--profile", "mini", "--can-channel", sys.argv[1]])
config = config_from_args(args)
scrub_key_env()
key_hex = sys.argv[2]
with open("/proc/self/environ", "rb") as f:
    block = f.read()
print(config.can_key is not None, key_hex.encode() in block, "DEEPERRADAR_CAN_KEY" in os.environ)
"""


def test_the_secoc_key_leaves_the_environment_once_read(tmp_path: Path) -> None:
    key_hex = os.urandom(16).hex()
    env = {**os.environ, secoc.KEY_ENV: key_hex}
    proc = subprocess.run(
        [sys.executable, "-c", _CHILD, uuid.uuid4().hex, key_hex],
        capture_output=True, text=True, env=env, timeout=60,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.split() == ["True", "False", "False"]  # read; not in /proc; not in env


def test_deeperradar_run_scrubs_the_key(monkeypatch: pytest.MonkeyPatch) -> None:
    from deeperradar.runtime.cli import main

    monkeypatch.setenv(secoc.KEY_ENV, os.urandom(16).hex())
    assert main(["--profile", "mini", "--frames", "0"]) == 2  # refused: the key was read first
    assert secoc.KEY_ENV not in os.environ
