"""Every ``deeperradar-*`` command keeps the same conventions, driven as a user runs it.

``--version`` prints ``PROG VERSION``; a bad flag or a project error is ``PROG: error: ...``
and exit status 2; Ctrl-C is status 130; ``--help`` never imports torch; and on the lean
install (the ``[train]`` extra absent, simulated by blocking its modules in a fresh
interpreter) the training-side commands refuse in one line naming the extra.
"""

from __future__ import annotations

import importlib
import re
import subprocess
import sys
import tomllib
from importlib import metadata
from pathlib import Path
from typing import Any

import pytest

from deeperradar.hwconfig.cli_common import (
    EXIT_BAD_INPUT,
    EXIT_INTERRUPTED,
    TRAIN_EXTRA,
    guarded,
)
from deeperradar.hwconfig.errors import ConfigError

REPO = Path(__file__).resolve().parents[1]
SCRIPTS = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]["scripts"]
VERSION = metadata.version("deeperradar")
# The `python -m deeperradar...` commands of the README's command table
README_MODULES = sorted(
    set(re.findall(r"`python -m (deeperradar\.[\w.]+)`", (REPO / "README.md").read_text()))
)
# --help of every command must not import torch (train and recon read their defaults from
# the torch-free training.config, training.recon_config and training.choices)
FAST_HELP = sorted(SCRIPTS)

PROBE = """
import sys
{block}
sys.argv = [{prog!r}, *{args!r}]
module, _, func = {target!r}.partition(":")
import importlib
main = getattr(importlib.import_module(module), func)
try:
    code = main() if func != "main" else main(sys.argv[1:])
except SystemExit as done:
    code = done.code
print("TORCH-LOADED" if sys.modules.get("torch") is not None else "TORCH-ABSENT", file=sys.stderr)
raise SystemExit(code)
"""
BLOCK_TRAIN_EXTRA = "\n".join(f"sys.modules[{m!r}] = None" for m in sorted(TRAIN_EXTRA))


def _command(
    prog: str, *args: str, lean: bool = False, cwd: Path | None = None
) -> subprocess.CompletedProcess[str]:
    code = PROBE.format(
        block=BLOCK_TRAIN_EXTRA if lean else "", prog=prog, args=list(args), target=SCRIPTS[prog]
    )
    return subprocess.run(
        [sys.executable, "-c", code],
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
        cwd=cwd,
    )


def _stderr_lines(proc: subprocess.CompletedProcess[str]) -> list[str]:
    return [ln for ln in proc.stderr.splitlines() if not ln.startswith("TORCH-")]


def test_every_script_is_one_of_ours() -> None:
    assert len(SCRIPTS) == 10 and all(p.startswith("deeperradar-") for p in SCRIPTS)


@pytest.mark.parametrize("prog", sorted(SCRIPTS))
def test_version_flag(prog: str) -> None:
    proc = _command(prog, "--version")
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == f"{prog} {VERSION}"


@pytest.mark.parametrize("place", ["hwconfig", "runtime", "training", "export", "demo"])
def test_each_package_says_its_version(place: str) -> None:
    assert importlib.import_module(f"deeperradar.{place}").__version__ == VERSION


@pytest.mark.parametrize("prog", FAST_HELP)
def test_help_never_imports_torch(prog: str) -> None:
    assert len(FAST_HELP) == len(SCRIPTS) == 10  # all of them
    proc = _command(prog, "--help")
    assert proc.returncode == 0, proc.stderr
    assert f"usage: {prog}" in proc.stdout
    assert "TORCH-ABSENT" in proc.stderr


@pytest.mark.parametrize("prog", sorted(SCRIPTS))
def test_a_bad_flag_is_one_line_and_exit_2(prog: str) -> None:
    proc = _command(prog, "--no-such-flag")
    assert proc.returncode == EXIT_BAD_INPUT, proc.stderr
    lines = _stderr_lines(proc)
    assert len(lines) == 1, proc.stderr
    assert re.fullmatch(rf"{prog}: error: .*\S \(see {prog} --help\)", lines[0]), lines[0]


def test_the_readme_lists_the_module_commands() -> None:
    assert len(README_MODULES) >= 4, README_MODULES  # the three experiments and cli_radial


