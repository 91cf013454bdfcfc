"""Security drills: the attacks of issue 24 run against the real code, and what they got.

    python bench/security.py          # ~1 min on 2 cores

Each drill drives the product as an attacker would (``deeperradar-run`` in this process, or
``load_export``, ``RadarLink`` and the emulated radar on a python-can ``virtual`` bus) and
records a measured figure: how many runs the attacker's unsigned model got to run, how many
configurations succeeded under a SYNC flood, how many log lines 10,000 forged frames made.
The exports are the tests' known-answer fixture graph (``tests/runtime/export_fixture``):
what is measured is the trust path, not a model.

Writes bench/results/security.json (rows + provenance) and bench/results/security.md (the
table that docs/security.md shows), and prints the table.
"""

from __future__ import annotations

import io
import json
import logging
import os
import secrets
import shutil
import subprocess
import sys
import tempfile
import threading
import time
import uuid
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[1]
RESULTS = REPO / "bench" / "results"
sys.path.insert(0, str(REPO / "tests" / "runtime"))  # the known-answer fixture exports

from export_fixture import sign_fixture_export, write_fixture_export  # noqa: E402
from record import provenance, write_results  # noqa: E402

from deeperradar.export.signing import write_signing_key  # noqa: E402
from deeperradar.hwconfig import can_codec as cc  # noqa: E402
from deeperradar.hwconfig import load_profile, secoc  # noqa: E402
from deeperradar.hwconfig import secoc_session as ss  # noqa: E402
from deeperradar.hwconfig.errors import DeeperRadarError, ExportError  # noqa: E402

MINI = load_profile("mini")
GOOD_RX, EVIL_RX = (0, 3, 6, 9), (1, 2, 4, 5, 7)
KEY = secoc.SecOcKey(bytes(range(16)))
Row = dict[str, Any]


@contextmanager
def captured_log() -> Iterator[io.StringIO]:
    """Everything the project logs at WARNING and above while the block runs."""
    buf = io.StringIO()
    handler = logging.StreamHandler(buf)
    handler.setFormatter(logging.Formatter("%(asctime)s %(levelname)s %(name)s: %(message)s"))
    root = logging.getLogger("deeperradar")
    root.addHandler(handler)
    old, root.level = root.level, logging.WARNING
    try:
        yield buf
    finally:
        root.removeHandler(handler)
        root.level = old


def _bundles(work: Path) -> dict[str, Any]:
    work.mkdir(parents=True)
    write_signing_key(work / "k")
    good, evil = work / "good", work / "evil"
    write_fixture_export(good, MINI, GOOD_RX)
    sign_fixture_export(good, work / "k")
    write_fixture_export(evil, MINI, EVIL_RX)
    current = work / "current"
    current.symlink_to(good)
    sha = {n: json.loads((work / n / "manifest.json").read_text())["onnx"]["sha256"] for n in
           ("good", "evil")}  # fmt: skip
    return {"pub": work / "k.pub", "good": good, "evil": evil, "current": current, "sha": sha}


def _repoint(link: Path, target: Path) -> None:
    tmp = link.with_name(f".{link.name}.{uuid.uuid4().hex}")
    tmp.symlink_to(target)
    os.replace(tmp, link)


def _run_cli(args: list[str]) -> tuple[int, str]:
    """``deeperradar-run`` in this process: (exit status, what it wrote on stderr)."""
    from contextlib import redirect_stderr, redirect_stdout

    from deeperradar.runtime.cli import main

    err = io.StringIO()
    with redirect_stdout(io.StringIO()), redirect_stderr(err):
        rc = main(args)
    return rc, err.getvalue()


