"""Every bench module imports: a bench broken by a rename elsewhere fails here, not when
someone next runs it."""

from __future__ import annotations

import importlib
import sys
from pathlib import Path

import pytest

BENCH = Path(__file__).resolve().parents[1] / "bench"
MODULES = sorted(p.stem for p in BENCH.glob("*.py"))


def test_the_benches_are_found() -> None:
    assert {"record", "tx_cost", "runtime", "ra_cache"} <= set(MODULES)


@pytest.mark.parametrize("name", MODULES)
def test_bench_module_imports(name: str, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.syspath_prepend(str(BENCH))  # the benches import each other by module name
    module = importlib.import_module(name)
    assert module.__file__ is not None and Path(module.__file__).parent == BENCH
    if name != "record" and hasattr(module, "main"):
        assert callable(module.main)
    sys.modules.pop(name, None)
