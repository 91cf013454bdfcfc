"""Cross-process: the emulator CLI and the runtime (RadarLink, deeperradar-run), udp_multicast.

Both run inside a throw-away network namespace whose only interface is loopback, with a
multicast route on lo, so no multicast frame can leave through a real interface.
"""

from __future__ import annotations

import contextlib
import importlib.util
import json
import os
import shutil
import subprocess
import sys
import textwrap
from collections.abc import Iterator
from pathlib import Path

import can_logs
import numpy as np
import pytest

from deeperradar.hwconfig import can_codec as cc
from deeperradar.hwconfig import load_profile
from deeperradar.hwconfig.emu.process import emulator_process
from deeperradar.runtime.can_bus import read_log

GROUP = "239.74.163.2"  # IPv4 administratively scoped group: routed to lo below
# The radar's SecOC key, provisioned to both processes through the environment.
KEY_ENV = {**os.environ, "DEEPERRADAR_CAN_KEY": "4c1d8e0f9a2b3c4d5e6f708192a3b4c5"}
pytestmark = pytest.mark.netns


def _skip_reason() -> str | None:
    if os.name != "posix" or os.geteuid() != 0:
        return "needs root to create a network namespace"
    if shutil.which("ip") is None:
        return "iproute2 `ip` is not installed"
    if importlib.util.find_spec("msgpack") is None:
        return "python-can's udp_multicast interface needs msgpack (pip install msgpack)"
    return None


def _ip(*args: str) -> None:
    subprocess.run(["ip", *args], check=True, capture_output=True, timeout=10)


@pytest.fixture
def netns() -> Iterator[str]:
    reason = _skip_reason()
    if reason:
        pytest.skip(reason)
    name = f"drtest-{os.getpid()}"
    try:
        _ip("netns", "add", name)
    except (subprocess.CalledProcessError, subprocess.TimeoutExpired) as err:
        pytest.skip(f"`ip netns add` is unavailable here: {err}")
    try:
        _ip("-n", name, "link", "set", "lo", "up")
        _ip("-n", name, "route", "add", "224.0.0.0/4", "dev", "lo")
        yield name
    finally:
        subprocess.run(["ip", "netns", "del", name], capture_output=True, timeout=10)


@contextlib.contextmanager
def emulator_in(netns: str, port: int, *extra: str) -> Iterator[subprocess.Popen[str]]:
    """`deeperradar-radar-emu` inside ``netns``, ready when entered, stopped by SIGTERM after."""
    args = [
        "--profile", "mini", "--can-interface", "udp_multicast", "--can-channel", GROUP,
        "--udp-dest", f"127.0.0.1:{port}", "--source", "sim", "--log-level", "WARNING", *extra,
    ]  # fmt: skip
    with emulator_process(args, env=KEY_ENV, prefix=["ip", "netns", "exec", netns]) as emu:
        yield emu


RUNNER = textwrap.dedent(
    """
    import json, os, signal, socket, sys, time
    from deeperradar.hwconfig import load_profile
    from deeperradar.hwconfig.channels import ChannelConfig
    from deeperradar.hwconfig.secoc import load_key
    from deeperradar.runtime.can_bus import TrafficLog, open_bus
    from deeperradar.runtime.radar_link import RadarLink

    group, log_path, emu_pid, port = sys.argv[1], sys.argv[2], int(sys.argv[3]), int(sys.argv[4])
    profile = load_profile("mini")
    config = ChannelConfig.for_profile(profile, [1, 4, 9, 14])
    udp = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    udp.bind(("127.0.0.1", port))
    udp.settimeout(3.0)
    bus = open_bus("udp_multicast", group)
    out = {}
    with TrafficLog(log_path, own_echo=True) as traffic:
        link = RadarLink(bus, profile, config, ack_timeout_s=0.2, retries=3,
                         heartbeat_timeout_s=0.3, traffic_log=traffic, key=load_key())
        out["configure_s"] = link.configure()
        link.start()
        data, _ = udp.recvfrom(65536)
        out["first_datagram_bytes"] = len(data)
        os.kill(emu_pid, signal.SIGUSR1)  # the radar reboots to its defaults
        deadline = time.monotonic() + 5.0
        event = None
        while event is None and time.monotonic() < deadline:
            event = link.check()
            time.sleep(0.01)
        out["event"] = None if event is None else event.kind.name
        out["status_rx_mask"] = link.status.rx_mask
        out["config_rx_mask"] = config.rx_mask
        link.stop()
    bus.shutdown()
    print(json.dumps(out), flush=True)
    """
)