def drill_swap_after_check(work: Path, runs: int = 5) -> Row:
    from deeperradar.runtime import runner

    evil_ran = 0
    for i in range(runs):
        b = _bundles(work / f"swap{i}")
        original = runner.check_files

        def attacked(*a: Any, _b: dict[str, Any] = b, _o: Callable[..., None] = original) -> None:
            _o(*a)
            _repoint(_b["current"], _b["evil"])  # right after the check

        runner.check_files = attacked  # type: ignore[assignment]
        stats = work / f"swap{i}" / "stats.json"
        try:
            rc, _ = _run_cli(
                [str(b["current"]), "--trust-key", str(b["pub"]), "--emulate", "--udp-port",
                 "0", "--frames", "1", "--stats-json", str(stats)]
            )  # fmt: skip
        finally:
            runner.check_files = original  # type: ignore[assignment]
        ran = json.loads(stats.read_text())["model"]["onnx_sha256"] if rc == 0 else None
        evil_ran += ran == b["sha"]["evil"]
    return {
        "drill": "directory re-pointed to an unsigned export right after the signature check",
        "via": "deeperradar-run --trust-key",
        "figure": f"unsigned model ran in {evil_ran} of {runs} runs",
        "before": "5 of 5",
        "values": {"runs": runs, "unsigned_ran": evil_ran},
        "test": (
            "test_bundle_attacks.py"
            "::test_a_swap_right_after_the_check_never_runs_the_unsigned_model"
        ),
    }


_FLIPPER = """
import os, sys, time
link, stop, targets = sys.argv[1], sys.argv[2], sys.argv[3:]
flips = 0
print("ready", flush=True)
while not os.path.exists(stop):
    for target in targets:
        os.symlink(target, link + ".tmp")
        os.replace(link + ".tmp", link)
        flips += 1
        time.sleep(0.0002)  # a moment in each state, so the loads meet both
print(flips)
"""


def drill_blind_flipper(work: Path, loads: int = 300) -> Row:
    from deeperradar.runtime.runner import load_export
    from deeperradar.runtime.trust_store import load_policy

    b = _bundles(work / "flip")
    stop = work / "flip" / "stop"
    proc = subprocess.Popen(
        [sys.executable, "-c", _FLIPPER, str(b["current"]), str(stop), str(b["evil"]),
         str(b["good"])], stdout=subprocess.PIPE, text=True,
    )  # fmt: skip
    assert proc.stdout is not None and proc.stdout.readline() == "ready\n"
    policy = load_policy(trust_keys=(b["pub"],))
    out = {"signed": 0, "refused": 0, "unsigned": 0}
    try:
        for _ in range(loads):
            try:
                _, export = load_export(b["current"], trust=policy)
            except ExportError:
                out["refused"] += 1
                continue
            out["signed" if export.manifest.onnx.sha256 == b["sha"]["good"] else "unsigned"] += 1
    finally:
        stop.touch()
        flips = int(proc.communicate(timeout=30)[0])
    return {
        "drill": "another process flips the export directory between signed and unsigned",
        "via": "load_export under a trust key",
        "figure": f"unsigned {out['unsigned']} of {loads} loads (signed {out['signed']}, "
        f"refused {out['refused']}; {flips} flips)",
        "before": "13 of 300",
        "values": {**out, "loads": loads, "flips": flips},
        "test": "test_bundle_attacks.py::test_a_blind_flipper_never_gets_its_model_loaded",
    }


def drill_rollback_and_expiry(work: Path) -> list[Row]:
    write_signing_key(work / "rk")
    old, new, expired = work / "v1", work / "v2", work / "exp"
    for d in (old, new, expired):
        write_fixture_export(d, MINI, GOOD_RX)
    sign_fixture_export(old, work / "rk")
    sign_fixture_export(new, work / "rk")
    sign_fixture_export(expired, work / "rk", expires_s=10, now=time.time() - 100)
    base = ["--trust-key", str(work / "rk.pub"), "--emulate", "--udp-port", "0", "--frames", "1"]
    rcs = [_run_cli([str(d), *base])[0] for d in (new, old)]
    rc_expired, err = _run_cli([str(expired), *base])
    return [
        {
            "drill": "older signed bundle (version 1) after version 2 ran, same key",
            "via": "deeperradar-run --trust-key",
            "figure": f"v2 exit {rcs[0]}, then v1 exit {rcs[1]} (refused)",
            "before": "ran (exit 0)",
            "values": {"rc_newer": rcs[0], "rc_older": rcs[1]},
            "test": (
                "test_bundle_versions.py::test_an_older_bundle_is_refused_after_a_newer_one_ran"
            ),
        },
        {
            "drill": "expired signed bundle",
            "via": "deeperradar-run --trust-key",
            "figure": f"exit {rc_expired}, {len(err.strip().splitlines())} line",
            "before": "no expiry existed",
            "values": {"rc": rc_expired},
            "test": "test_bundle_versions.py::test_an_expired_bundle_is_refused",
        },
    ]


