"""``emulator_process``: the emulated radar as a real child process, in its own process group."""

from __future__ import annotations

import os
import secrets
import signal

import pytest

from deeperradar.hwconfig.emu.process import emulator_process
from deeperradar.hwconfig.errors import ConfigError


def _args(*extra: str) -> list[str]:
    group = f"239.74.{secrets.randbelow(200) + 20}.{secrets.randbelow(200) + 20}"
    return [
        "--profile", "mini", "--can-interface", "udp_multicast", "--can-channel", group,
        "--no-adc", "--no-auth", "--log-level", "ERROR", *extra,
    ]  # fmt: skip


def test_the_child_listens_in_its_own_process_group_and_stops_on_leaving() -> None:
    with emulator_process(_args()) as emu:
        assert emu.poll() is None  # listening: the ready line came
        assert os.getpgid(emu.pid) == emu.pid  # leads its own group ...
        assert os.getpgid(emu.pid) != os.getpgid(0)  # ... so a terminal Ctrl-C misses it
    assert emu.returncode == 0  # SIGTERM: a clean stop, not a kill


def test_a_child_that_refuses_to_start_is_one_clear_error() -> None:
    with pytest.raises(ConfigError, match="the emulated radar did not start: .*no-such-profile"):
        with emulator_process(_args("--profile", "no-such-profile")):
            pass  # pragma: no cover - never entered


def test_a_child_killed_inside_the_context_is_reaped() -> None:
    with emulator_process(_args()) as emu:
        emu.send_signal(signal.SIGKILL)
        emu.wait(timeout=10)
    assert emu.returncode == -signal.SIGKILL
