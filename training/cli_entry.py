"""Console-script entry points of the training tools that need the ``[train]`` extra.

The lean vehicle install (``pip install deeperradar``) still installs every console script;
these wrappers import the tool inside a guard, so a lean install says in one line what to
install instead of printing an import traceback.
"""

from __future__ import annotations

from collections.abc import Callable

from deeperradar.hwconfig.cli_common import missing_train_extra


def _run(prog: str, load: Callable[[], Callable[[], int]]) -> int:
    try:
        main = load()
    except ModuleNotFoundError as err:
        code = missing_train_extra(prog, err)
        if code is None:
            raise
        return code
    return main()


def _train_main() -> Callable[[], int]:
    from .cli_train import main

    return main


def _eval_main() -> Callable[[], int]:
    from .cli_eval import main

    return main


def train() -> int:
    """``deeperradar-train``."""
    return _run("deeperradar-train", _train_main)


def evaluate() -> int:
    """``deeperradar-eval``."""
    return _run("deeperradar-eval", _eval_main)