def drill_fail_open(work: Path) -> list[Row]:
    b = _bundles(work / "open")
    doc = json.loads((b["good"] / "signature.json").read_text())
    doc["signature"] = "0" * 128
    (b["good"] / "signature.json").write_text(json.dumps(doc))
    base = ["--emulate", "--udp-port", "0", "--frames", "1"]
    zero = [_run_cli([str(b["good"]), *base, *x])[0] for x in ([], ["--allow-unsigned"])]
    rc_unsigned, _ = _run_cli([str(b["evil"]), *base])
    rc_allowed, err = _run_cli([str(b["evil"]), *base, "--allow-unsigned"])
    return [
        {
            "drill": "signature of 128 zeros, no trust key given",
            "via": "deeperradar-run (and with --allow-unsigned)",
            "figure": f"exit {zero[0]} / {zero[1]} (refused both)",
            "before": "exit 0, nothing said",
            "values": {"rc": zero[0], "rc_allow_unsigned": zero[1]},
            "test": (
                "test_bundle_attacks.py::test_a_zeroed_signature_is_refused_without_any_trust_key"
            ),
        },
        {
            "drill": "unsigned bundle, no flag / with --allow-unsigned",
            "via": "deeperradar-run",
            "figure": f"exit {rc_unsigned} / exit {rc_allowed} with a warning on stderr "
            f"({'UNSIGNED' in err})",
            "before": "ran without a word",
            "values": {"rc": rc_unsigned, "rc_allow": rc_allowed, "warned": "UNSIGNED" in err},
            "test": "test_bundle_attacks.py::test_unsigned_needs_allow_unsigned_and_says_so",
        },
    ]


def drill_hostile_files(work: Path) -> Row:
    results = {}
    for case in ("dev_zero", "deep_manifest", "deep_signature", "fifo"):
        b = _bundles(work / f"hostile-{case}")
        target, extra = b["evil"], ["--allow-unsigned"]
        if case == "dev_zero":
            (target / "model.onnx").unlink()
            (target / "model.onnx").symlink_to("/dev/zero")
        elif case == "deep_manifest":
            (target / "manifest.json").write_bytes(b"[" * 200_000 + b"]" * 200_000)
        elif case == "deep_signature":
            (b["good"] / "signature.json").write_bytes(b"[" * 200_000 + b"]" * 200_000)
            target, extra = b["good"], ["--trust-key", str(b["pub"])]
        else:
            (target / "manifest.json").unlink()
            os.mkfifo(target / "manifest.json")
        t0 = time.perf_counter()
        proc = subprocess.run(
            [sys.executable, "-m", "deeperradar.runtime.cli", str(target), *extra, "--emulate",
             "--udp-port", "0", "--frames", "1"], capture_output=True, text=True, timeout=120,
        )  # fmt: skip
        results[case] = {
            "rc": proc.returncode,
            "lines": len(proc.stderr.strip().splitlines()),
            "s": round(time.perf_counter() - t0, 2),
        }
    figure = "; ".join(f"{k}: exit {v['rc']}, {v['lines']} line" for k, v in results.items())
    return {
        "drill": "model.onnx -> /dev/zero, 200k-deep manifest / signature, FIFO manifest",
        "via": "deeperradar-run (own process)",
        "figure": figure,
        "before": "MemoryError / RecursionError tracebacks, a hang",
        "values": results,
        "test": (
            "test_bundle_attacks.py"
            "::test_hostile_files_are_one_line_and_exit_2, "
            "::test_a_fifo_manifest_does_not_hang_the_start"
        ),
    }