def test_emulator_process_configured_over_udp_multicast(netns: str, tmp_path: Path) -> None:
    port = 47_000 + os.getpid() % 1000
    log_path = tmp_path / "link.asc"
    with emulator_in(netns, port, "--heartbeat-ms", "20") as emu:
        runner = subprocess.run(
            ["ip", "netns", "exec", netns, sys.executable, "-c", RUNNER,
             GROUP, str(log_path), str(emu.pid), str(port)],
            capture_output=True, text=True, timeout=60, env=KEY_ENV,
        )  # fmt: skip
        assert runner.returncode == 0, runner.stderr[-3000:]
        result = json.loads(runner.stdout.strip().splitlines()[-1])
    # `ip netns exec` execs the program, so the pid we signalled is the emulator itself.
    assert emu.returncode == 0, emu.stderr.read() if emu.stderr else ""
    assert result["first_datagram_bytes"] > 0
    assert result["event"] in ("CONFIG_LOST", "HEARTBEAT_LOST")
    assert result["status_rx_mask"] == result["config_rx_mask"] == 0b0100_0010_0001_0010

    # The CAN log reads back with python-can and shows exactly the configured Rx mask,
    # pushed twice: once at start, once after the reboot.
    frames = read_log(log_path)
    pushed = can_logs.pushed(log_path, "RX_EN_MASK")
    assert pushed == [result["config_rx_mask"]] * 2
    statuses = [m for m in frames if m.arbitration_id == cc.frame_id("RADAR_STATUS") and m.is_rx]
    assert statuses, "no RADAR_STATUS from the emulator process in the log"


