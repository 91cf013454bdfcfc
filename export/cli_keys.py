"""``deeperradar-keys``: make the deploy path's keys, each in a file only its owner may read.

    deeperradar-keys signing keys/export-signing       # Ed25519: PRIV (600) + PRIV.pub (644)
    deeperradar-keys secoc keys/radar.key              # SecOC AES-128: 32 hex digits (600)

The signing key stays where exports are made (``deeperradar-export --sign-key PRIV``); its
``.pub`` goes to the vehicles (``deeperradar-run DIR --trust-key PRIV.pub``). The SecOC key
is provisioned into the radar and the vehicle computer (``--key-file``). An existing file
is never overwritten. Prints the key's id or fingerprint, never the key.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from deeperradar.hwconfig import secoc
from deeperradar.hwconfig.cli_common import OneLineParser, add_version_flag, guarded

from .signing import public_path, write_signing_key

PROG = "deeperradar-keys"


def build_parser() -> argparse.ArgumentParser:
    p = OneLineParser(prog=PROG, description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="kind", required=True)
    s = sub.add_parser("signing", help="an Ed25519 pair for signing export bundles")
    s.add_argument("path", type=Path, help="private key file to create (PATH.pub beside it)")
    c = sub.add_parser("secoc", help="a SecOC (AES-128) key shared by radar and host")
    c.add_argument("path", type=Path, help="key file to create")
    return add_version_flag(p)


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return guarded(PROG, lambda: _make(args), interrupt_note="no key was written")


def _make(args: argparse.Namespace) -> int:
    if args.kind == "signing":
        kid = write_signing_key(args.path)
        print(f"signing key {kid}: private {args.path} (600), public {public_path(args.path)}")
    else:
        key = secoc.write_key(args.path)
        print(f"SecOC key {key.fingerprint}: {args.path} (600)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
