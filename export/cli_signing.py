"""The signing flags of ``deeperradar-export`` and ``deeperradar-keys``, and passphrases.

A passphrase comes from a file (``--passphrase-file``: its first line, the file mode 600),
an environment variable (``--passphrase-env NAME``: removed from the environment once read)
or, when neither is given and stdin is a terminal, a prompt. It is never a flag's value:
the command line of a process is readable by every user.
"""

from __future__ import annotations

import argparse
import getpass
import os
import shlex
import sys
from pathlib import Path

from deeperradar.hwconfig.errors import ConfigError
from deeperradar.hwconfig.files import read_private

from .signing import SigningConfig, is_encrypted


def add_passphrase_arguments(
    p: argparse.ArgumentParser | argparse._ArgumentGroup, prefix: str = ""
) -> None:
    """``--{prefix}passphrase-file`` and ``--{prefix}passphrase-env``."""
    p.add_argument(
        f"--{prefix}passphrase-file",
        type=Path,
        metavar="FILE",
        help="the key's passphrase: the first line of FILE (mode 600)",
    )
    p.add_argument(
        f"--{prefix}passphrase-env",
        metavar="NAME",
        help="the key's passphrase: environment variable NAME (removed once read)",
    )


def read_passphrase(file: Path | None, env: str | None, prompt: str | None) -> bytes | None:
    """The passphrase from ``file``, else ``$env``, else a prompt (when ``prompt`` and stdin
    is a terminal); None when none was asked for."""
    if file is not None and env is not None:
        raise ConfigError("give the passphrase from a file or an environment variable, not both")
    if file is not None:
        lines = read_private(file, "the passphrase file").splitlines()
        if not lines or not lines[0]:
            raise ConfigError(f"passphrase file {file} is empty")
        return lines[0]
    if env is not None:
        value = os.environ.pop(env, None)
        if not value:
            raise ConfigError(f"--passphrase-env {env}: ${env} is not set or empty")
        return value.encode()
    if prompt is not None and sys.stdin.isatty():
        value = getpass.getpass(prompt)
        if not value:
            raise ConfigError("no passphrase given at the prompt")
        return value.encode()
    return None


def add_signing_arguments(ap: argparse.ArgumentParser) -> None:
    """The signing flags of ``deeperradar-export``."""
    g = ap.add_argument_group("signing the bundle (runtime.bundle_trust verifies it)")
    how = g.add_mutually_exclusive_group()
    how.add_argument(
        "--sign-key",
        type=Path,
        metavar="PRIV",
        help="sign the bundle with this Ed25519 key (deeperradar-keys signing PRIV)",
    )
    how.add_argument(
        "--signer",
        metavar="CMD",
        help="an external signer: CMD gets the bytes on stdin, prints the signature in hex",
    )
    g.add_argument("--signer-pub", type=Path, metavar="PUB", help="the external signer's key")
    add_passphrase_arguments(g, "sign-")
    g.add_argument(
        "--bundle-version",
        type=int,
        metavar="N",
        help="the bundle's version (default: the counter beside the key, plus one)",
    )
    g.add_argument(
        "--expires-days", type=float, metavar="D", help="the bundle expires after D days"
    )
    g.add_argument("--target-radar", metavar="ID", help="sign the bundle for this radar only")


def signing_from_args(args: argparse.Namespace) -> SigningConfig | None:
    """The `SigningConfig` the flags describe; None when the bundle is not signed."""
    extra = [
        flag
        for flag, value in (
            ("--signer-pub", args.signer_pub),
            ("--bundle-version", args.bundle_version),
            ("--expires-days", args.expires_days),
            ("--target-radar", args.target_radar),
            ("--sign-passphrase-file", args.sign_passphrase_file),
            ("--sign-passphrase-env", args.sign_passphrase_env),
        )
        if value is not None
    ]
    if args.sign_key is None and args.signer is None:
        if extra:
            raise ConfigError(f"{', '.join(extra)} need a signed bundle: --sign-key or --signer")
        return None
    passphrase = None
    if args.sign_key is not None:
        encrypted = is_encrypted(args.sign_key)
        passphrase = read_passphrase(
            args.sign_passphrase_file,
            args.sign_passphrase_env,
            f"passphrase of {args.sign_key}: " if encrypted else None,
        )
    return SigningConfig(
        key=args.sign_key,
        passphrase=passphrase,
        signer_command=() if args.signer is None else tuple(shlex.split(args.signer)),
        signer_public=args.signer_pub,
        version=args.bundle_version,
        expires_s=None if args.expires_days is None else args.expires_days * 86400.0,
        radar=args.target_radar,
    )