def _reactive_attacker(bus: Any, stop: threading.Event, tally: dict[str, int]) -> None:
    import can

    counter = cc.RollingCounter()
    while not stop.is_set():
        msg = bus.recv(0.05)
        if msg is None:
            continue
        if msg.arbitration_id == cc.frame_id("RADAR_SESSION"):
            tally["sessions_answered"] += 1
        if msg.arbitration_id != cc.frame_id("RADAR_CMD"):
            continue
        try:
            frame = cc.decode(msg.arbitration_id, bytes(msg.data))
        except cc.CanFrameError:
            continue
        if frame.int("CMD") != cc.Command.SYNC:
            continue
        for _ in range(4):
            values = {"CMD": cc.Command.SYNC, "HOST_NONCE": ss.new_nonce()}
            arb, data = cc.encode("RADAR_CMD", values, counter.next())
            bus.send(can.Message(arbitration_id=arb, data=data, is_extended_id=False))
            tally["foreign_syncs"] += 1


def drill_sync_flood(trials: int = 5) -> Row:
    from deeperradar.hwconfig.channels import ChannelConfig
    from deeperradar.hwconfig.emu.emulator import NullStreamer, RadarEmulator
    from deeperradar.runtime.can_bus import open_bus
    from deeperradar.runtime.radar_link import RadarLink

    by_retries: dict[str, dict[str, int]] = {}
    for retries in (0, 3):
        ok = 0
        tally = {"foreign_syncs": 0, "sessions_answered": 0, "sync_limited": 0}
        for _ in range(trials):
            channel = f"secbench-{uuid.uuid4().hex}"
            radar_bus, host_bus, spy = (open_bus("virtual", channel) for _ in range(3))
            emu = RadarEmulator(radar_bus, MINI, NullStreamer(), key=KEY)
            emu.start()
            stop = threading.Event()
            thread = threading.Thread(target=_reactive_attacker, args=(spy, stop, tally))
            thread.start()
            try:
                link = RadarLink(
                    host_bus, MINI, ChannelConfig.for_profile(MINI, GOOD_RX), 0.1, retries,
                    key=KEY, stall_timeout_s=float("inf"),
                )  # fmt: skip
                link.configure()
                ok += 1
            except DeeperRadarError:
                pass
            finally:
                stop.set()
                thread.join(5)
                emu.stop()
                tally["sync_limited"] += emu.rejected.get("SYNC_LIMITED", 0)
                for bus in (radar_bus, host_bus, spy):
                    bus.shutdown()
        by_retries[str(retries)] = {"ok": ok, "trials": trials, **tally}
    r0, r3 = by_retries["0"], by_retries["3"]
    return {
        "drill": "a node answers every host SYNC with 4 SYNCs of its own",
        "via": "RadarLink.configure against the emulated radar",
        "figure": f"configured {r0['ok']}/{trials} (--retries 0), {r3['ok']}/{trials} (3); "
        f"{r0['foreign_syncs'] + r3['foreign_syncs']} foreign SYNCs, "
        f"{r0['sync_limited'] + r3['sync_limited']} refused by the radar",
        "before": "0/5 (retries 0), 2-3/5 (retries 3)",
        "values": by_retries,
        "test": "test_sync_flood.py::test_a_reactive_four_sync_attacker_cannot_lock_the_host_out",
    }


