"""``deeperradar-can-decode``: a recorded CAN log read back with the radar's DBC.

    deeperradar-can-decode demo-run/stream-1/can.asc            # a table, one line a frame
    deeperradar-can-decode can.asc --json --out can.jsonl       # JSON lines
    deeperradar-can-decode can.asc --name RADAR_STATUS          # one message only

Reads any log python-can reads (.asc, .blf, .log, .csv, .trc: what ``deeperradar-run
--can-log`` writes) and decodes each frame with ``hwconfig/radar.dbc`` (``runtime.can_decode``):
message, rolling counter, physical signal values and the names of enumerated values. A frame
the database refuses keeps its bytes and the reason. Part of the lean runtime (no torch).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from deeperradar.hwconfig.cli_common import OneLineParser, add_version_flag, guarded
from deeperradar.hwconfig.errors import ConfigError
from deeperradar.hwconfig.files import write_atomic

from .can_decode import FrameRecord, decode_log, table

PROG = "deeperradar-can-decode"


def build_parser() -> OneLineParser:
    p = OneLineParser(prog=PROG, description=__doc__.splitlines()[0])
    p.add_argument("log", type=Path, help="CAN log file (.asc, .blf, .log, .csv, .trc)")
    p.add_argument("--json", action="store_true", help="JSON lines instead of a table")
    p.add_argument("--name", action="append", metavar="MESSAGE", help="only these messages")
    p.add_argument("--out", type=Path, metavar="FILE", help="write here (default: stdout)")
    add_version_flag(p)
    return p


def _render(records: list[FrameRecord], as_json: bool) -> str:
    if as_json:
        return "".join(json.dumps(r.as_dict()) + "\n" for r in records)
    return table(records) + "\n"


def _decode(log: Path, as_json: bool, names: list[str] | None, out: Path | None) -> int:
    if not log.is_file():
        raise ConfigError(f"no CAN log at {log}")
    if out is not None and out.exists():
        raise ConfigError(f"--out {out} exists; write the decoded log to a new file")
    records = [r for r in decode_log(log) if names is None or r.name in names]
    text = _render(records, as_json)
    if out is None:
        sys.stdout.write(text)
    else:
        write_atomic(out, text)
    return 0


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return guarded(PROG, lambda: _decode(args.log, args.json, args.name, args.out))


if __name__ == "__main__":
    sys.exit(main())