def test_runtime_cli_and_emulator_in_separate_processes(netns: str, tmp_path: Path) -> None:
    """What an integration engineer runs: `deeperradar-radar-emu` and `deeperradar-run`.

    Two processes, CAN over udp_multicast, ADC over UDP on loopback: the runtime configures
    the radar, only the enabled Rx arrive, RA maps come out, and the CAN log shows the mask.
    """
    port = 48_000 + os.getpid() % 1000
    rx = [0, 3, 4, 7, 8, 12, 15]
    out, log_path, stats_path = tmp_path / "bringup", tmp_path / "can.asc", tmp_path / "stats.json"
    run_cmd = [
        "ip", "netns", "exec", netns, sys.executable, "-m", "deeperradar.runtime.cli",
        "--profile", "mini", "--rx", ",".join(map(str, rx)),
        "--can-interface", "udp_multicast", "--can-channel", GROUP,
        "--udp-port", str(port), "--frames", "8", "--bringup-out", str(out),
        "--can-log", str(log_path), "--stats-json", str(stats_path),
    ]  # fmt: skip
    with emulator_in(netns, port) as emu:
        run = subprocess.run(run_cmd, capture_output=True, text=True, timeout=90, env=KEY_ENV)
    assert run.returncode == 0, run.stderr[-3000:]
    assert emu.returncode == 0, emu.stderr.read() if emu.stderr else ""
    assert f"configured mini: rx={rx}" in run.stdout
    stats = json.loads(stats_path.read_text())
    assert stats["frames_delivered"] >= 8 and stats["drops"]["wrong_rx"] == 0

    maps = sorted(out.glob("ra_*.npz"))
    assert len(maps) >= 8
    mini = load_profile("mini")
    for path in maps:
        with np.load(path) as z:
            assert list(z["rx"]) == rx
            assert z["ra"].shape == (mini.n_angle, mini.n_range) and z["ra"].max() > 0
    assert (out / "latest.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"

    frames = read_log(log_path)
    pushed = can_logs.pushed(log_path, "RX_EN_MASK")
    assert pushed and set(pushed) == {sum(1 << r for r in rx)}
    # udp_multicast hands the host its own frames back: each is logged once, as sent.
    host_frames = [m for m in frames if m.arbitration_id == cc.frame_id("RADAR_CFG_CHANNELS")]
    assert len(host_frames) == len(pushed)


def test_runtime_runs_an_export_against_the_emulator_process(netns: str, tmp_path: Path) -> None:
    """`deeperradar-run DIR` and `deeperradar-radar-emu` in separate processes: the export's
    channels.json pushed (the CAN log shows its RX_EN_MASK), boxes per frame as JSON lines
    and as CAN object messages on the multicast bus (fixture graph)."""
    from export_fixture import write_fixture_export

    write_fixture_export(tmp_path / "export", load_profile("mini"), (2, 5, 8, 13))
    _run_export_in_netns(netns, tmp_path, tmp_path / "export", 49_000)


@pytest.mark.slow
def test_runtime_runs_a_real_export_against_the_emulator_process(
    netns: str, tmp_path: Path
) -> None:
    """The same with a real export (tiny checkpoint through the deeperradar-export CLI)."""
    from export_fixture import make_real_export

    export = make_real_export(tmp_path / "real", "mini", "R", n_r=5)
    _run_export_in_netns(netns, tmp_path, export, 50_000)


def _run_export_in_netns(netns: str, tmp_path: Path, export: Path, base_port: int) -> None:
    from deeperradar.runtime.manifest import Manifest

    manifest = Manifest.from_json((export / "manifest.json").read_text())
    port = base_port + os.getpid() % 1000
    boxes, log_path = tmp_path / "boxes.jsonl", tmp_path / "can.asc"
    stats_path = tmp_path / "stats.json"
    run_cmd = [
        "ip", "netns", "exec", netns, sys.executable, "-m", "deeperradar.runtime.cli",
        str(export), "--allow-unsigned", "--can-interface", "udp_multicast", "--can-channel", GROUP,
        "--udp-port", str(port), "--frames", "8", "--boxes-out", str(boxes), "--can-objects",
        "--can-log", str(log_path), "--stats-json", str(stats_path),
    ]  # fmt: skip
    with emulator_in(netns, port) as emu:
        run = subprocess.run(run_cmd, capture_output=True, text=True, timeout=90, env=KEY_ENV)
    assert run.returncode == 0, run.stderr[-3000:]
    assert emu.returncode == 0, emu.stderr.read() if emu.stderr else ""
    stats = json.loads(stats_path.read_text())
    assert stats["model"]["frames_inferred"] == stats["frames_delivered"] >= 8
    lines = [json.loads(line) for line in boxes.read_text().splitlines()]
    assert len(lines) == stats["frames_delivered"]
    assert all(len(line["boxes"]) == manifest.top_k for line in lines)

    frames = read_log(log_path)
    pushed = can_logs.pushed(log_path, "RX_EN_MASK")
    assert pushed == [manifest.channels.rx_mask]
    headers = [
        cc.decode(m.arbitration_id, bytes(m.data)).int("FRAME_ID")
        for m in frames
        if m.arbitration_id == cc.frame_id("RADAR_OBJECT_HEADER") and not m.is_rx
    ]
    assert headers == [line["frame"] for line in lines]
    # The multicast hands the runtime its object frames back too: logged once, as sent.
    assert not [m for m in frames if m.arbitration_id == cc.frame_id("RADAR_OBJECT") and m.is_rx]


# ------------------------------------------------------------------ a Tx subset
TX = (3, 7, 11)  # Tx0 off; slots 7, 11, 15 (a pattern that does not repeat)
TX_MASK = sum(1 << t for t in TX)


def _tx_masks_in(log_path: Path) -> tuple[list[int], set[int]]:
    """TX_EN_MASK the host pushed, and TX_ACTIVE_MASK of the RUNNING radar's statuses."""
    running = can_logs.reported_while_running(log_path, "TX_ACTIVE_MASK")
    return can_logs.pushed(log_path, "TX_EN_MASK"), set(running)


def _run_tx_export(
    netns: str, tmp_path: Path, export: Path, port: int, stop: list[str], *emu_args: str
) -> tuple[subprocess.CompletedProcess[str], dict[str, object]]:
    stats_path, log_path = tmp_path / "stats.json", tmp_path / "can.asc"
    run_cmd = [
        "ip", "netns", "exec", netns, sys.executable, "-m", "deeperradar.runtime.cli",
        str(export), "--allow-unsigned", "--can-interface", "udp_multicast", "--can-channel", GROUP,
        "--udp-port", str(port), *stop,
        "--boxes-out", str(tmp_path / "boxes.jsonl"), "--can-log", str(log_path),
        "--stats-json", str(stats_path),
    ]  # fmt: skip
    with emulator_in(netns, port, *emu_args) as emu:
        run = subprocess.run(run_cmd, capture_output=True, text=True, timeout=90, env=KEY_ENV)
    assert emu.returncode == 0, emu.stderr.read() if emu.stderr else ""
    stats: dict[str, object] = json.loads(stats_path.read_text())
    return run, stats


def test_tx_subset_export_runs_against_the_emulator_process(netns: str, tmp_path: Path) -> None:
    """An (n_T, n_R) bundle: the CAN log shows TX_EN_MASK pushed and echoed in
    RADAR_STATUS.TX_ACTIVE_MASK, and every delivered frame was sent by exactly those Tx.

    The bundle is the ``export_fixture`` graph with channels for 3 Tx x 4 Rx (schema 2
    manifest), so no training is needed; the slow test below does it with a trained model."""
    from export_fixture import write_fixture_export

    rx = (2, 5, 8, 13)
    write_fixture_export(tmp_path / "export", load_profile("mini"), rx, tx=TX)
    port = 51_000 + os.getpid() % 1000
    run, stats = _run_tx_export(netns, tmp_path, tmp_path / "export", port, ["--frames", "8"])
    assert run.returncode == 0, run.stderr[-3000:]
    assert f"tx_mask=0x{TX_MASK:03X}" in run.stdout
    drops = stats["drops"]
    model = stats["model"]
    assert isinstance(drops, dict) and isinstance(model, dict)
    assert drops["wrong_tx"] == 0 and model["frames_refused"] == {}
    assert model["frames_inferred"] == stats["frames_delivered"]
    assert isinstance(stats["frames_delivered"], int) and stats["frames_delivered"] >= 8
    pushed, echoed = _tx_masks_in(tmp_path / "can.asc")
    assert pushed == [TX_MASK] and echoed == {TX_MASK}


def test_a_replay_of_another_tx_set_is_refused_across_processes(netns: str, tmp_path: Path) -> None:
    """The emulator process replays a recording made with all 12 Tx while the export runs 3:
    it applies and echoes TX_EN_MASK but cannot switch a recording's transmitters, so its
    headers say all 12; the runtime refuses every frame (wrong_tx) and fails the run."""
    from export_fixture import write_fixture_export

    from deeperradar.hwconfig.emu.adc_sources import SimulatedSource, write_replay

    mini, rx = load_profile("mini"), (2, 5, 8, 13)
    sim = SimulatedSource(mini, seed=0)
    recorded = [sim.frame(i, rx, tuple(range(mini.n_tx))) for i in range(3)]
    write_replay(tmp_path / "rec", mini, recorded, rx=rx)
    write_fixture_export(tmp_path / "export", mini, rx, tx=TX)
    port = 52_000 + os.getpid() % 1000
    # no frame will be delivered: stop on time, not on a frame count
    run, stats = _run_tx_export(
        netns, tmp_path, tmp_path / "export", port, ["--duration", "2"], "--source",
        str(tmp_path / "rec"),
    )  # fmt: skip
    assert run.returncode == 2 and "no frame was delivered" in run.stderr + run.stdout
    drops = stats["drops"]
    assert isinstance(drops, dict) and drops["wrong_tx"] >= 3 and stats["frames_delivered"] == 0
    pushed, echoed = _tx_masks_in(tmp_path / "can.asc")
    assert pushed == [TX_MASK] and echoed == {TX_MASK}


def test_bringup_with_a_tx_subset_against_the_emulator_process(netns: str, tmp_path: Path) -> None:
    """Without an export the CLI takes --tx: the radar runs those Tx, the RA maps are decoded
    with their gap, and a point target of the simulated scene peaks where it is."""
    port = 53_000 + os.getpid() % 1000
    rx = [0, 3, 4, 7, 8, 12, 15]
    out, log_path, stats_path = tmp_path / "bringup", tmp_path / "can.asc", tmp_path / "stats.json"
    run_cmd = [
        "ip", "netns", "exec", netns, sys.executable, "-m", "deeperradar.runtime.cli",
        "--profile", "mini", "--rx", ",".join(map(str, rx)), "--tx", ",".join(map(str, TX)),
        "--can-interface", "udp_multicast", "--can-channel", GROUP,
        "--udp-port", str(port), "--frames", "4", "--bringup-out", str(out),
        "--can-log", str(log_path), "--stats-json", str(stats_path),
    ]  # fmt: skip
    with emulator_in(netns, port) as emu:
        run = subprocess.run(run_cmd, capture_output=True, text=True, timeout=90, env=KEY_ENV)
    assert run.returncode == 0, run.stderr[-3000:]
    assert emu.returncode == 0, emu.stderr.read() if emu.stderr else ""
    stats = json.loads(stats_path.read_text())
    assert stats["frames_delivered"] >= 4 and stats["drops"]["wrong_tx"] == 0
    pushed, echoed = _tx_masks_in(log_path)
    assert pushed == [TX_MASK] and echoed == {TX_MASK}
    from deeperradar.hwconfig.emu.adc_sources import default_scene

    mini = load_profile("mini")
    scene = default_scene(mini)
    strongest = int(np.argmax(np.abs(scene.amplitude)))
    want_r = int(np.argmin(np.abs(mini.range_bins - scene.range_m[strongest])))
    want_a = int(np.argmin(np.abs(mini.angles - scene.azimuth_rad[strongest])))
    for path in sorted(out.glob("ra_*.npz")):
        with np.load(path) as z:
            a, r = np.unravel_index(int(np.argmax(z["ra"])), z["ra"].shape)
        assert abs(int(r) - want_r) <= 1 and abs(int(a) - want_a) <= 1


def _export_takes_a_tx_set() -> bool:
    """Whether ``deeperradar-export`` can emit an (n_T, n_R) bundle (its ``--tx`` flag)."""
    done = subprocess.run(
        [sys.executable, "-m", "deeperradar.export.cli", "--help"],
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    return done.returncode == 0 and "--tx" in done.stdout


@pytest.mark.slow
def test_a_real_tx_subset_export_runs_against_the_emulator_process(
    netns: str, tmp_path: Path
) -> None:
    """The same as the fixture bundle above with a trained model exported at 3 Tx x 4 Rx.

    Needs ``deeperradar-export --tx LIST``; skipped with that reason on an export without it."""
    if not _export_takes_a_tx_set():
        pytest.skip("deeperradar-export has no --tx yet: it cannot emit an (n_T, n_R) bundle")
    from export_fixture import make_real_export

    from deeperradar.runtime.manifest import Manifest

    export = make_real_export(
        tmp_path / "real", "mini", "R", n_r=4, extra=("--tx", ",".join(map(str, TX)))
    )
    manifest = Manifest.from_json((export / "manifest.json").read_text())
    assert manifest.active_tx == TX and manifest.n_virtual == len(TX) * 4
    port = 54_000 + os.getpid() % 1000
    run, stats = _run_tx_export(netns, tmp_path, export, port, ["--frames", "8"])
    assert run.returncode == 0, run.stderr[-3000:]
    drops, model = stats["drops"], stats["model"]
    assert isinstance(drops, dict) and isinstance(model, dict)
    assert drops["wrong_tx"] == 0 and model["frames_refused"] == {}
    pushed, echoed = _tx_masks_in(tmp_path / "can.asc")
    assert pushed == [TX_MASK] and echoed == {TX_MASK}
