"""The emulated radar as a child process: started, waited on until it listens, then stopped.

``emulator_process(args)`` is the one way the demo, the benches and the tests run
``deeperradar-radar-emu``: the child gets its own process group (so a Ctrl-C typed at the
terminal reaches the parent alone, which then stops the radar cleanly), the context is
entered once the child prints its ready line, and leaving it sends SIGTERM (SIGKILL after
``stop_timeout_s``).
"""

from __future__ import annotations

import contextlib
import select
import signal
import subprocess
import sys
from collections.abc import Iterator, Mapping, Sequence

from ..errors import ConfigError

MODULE = "deeperradar.hwconfig.emu.cli_emulator"
READY_LINE = "radar-emu ready"
READY_TIMEOUT_S = 30.0
STOP_TIMEOUT_S = 10.0


def emulator_command(args: Sequence[str], prefix: Sequence[str] = ()) -> list[str]:
    """The command line of the emulator with ``args`` (``prefix``: e.g. ``ip netns exec NS``)."""
    return [*prefix, sys.executable, "-m", MODULE, *args]


def stop(proc: subprocess.Popen[str], timeout_s: float = STOP_TIMEOUT_S) -> None:
    """SIGTERM, then SIGKILL if it has not gone after ``timeout_s``; reaps the child."""
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            proc.kill()
    proc.wait()


@contextlib.contextmanager
def emulator_process(
    args: Sequence[str],
    env: Mapping[str, str] | None = None,
    prefix: Sequence[str] = (),
    ready_timeout_s: float = READY_TIMEOUT_S,
    stop_timeout_s: float = STOP_TIMEOUT_S,
) -> Iterator[subprocess.Popen[str]]:
    """``deeperradar-radar-emu ARGS`` as a child, listening when entered, stopped after.

    A child that exits or stays silent instead of printing its ready line is a
    ``ConfigError`` naming the last line it wrote on stderr.
    """
    proc = subprocess.Popen(
        emulator_command(args, prefix),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=None if env is None else dict(env),
        process_group=0,  # its own group: the terminal's SIGINT goes to the parent only
    )
    try:
        assert proc.stdout is not None and proc.stderr is not None  # both are pipes
        ready, _, _ = select.select([proc.stdout], [], [], ready_timeout_s)
        line = proc.stdout.readline() if ready else ""
        if not line.startswith(READY_LINE):
            proc.kill()
            err = proc.stderr.read().strip().splitlines()
            why = err[-1] if err else f"no ready line in {ready_timeout_s:.0f} s"
            raise ConfigError(f"the emulated radar did not start: {why}")
        yield proc
    finally:
        stop(proc, stop_timeout_s)
