#!/usr/bin/env bash
# The lean vehicle install, as a new user gets it: a fresh venv with only `pip install .`
# (no [train]: never torch), then the runtime end to end on the export the package ships
# (demo/shipped_model/export) against the in-process emulated radar replaying the shipped
# frames and their camera (demo/shipped_model/replay): configure over CAN,
# stream, run the model, write boxes, stats and the CAN log, and read the log back with the
# DBC. Fails if torch is importable, if any frame is not inferred, or if a step fails.
set -euo pipefail
repo="$(cd "$(dirname "$0")/.." && pwd)"
work="$(mktemp -d)"
trap 'rm -rf "$work"' EXIT
frames="${LEAN_FRAMES:-10}"

python3 -m venv "$work/venv"
py="$work/venv/bin/python"
"$py" -m pip install -q --upgrade pip
"$py" -m pip install -q "$repo"

echo "== the lean install has no torch"
if "$py" -c "import torch" 2>/dev/null; then
    echo "lean_runtime: torch is importable in a plain 'pip install .'" >&2
    exit 1
fi

echo "== deeperradar-run on the shipped export (emulated radar, $frames frames)"
# the package's own copy (package data), not the checkout's
shipped="$("$py" -c "from importlib.resources import files; print(files('deeperradar.demo') / 'shipped_model')")"
cd "$work"
"$work/venv/bin/deeperradar-run" "$shipped/export" --emulate-replay "$shipped/replay" \
    --frames "$frames" --boxes-out boxes.jsonl --stats-json stats.json --can-log can.asc \
    --allow-unsigned  # the shipped export is unsigned: the explicit opt-out, said on stderr
"$py" - "$frames" <<'PY'
import json
import sys

frames = int(sys.argv[1])
lines = open("boxes.jsonl").read().splitlines()
stats = json.load(open("stats.json"))
if len(lines) != frames:
    sys.exit(f"lean_runtime: {len(lines)} frames of boxes, expected {frames}")
print(f"lean_runtime: {len(lines)} frames inferred; stats keys {sorted(stats)[:6]} ...")
PY

echo "== deeperradar-can-decode on the run's CAN log"
"$work/venv/bin/deeperradar-can-decode" can.asc --name RADAR_CFG_CHANNELS | tee decoded.txt
grep -q "RADAR_CFG_CHANNELS" decoded.txt
echo "lean_runtime: ok"