@pytest.mark.parametrize("module", README_MODULES)
def test_every_module_command_of_the_readme_keeps_the_conventions(module: str) -> None:
    prog = f"python -m {module}"
    run = [sys.executable, "-m", module]
    done = subprocess.run([*run, "--version"], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == f"{prog} {VERSION}"
    bad = subprocess.run([*run, "--no-such-flag"], capture_output=True, text=True, timeout=120)
    assert bad.returncode == EXIT_BAD_INPUT, bad.stderr
    lines = bad.stderr.splitlines()
    assert len(lines) == 1, bad.stderr
    assert re.fullmatch(
        rf"{re.escape(prog)}: error: .*\S \(see {re.escape(prog)} --help\)", lines[0]
    )


@pytest.mark.parametrize(
    ("prog", "args"),
    [
        ("deeperradar-export", ["ckpt.pt", "--out", "unused"]),
        ("deeperradar-sim", ["--out", "unused"]),
        ("deeperradar-demo", ["--out", "unused"]),
        ("deeperradar-train", ["--out", "unused"]),
        ("deeperradar-eval", ["ckpt.pt", "--out", "m.json"]),
        ("deeperradar-recon", ["--out", "unused"]),
    ],
)
def test_the_lean_install_refuses_in_one_line_naming_the_extra(
    prog: str, args: list[str], tmp_path: Path
) -> None:
    proc = _command(prog, *args, lean=True, cwd=tmp_path)
    assert proc.returncode == EXIT_BAD_INPUT, proc.stderr
    assert "Traceback" not in proc.stderr
    lines = _stderr_lines(proc)
    assert len(lines) == 1, proc.stderr
    assert re.fullmatch(
        rf"{prog}: error: this needs the \[train\] extra \((\w+) is not installed\): "
        r"pip install 'deeperradar\[train\]'",
        lines[0],
    ), lines[0]
    assert sorted(tmp_path.iterdir()) == []  # refused before writing anything


def test_guarded_turns_errors_and_ctrl_c_into_one_line_and_the_exit_codes(
    capsys: pytest.CaptureFixture[str],
) -> None:
    def bad_input() -> int:
        raise ConfigError("--frames must be >= 1, got 0\n(a second line nobody needs)")

    def ctrl_c() -> int:
        raise KeyboardInterrupt

    def missing() -> int:
        raise ModuleNotFoundError("No module named 'torch'", name="torch")

    def other_missing() -> int:
        raise ModuleNotFoundError("No module named 'nothere'", name="nothere")

    assert guarded("deeperradar-x", bad_input) == EXIT_BAD_INPUT
    assert guarded("deeperradar-x", ctrl_c, "continue with --reuse") == EXIT_INTERRUPTED
    assert guarded("deeperradar-x", missing) == EXIT_BAD_INPUT
    assert guarded("deeperradar-x", lambda: 0) == 0
    with pytest.raises(ModuleNotFoundError):  # not ours to explain: a real bug, shown whole
        guarded("deeperradar-x", other_missing)
    assert capsys.readouterr().err.splitlines() == [
        "deeperradar-x: error: --frames must be >= 1, got 0",
        "deeperradar-x: interrupted; continue with --reuse",
        "deeperradar-x: error: this needs the [train] extra (torch is not installed): "
        "pip install 'deeperradar[train]'",
    ]


def _parsers() -> dict[str, Any]:
    from deeperradar.export.cli import build_parser as export_parser
    from deeperradar.training.cli_recon import build_parser as recon_parser
    from deeperradar.training.cli_train import build_parser as train_parser
    from deeperradar.training.experiments.recon_vs_nrx import build_parser as recon_vs_nrx

    return {
        "deeperradar-train": train_parser,
        "deeperradar-recon": recon_parser,
        "deeperradar-export": export_parser,
        "python -m deeperradar.training.experiments.recon_vs_nrx": recon_vs_nrx,
    }


@pytest.mark.parametrize("prog", sorted(_parsers()))
def test_the_old_n_rx_flag_is_n_r_with_a_deprecation_note(
    prog: str, capsys: pytest.CaptureFixture[str]
) -> None:
    """``--n-rx`` (n_R's name before the profile's array count kept it) still works where
    committed commands use it: the same value as ``--n-r``, one line on stderr."""
    parser = _parsers()[prog]()
    required = {"deeperradar-export": ["x.pt", "--out", "x"], "deeperradar-train": ["--out", "x"]}
    extra = required.get(prog, [])
    new = parser.parse_args([*extra, "--n-r", "5"])
    assert capsys.readouterr().err == ""
    old = parser.parse_args([*extra, "--n-rx", "5"])
    assert old == new and "n_rx" not in vars(old)
    err = capsys.readouterr().err.splitlines()
    assert err == [f"{parser.prog}: --n-rx is deprecated, use --n-r"]
    assert "--n-rx" not in parser.format_help()  # documented only under its new name
