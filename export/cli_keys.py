"""``deeperradar-keys``: make the deploy path's keys, and keep a vehicle's trust store.

    deeperradar-keys signing keys/export-signing       # Ed25519: PRIV (600) + PRIV.pub (644)
    deeperradar-keys signing keys/k --passphrase-file pass.txt   # PRIV encrypted
    deeperradar-keys secoc keys/radar.key              # SecOC AES-128: 32 hex digits (600)
    deeperradar-keys trust STORE keys/export-signing.pub   # trust a signing key
    deeperradar-keys retire STORE KEY_ID               # no longer trust it, for good

The signing key stays where exports are made (``deeperradar-export --sign-key PRIV``); its
``.pub`` goes into the vehicles' trust store (``runtime.trust_store``), which
``deeperradar-run`` reads by default. The SecOC key is provisioned into the radar and the
vehicle computer (``--key-file``). An existing key file is never overwritten. Prints the
key's id or fingerprint, never the key.
"""

from __future__ import annotations

import argparse
import os
import shutil
from pathlib import Path

from deeperradar.hwconfig import secoc
from deeperradar.hwconfig.cli_common import OneLineParser, add_version_flag, guarded
from deeperradar.hwconfig.errors import ConfigError
from deeperradar.hwconfig.files import write_atomic
from deeperradar.runtime.bundle_trust import key_id, load_public_key
from deeperradar.runtime.trust_store import RETIRED_FILE, read_store

from .cli_signing import add_passphrase_arguments, read_passphrase
from .signing import public_path, write_signing_key

PROG = "deeperradar-keys"


def build_parser() -> argparse.ArgumentParser:
    p = OneLineParser(prog=PROG, description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="kind", required=True)
    s = sub.add_parser("signing", help="an Ed25519 pair for signing export bundles")
    s.add_argument("path", type=Path, help="private key file to create (PATH.pub beside it)")
    add_passphrase_arguments(s)
    s.add_argument(
        "--passphrase-prompt", action="store_true", help="encrypt PATH, asking for a passphrase"
    )
    c = sub.add_parser("secoc", help="a SecOC (AES-128) key shared by radar and host")
    c.add_argument("path", type=Path, help="key file to create")
    t = sub.add_parser("trust", help="add a signing key's .pub to a trust store directory")
    t.add_argument("store", type=Path, help="trust store directory (created 755 if missing)")
    t.add_argument("public", type=Path, help="the signing key's PRIV.pub")
    r = sub.add_parser("retire", help="stop trusting a key in a trust store, for good")
    r.add_argument("store", type=Path, help="trust store directory")
    r.add_argument("key_id", help="the key's id (16 hex digits, as deeperradar-keys printed)")
    return add_version_flag(p)


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return guarded(PROG, lambda: _make(args), interrupt_note="no key was written")


def _make(args: argparse.Namespace) -> int:
    if args.kind == "signing":
        asked = args.passphrase_prompt or args.passphrase_file or args.passphrase_env
        passphrase = read_passphrase(
            args.passphrase_file, args.passphrase_env, "new passphrase: " if asked else None
        )
        if args.passphrase_prompt and passphrase is None:
            raise ConfigError("--passphrase-prompt needs a terminal on stdin")
        kid = write_signing_key(args.path, passphrase)
        how = "encrypted" if passphrase is not None else "unencrypted"
        print(
            f"signing key {kid}: private {args.path} (600, {how}), public {public_path(args.path)}"
        )
    elif args.kind == "secoc":
        key = secoc.write_key(args.path)
        print(f"SecOC key {key.fingerprint}: {args.path} (600)")
    elif args.kind == "trust":
        print(_trust(args.store, args.public))
    else:
        print(_retire(args.store, args.key_id))
    return 0


def _trust(store: Path, public: Path) -> str:
    key = load_public_key(public)
    kid = key_id(key)
    try:
        store.mkdir(mode=0o755, parents=True, exist_ok=True)
    except OSError as err:
        raise ConfigError(f"cannot create the trust store {store}: {err}") from err
    _, retired = read_store(store)
    if kid in retired:
        raise ConfigError(f"key {kid} is retired in {store}: a retired key is not trusted again")
    target = store / f"{kid}.pub"
    shutil.copyfile(public, target)
    os.chmod(target, 0o644)
    return f"trusted key {kid}: {target}"


def _retire(store: Path, kid: str) -> str:
    keys, retired = read_store(store)
    if not store.is_dir():
        raise ConfigError(f"trust store {store} is a file: retire a key in a directory store")
    removed = []
    for pub in sorted(store.glob("*.pub")):
        try:
            if key_id(load_public_key(pub)) == kid:
                pub.unlink()
                removed.append(pub.name)
        except Exception as err:  # an unreadable .pub stays for its owner to look at
            raise ConfigError(f"{pub}: {err}") from err
    if kid not in keys and kid not in retired and not removed:
        raise ConfigError(f"key {kid} is not in the trust store {store}")
    lines = sorted(retired | {kid})
    write_atomic(store / RETIRED_FILE, "".join(f"{k}\n" for k in lines), mode=0o644)
    return f"retired key {kid} in {store}" + (f" (removed {', '.join(removed)})" if removed else "")


if __name__ == "__main__":
    raise SystemExit(main())
