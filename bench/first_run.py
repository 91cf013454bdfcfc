"""A newcomer's first command, timed: a fresh clone, a fresh venv, install + the main job.

    python bench/first_run.py [--work DIR] [--no-cache]

Clones this checkout (``git clone``, so only committed files travel, as from the public
repository), makes a new virtual environment and runs the README's first command in it::

    python -m pip install -e ".[train,viz]" && deeperradar-demo --out demo-run/

timing the install and the demo apart, with the CPU time of both and the machine's load
average before, between and after (a shared machine's wall time grows with its load).
``--no-cache`` keeps pip from using its download cache, as on a machine that never
installed these packages (the wheels then come from the configured index). Prints a table
and writes ``bench/results/NAME.{json,md}`` (``--name``, default ``first_run``) with the
commit, versions, CPU and threads.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from record import provenance, write_results

REPO = Path(__file__).resolve().parents[1]
RESULTS = REPO / "bench" / "results"
INSTALL = 'python -m pip install -e ".[train,viz]"'
DEMO = "deeperradar-demo --out demo-run/"


def _cpu() -> float:
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


def _timed(cmd: list[str], cwd: Path, env: dict[str, str], log: Path) -> dict[str, Any]:
    load, cpu0, t0 = os.getloadavg(), _cpu(), time.perf_counter()
    with log.open("w") as out:
        done = subprocess.run(cmd, cwd=cwd, env=env, stdout=out, stderr=subprocess.STDOUT)
    return {
        "command": " ".join(cmd).replace(f"{cwd.parent}/", ""),  # relative to the work folder
        "wall_s": time.perf_counter() - t0,
        "cpu_s": _cpu() - cpu0,
        "load_average_start": list(load),
        "returncode": done.returncode,
    }


def table(doc: dict[str, Any]) -> str:
    """The markdown table of one ``first_run.json`` (bench/tables.py renders the docs' copy)."""
    i, d = doc["install"], doc["demo"]
    loads = [i["load_average_start"][0], d["load_average_start"][0], doc["load_average_end"][0]]
    return (
        "| install (s) | main job (s) | in all (s) | CPU install / main job (s) | pip cache "
        "| load avg (1 min) start / between / end |\n|---|---|---|---|---|---|\n"
        f"| {i['wall_s']:.0f} | {d['wall_s']:.0f} | {i['wall_s'] + d['wall_s']:.0f} | "
        f"{i['cpu_s']:.0f} / {d['cpu_s']:.0f} | {'off' if doc['no_cache'] else 'warm'} | "
        + " / ".join(f"{x:.1f}" for x in loads)
        + " |\n"
    )


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--work", type=Path, help="where to clone (default: a temporary folder)")
    ap.add_argument("--no-cache", action="store_true", help="pip without its download cache")
    ap.add_argument("--name", default="first_run", help="results file name (first_run)")
    args = ap.parse_args()
    prov = provenance(threads="the demo's defaults")
    work = args.work or Path(tempfile.mkdtemp(prefix="first-run-"))
    clone, venv = work / "deeperradar", work / "venv"
    shutil.rmtree(work, ignore_errors=True)
    work.mkdir(parents=True)
    subprocess.run(["git", "clone", "-q", str(REPO), str(clone)], check=True)
    cloned = subprocess.run(
        ["git", "-C", str(clone), "rev-parse", "HEAD"], capture_output=True, text=True, check=True
    ).stdout.strip()  # what ran: the committed files only ("dirty" above is this checkout's)
    subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True)
    env = {**os.environ, "PATH": f"{venv / 'bin'}:{os.environ['PATH']}", "VIRTUAL_ENV": str(venv)}
    env.pop("PYTHONPATH", None)
    if args.no_cache:
        env["PIP_NO_CACHE_DIR"] = "1"
    install = _timed(
        [str(venv / "bin" / "python"), "-m", "pip", "install", "-q", "-e", ".[train,viz]"],
        clone, env, work / "install.log",
    )  # fmt: skip
    if install["returncode"] != 0:
        print((work / "install.log").read_text()[-3000:], file=sys.stderr)
        return 1
    demo = _timed(
        [str(venv / "bin" / "deeperradar-demo"), "--out", "demo-run/"], clone, env,
        work / "demo.log",
    )  # fmt: skip
    if demo["returncode"] != 0:
        print((work / "demo.log").read_text()[-3000:], file=sys.stderr)
        return 1
    summary = json.loads((clone / "demo-run" / "stream-1" / "summary.json").read_text())
    doc = {
        "provenance": prov,
        "readme_command": f"{INSTALL} && {DEMO}",
        "cloned_commit": cloned,
        "no_cache": args.no_cache,
        "install": install,
        "demo": demo,
        "load_average_end": list(os.getloadavg()),
        "demo_summary": summary,
        "demo_stdout": (work / "demo.log").read_text().splitlines()[-16:],
    }
    md = table(doc) + (
        f"\n`{doc['readme_command']}` in a fresh clone of commit {cloned[:10]} and a fresh venv "
        f"on {prov['cpu_model']} ({prov['logical_cores']} cores).\n"
    )
    write_results(args.name, doc, md, RESULTS)
    print(md)
    return 0


if __name__ == "__main__":
    sys.exit(main())
