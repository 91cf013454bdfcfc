"""The five places import one way: hwconfig <- runtime <- {training, export} <- demo.

Every module's imports are read with ``ast`` (nothing is imported, so a lazy import inside a
function counts as much as one at the top). ``export`` reaches into ``training`` only for
what rebuilds a model from a checkpoint, and for the held-out frames and the AP it verifies
the graph on; nothing but the orchestrator's own tests and benches imports ``demo``.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
PLACES = ("hwconfig", "runtime", "training", "export", "demo")
MAY_IMPORT = {
    "hwconfig": {"hwconfig"},
    "runtime": {"hwconfig", "runtime"},
    "training": {"hwconfig", "runtime", "training"},
    "export": {"hwconfig", "runtime", "export", "training"},  # training: EXPORT_FROM_TRAINING
    "demo": set(PLACES),
}
EXPORT_FROM_TRAINING = {
    "deeperradar.training.checkpoint",  # restore: weights-only load, rebuilds the model
    "deeperradar.training.model",  # restore: the model the checkpoint rebuilds
    "deeperradar.training.mimo",  # restore: the design module whose mask is folded
    "deeperradar.training.selection",  # the checkpoint's held-out frames to verify on
    "deeperradar.training.eval.ap",  # the AP both sides are held to
}
HEAVY = ("torch", "onnx", "onnxscript")  # the [train] extra the vehicle never has


def _module_name(path: Path) -> str:
    place = path.relative_to(REPO).parts
    parts = ["deeperradar", *place[:-1], path.stem]
    return ".".join(parts[:-1] if path.stem == "__init__" else parts)


def imports_of(path: Path) -> set[str]:
    """The absolute names of every module ``path`` imports (relative imports resolved)."""
    name = _module_name(path)
    package = name if path.stem == "__init__" else name.rsplit(".", 1)[0]
    found: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[: len(base) - node.level + 1]
                stem = ".".join([*base, node.module] if node.module else base)
            else:
                stem = node.module or ""
            found.add(stem)
            found.update(f"{stem}.{alias.name}" for alias in node.names)
    return found


def _place_of(module: str) -> str | None:
    parts = module.split(".")
    if len(parts) >= 2 and parts[0] == "deeperradar" and parts[1] in PLACES:
        return parts[1]
    return None


def _modules(place: str) -> list[Path]:
    return sorted((REPO / place).rglob("*.py"))


@pytest.mark.parametrize("place", PLACES)
def test_each_place_imports_only_the_places_below_it(place: str) -> None:
    assert _modules(place), f"no modules found under {place}/"
    wrong = []
    for path in _modules(place):
        for module in imports_of(path):
            target = _place_of(module)
            if target is not None and target not in MAY_IMPORT[place]:
                wrong.append(f"{path.relative_to(REPO)} imports {module}")
    assert not wrong, "\n".join(wrong)


def test_export_takes_from_training_only_what_restores_and_verifies_a_model() -> None:
    wrong = []
    for path in _modules("export"):
        for module in imports_of(path):
            if _place_of(module) != "training":
                continue
            # "from deeperradar.training.checkpoint import X" adds ...checkpoint.X too
            if not any(module == m or module.startswith(m + ".") for m in EXPORT_FROM_TRAINING):
                wrong.append(f"{path.relative_to(REPO)} imports {module}")
    assert not wrong, "\n".join(wrong)


def test_nothing_in_the_rooms_imports_the_demo() -> None:
    wrong = [
        f"{path.relative_to(REPO)} imports {module}"
        for place in PLACES[:-1]
        for path in _modules(place)
        for module in imports_of(path)
        if _place_of(module) == "demo"
    ]
    assert not wrong, "\n".join(wrong)


@pytest.mark.parametrize("place", ["hwconfig", "runtime"])
def test_the_vehicle_side_never_imports_the_training_libraries(place: str) -> None:
    wrong = [
        f"{path.relative_to(REPO)} imports {module}"
        for path in _modules(place)
        for module in imports_of(path)
        if module.split(".")[0] in HEAVY
    ]
    assert not wrong, "\n".join(wrong)


def test_the_reader_resolves_relative_imports(tmp_path: Path) -> None:
    """The checker itself: a relative import two levels up lands in the right place."""
    path = REPO / "training" / "experiments" / "attention.py"
    names = imports_of(path)
    assert "deeperradar.training.selection" in names
    assert not any(n.startswith("deeperradar.training.experiments.selection") for n in names)