def drill_bad_mac_flood(n: int = 10_000) -> Row:
    import can

    from deeperradar.hwconfig.emu.emulator import NullStreamer, RadarEmulator
    from deeperradar.runtime.can_bus import open_bus
    from deeperradar.runtime.can_host import HostEndpoint

    channel = f"secbench-flood-{uuid.uuid4().hex}"
    host_bus, attacker, radar_bus = (open_bus("virtual", channel) for _ in range(3))
    emu = RadarEmulator(radar_bus, MINI, NullStreamer(), key=KEY)
    emu.start()
    host = HostEndpoint(host_bus, 0.2, 2, key=KEY)
    host.sync()
    emu.stop()
    while host.pump(0.05):
        pass
    status = {"STATE": cc.RadarState.IDLE, "RX_ACTIVE_MASK": 0xFFFF, "TX_ACTIVE_MASK": 0xFFF,
              "CFG_COUNTER_ECHO": 0, "FRAME_COUNTER": 0, "ERROR_CODE": 0}  # fmt: skip
    counter = cc.RollingCounter()
    t0 = time.perf_counter()
    with captured_log() as host_log:
        for _ in range(n):
            arb, data = cc.encode("RADAR_STATUS", status, counter.next())
            attacker.send(can.Message(arbitration_id=arb, data=data, is_extended_id=False))
            values = {"SEQ_LSB": secrets.randbelow(4096), "MAC": secrets.randbits(40)}
            arb, data = cc.encode("RADAR_RAUTH", values, counter.next())
            attacker.send(can.Message(arbitration_id=arb, data=data, is_extended_id=False))
            host.pump(1.0)
            host.pump(1.0)
        host.flush_drops()
    host_s = time.perf_counter() - t0
    radar_bus2 = open_bus("virtual", channel)
    radar = RadarEmulator(radar_bus2, MINI, NullStreamer(), key=KEY)
    with captured_log() as radar_log:
        for _ in range(n):
            c = counter.next()
            radar.handle(*cc.encode("RADAR_CMD", {"CMD": cc.Command.STOP}, c))
            radar.handle(*cc.encode("RADAR_AUTH", {"FV_LSB": 1, "MAC": secrets.randbits(40)}, c))
    for bus in (host_bus, attacker, radar_bus, radar_bus2):
        bus.shutdown()
    host_lines = len(host_log.getvalue().splitlines())
    radar_lines = len(radar_log.getvalue().splitlines())
    return {
        "drill": f"{n:,} frames with forged MACs at the host, and {n:,} at the radar",
        "via": "HostEndpoint (in a session) and RadarEmulator.handle",
        "figure": f"host: {host.rejected_frames.get('BAD_RADAR_MAC', 0):,} dropped, {host_lines} "
        f"log lines ({len(host_log.getvalue())} B); radar: {radar.rejected.get('BAD_MAC', 0):,} "
        f"refused, {radar_lines} lines ({len(radar_log.getvalue())} B)",
        "before": "3,904 lines / 488 KB at the host, 141 KB at the radar",
        "values": {
            "frames": n,
            "host_dropped": host.rejected_frames.get("BAD_RADAR_MAC", 0),
            "host_lines": host_lines,
            "host_log_bytes": len(host_log.getvalue()),
            "host_s": round(host_s, 2),
            "radar_refused": radar.rejected.get("BAD_MAC", 0),
            "radar_lines": radar_lines,
            "radar_log_bytes": len(radar_log.getvalue()),
        },  # fmt: skip
        "test": (
            "test_sync_flood.py"
            "::test_ten_thousand_bad_mac_frames_make_at_most_twenty_log_lines "
            "(and ..._at_the_radar_...)"
        ),
    }


