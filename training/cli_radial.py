"""``python -m deeperradar.training.cli_radial``: check a RADIal copy before training on it.

Reads RADIal's ``labels.csv`` and the 3D label CSV, synchronises every recording the labels
use as RADIal's reader does, and prints per recording the radar frames, the frames dropped
(missing chip, out of tolerance per sensor), the synchronised samples and the labelled frames,
flagging labels whose ``dataset_index`` lies past the end (files or tolerance differ from the
ones the labels were made with). ``--json FILE`` writes the same table. Exit status 0 when
every labelled frame is found, 1 when some are not, 2 on bad input.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
from pathlib import Path

from deeperradar.hwconfig.cli_common import OneLineParser, add_version_flag, fail
from deeperradar.hwconfig.errors import DeeperRadarError
from deeperradar.hwconfig.profile import shipped_profiles
from deeperradar.training.data.radial import RadialDataset
from deeperradar.training.data.radial_sync import LABELLED_TOLERANCE_US, SYNC_MODES

PROG = "python -m deeperradar.training.cli_radial"


def _parse_args(argv: list[str] | None) -> argparse.Namespace:
    ap = OneLineParser(prog=PROG, description=__doc__.splitlines()[0])
    add_version_flag(ap)
    ap.add_argument("--radial-root", type=Path, required=True, help="RADIal folder")
    ap.add_argument("--radial-labels", type=Path, required=True, help="3D label CSV")
    ap.add_argument("--index-csv", type=Path, default=None, help="default ROOT/labels.csv")
    ap.add_argument("--profile", default="radial", help=f"{shipped_profiles()} or a TOML path")
    ap.add_argument("--split", choices=("train", "val", "test"), default=None)
    ap.add_argument("--tolerance-us", type=int, default=LABELLED_TOLERANCE_US)
    ap.add_argument("--sync-mode", choices=SYNC_MODES, default="timestamp")
    ap.add_argument("--json", type=Path, default=None, help="also write the table as JSON")
    return ap.parse_args(argv)


def main(argv: list[str] | None = None) -> int:
    args = _parse_args(argv)
    logging.basicConfig(level=logging.WARNING, format="%(message)s")
    try:
        ds = RadialDataset(
            args.radial_root,
            args.radial_labels,
            profile=args.profile,
            split=args.split,
            index_csv=args.index_csv,
            tolerance_us=args.tolerance_us,
            sync_mode=args.sync_mode,
        )
        report = ds.sync_report()
        if args.json is not None:
            args.json.write_text(json.dumps(report, indent=2) + "\n")
    except (DeeperRadarError, OSError) as err:
        return fail(PROG, err)
    print(
        "| recording | split | radar frames | missing chip | out of tolerance | synchronised "
        "| labelled | past end |"
    )
    print("|---|---|---:|---:|---|---:|---:|---:|")
    for r in report:
        tol = ", ".join(f"{k} {v}" for k, v in r["out_of_tolerance"].items()) or "-"
        print(
            f"| {r['record']} | {r['split']} | {r['radar_frames']} | {r['missing_chip']} | {tol} "
            f"| {r['synchronised']} | {r['labelled']} | {r['past_end']} |"
        )
    past = sum(r["past_end"] for r in report)
    located = sum(r["labelled"] for r in report)
    print(
        f"{located} labelled frames in {len(report)} recordings; {ds.n_unlocated} not in the "
        f"frame index; {past} past the end of their recording"
    )
    return 1 if past else 0


if __name__ == "__main__":
    sys.exit(main())
