"""What every ``deeperradar-*`` command shares: ``--version``, the error line, the exit codes.

A command parses its flags first with ``OneLineParser`` (so ``--help`` and ``--version``
never import torch, and a bad flag is one line and status 2), then runs its body inside
``guarded``: a project error is one line ``PROG: error: ...`` and exit status 2, a missing
``[train]`` extra is one line naming it and status 2, and Ctrl-C is ``PROG: interrupted``
and status 130 -- never a traceback.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable, Sequence
from typing import Any, NoReturn

from .errors import DeeperRadarError
from .version import package_version

EXIT_OK = 0
EXIT_BAD_INPUT = 2  # bad flags, bad files, a refused radar: any project error
EXIT_INTERRUPTED = 130  # 128 + SIGINT, what a shell reports after Ctrl-C
# Import names of the [train] extra: without them a training-side command refuses in one line.
TRAIN_EXTRA = frozenset({"torch", "onnx", "onnxscript", "matplotlib", "tqdm", "PIL"})  # scipy: base
INSTALL_TRAIN = "pip install 'deeperradar[train]'"


class OneLineParser(argparse.ArgumentParser):
    """The parser of every command: a flag error is one line on stderr and exit status 2.

    ``PROG: error: MESSAGE (see PROG --help)``, not argparse's usage block and message."""

    def error(self, message: str) -> NoReturn:
        self.exit(EXIT_BAD_INPUT, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def add_version_flag(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """``--version``: prints ``PROG VERSION`` and exits 0."""
    parser.add_argument("--version", action="version", version=f"%(prog)s {package_version()}")
    return parser


class _OldSpelling(argparse.Action):
    """A flag's old spelling: sets what the new one sets, with a one-line note on stderr."""

    def __init__(self, option_strings: Sequence[str], dest: str, new: str, **kwargs: Any) -> None:
        super().__init__(option_strings, dest, **kwargs)
        self.new = new

    def __call__(
        self,
        parser: argparse.ArgumentParser,
        namespace: argparse.Namespace,
        values: Any,
        option_string: str | None = None,
    ) -> None:
        sys.stderr.write(f"{parser.prog}: {option_string} is deprecated, use {self.new}\n")
        setattr(namespace, self.dest, values)


def add_old_spelling(group: Any, old: str, new: argparse.Action) -> argparse.Action:
    """``old`` as a deprecated, hidden spelling of the flag ``new`` (what ``add_argument``
    returned) in the same parser or group: the same value, and a one-line deprecation note."""
    return group.add_argument(  # type: ignore[no-any-return]
        old,
        dest=new.dest,
        type=new.type,
        nargs=new.nargs,
        metavar=new.metavar,
        action=_OldSpelling,
        new=new.option_strings[0],
        default=argparse.SUPPRESS,  # the new flag's default stands
        help=argparse.SUPPRESS,
    )


def module_parser(module: str, description: str) -> OneLineParser:
    """The parser of a ``python -m MODULE`` command (an experiment): its prog, ``--version``."""
    parser = OneLineParser(prog=f"python -m {module}", description=description)
    add_version_flag(parser)
    return parser


def first_line(err: BaseException | str) -> str:
    """The first line of an error's text (a wrapped library message may run over several)."""
    text = str(err).strip()
    if not text:
        return type(err).__name__ if isinstance(err, BaseException) else "error"
    return text.splitlines()[0]


def fail(prog: str, err: BaseException | str) -> int:
    """Print ``PROG: error: MESSAGE`` on stderr; returns ``EXIT_BAD_INPUT``."""
    print(f"{prog}: error: {first_line(err)}", file=sys.stderr)
    return EXIT_BAD_INPUT


def interrupted(prog: str, note: str = "") -> int:
    """Print ``PROG: interrupted[; NOTE]`` on stderr; returns ``EXIT_INTERRUPTED``."""
    print(f"{prog}: interrupted{'; ' + note if note else ''}", file=sys.stderr)
    return EXIT_INTERRUPTED


def missing_train_extra(prog: str, err: ModuleNotFoundError) -> int | None:
    """The one-line refusal when ``err`` is a module of the ``[train]`` extra, else None."""
    if (err.name or "").split(".")[0] not in TRAIN_EXTRA:
        return None
    return fail(
        prog, f"this needs the [train] extra ({err.name} is not installed): {INSTALL_TRAIN}"
    )


def guarded(prog: str, body: Callable[[], int], interrupt_note: str = "") -> int:
    """Run a command's body: project errors, a missing extra and Ctrl-C become one line."""
    try:
        return body()
    except DeeperRadarError as err:
        return fail(prog, err)
    except ModuleNotFoundError as err:
        code = missing_train_extra(prog, err)
        if code is None:
            raise
        return code
    except KeyboardInterrupt:
        return interrupted(prog, interrupt_note)