def drill_at_rest(work: Path) -> list[Row]:
    from deeperradar.hwconfig.freshness_store import host_store

    state = work / "state"
    state.mkdir(mode=0o777)
    state.chmod(0o777)
    env = {"DEEPERRADAR_STATE_DIR": str(state)}
    store = host_store(KEY, env)
    store.save(8)
    saved = work / "fv-copy"
    shutil.copyfile(store.path, saved)
    for v in range(9, 17):
        store.save(v)
    found = {}
    for how in ("deleted", "rewound"):
        if how == "deleted":
            store.path.unlink()
        else:
            shutil.copyfile(saved, store.path)
        again = host_store(KEY, env)
        counter = secoc.FreshnessCounter(again)
        counter.sync(0)
        found[how] = {"reported": again.loss is not None, "next_fv": counter.next()}
    key_hex = os.urandom(16).hex()
    child = (
        "from deeperradar.hwconfig.secoc import scrub_key_env, load_key; import os;"
        "k = load_key(); scrub_key_env();"
        f"print(k is not None, b'{key_hex}' in open('/proc/self/environ','rb').read(),"
        " 'DEEPERRADAR_CAN_KEY' in os.environ)"
    )
    proc = subprocess.run(
        [sys.executable, "-c", child], capture_output=True, text=True, timeout=60,
        env={**os.environ, secoc.KEY_ENV: key_hex},
    )  # fmt: skip
    read, in_proc, in_env = proc.stdout.split()
    return [
        {
            "drill": "freshness file deleted / copied back (rewound) after FVs 9..16 were used",
            "via": "hwconfig.freshness_store.host_store",
            "figure": f"reported {found['deleted']['reported']} / {found['rewound']['reported']}; "
            f"next FV {found['deleted']['next_fv']} / {found['rewound']['next_fv']}",
            "before": "silent; FVs 9..16 used again",
            "values": found,
            "test": (
                "tests/hwconfig/test_state_at_rest.py"
                "::test_freshness_loss_is_reported_and_never_rolls_back"
            ),
        },
        {
            "drill": "state directory mode 777",
            "via": "hwconfig.freshness_store.secure_state_dir",
            "figure": f"repaired to {state.stat().st_mode & 0o777:o}",
            "before": "kept 777",
            "values": {"mode": f"{state.stat().st_mode & 0o777:o}"},
            "test": "test_state_at_rest.py::test_a_writable_state_directory_and_files_are_repaired",
        },
        {
            "drill": "SecOC key given by environment, then /proc/PID/environ read",
            "via": "hwconfig.secoc.scrub_key_env (deeperradar-run, deeperradar-radar-emu)",
            "figure": f"key read {read}; in /proc/self/environ {in_proc}; in os.environ {in_env}",
            "before": "in /proc/PID/environ for the whole run",
            "values": {"read": read, "in_proc_environ": in_proc, "in_environ": in_env},
            "test": "test_state_at_rest.py::test_the_secoc_key_leaves_the_environment_once_read",
        },
    ]


def table(rows: list[Row]) -> str:
    out = "| drill | through | measured | before issue 24 | test |\n|---|---|---|---|---|\n"
    for r in rows:
        cells = [r["drill"], r["via"], r["figure"], r["before"], f"`{r['test']}`"]
        out += "| " + " | ".join(c.replace("|", "/") for c in cells) + " |\n"
    return out


def main() -> int:
    meta = provenance(threads="the libraries' defaults")
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="drsecurity-") as tmp:
        work = Path(tmp)
        os.environ["DEEPERRADAR_STATE_DIR"] = str(work / "runtime-state")
        os.environ["DEEPERRADAR_TRUST_STORE"] = str(work / "no-trust-store")
        rows = [
            drill_swap_after_check(work),
            drill_blind_flipper(work),
            *drill_rollback_and_expiry(work),
            *drill_fail_open(work),
            drill_hostile_files(work),
            drill_sync_flood(),
            drill_bad_mac_flood(),
            *drill_at_rest(work),
        ]
    seconds = round(time.perf_counter() - t0, 1)
    md = table(rows)
    print(md)
    note = (
        f"\nbench/security.py, commit {str(meta.get('commit'))[:10]}, {meta['cpu_model']} "
        f"({meta['logical_cores']} cores), load {meta['load_average_start'][0]:.1f} at the start "
        f"(a shared machine), {seconds} s.\n"
    )
    write_results("security", {"provenance": meta, "seconds": seconds, "rows": rows}, md + note)
    return 0


if __name__ == "__main__":
    sys.exit(main())
