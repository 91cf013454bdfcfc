"""The five places import one way: hwconfig <- runtime <- {training, export} <- demo, bench.

Every module's imports are read with ``ast`` (nothing is imported), so an import inside a
function counts as much as one at the top, and so does ``importlib.import_module("...")`` or
``__import__("...")`` with a literal name; a dynamic import whose name is computed must be
listed in ``COMPUTED_IMPORTS`` with its reason. ``export`` reaches into ``training`` only for
what rebuilds a model from a checkpoint, and for the held-out frames and the AP it verifies
the graph on; nothing but the orchestrator's own tests and benches imports ``demo``; nothing
outside ``training/experiments/`` imports the experiments (they sit above the loop); and no
two modules of the project (``bench/`` included) import each other, however indirectly.
"""

from __future__ import annotations

import ast
from collections.abc import Iterable, Mapping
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
    "deeperradar.training.splits",  # the sealed test split's access log, for the AP check's read
    "deeperradar.training.eval.ap",  # the AP both sides are held to
    "deeperradar.training.eval.boxes3d",  # the BEV IoU the INT8 gate matches boxes by
}
EXPERIMENTS = "deeperradar.training.experiments"
HEAVY = ("torch", "onnx", "onnxscript")  # the [train] extra the vehicle never has
BENCH = "bench"  # scripts run as ``python bench/NAME.py``: they import each other by NAME
COMPUTED_IMPORTS = {
    "bench/tables.py": "a bench's own table function, by the bench named in a doc's marker",
    "bench/baseline.py": "an older commit's copy of a package, under a name of its own",
}
_DYNAMIC = {"import_module", "__import__"}


def module_name(root: Path, path: Path) -> str:
    """``training/data/scenes.py`` -> ``deeperradar.training.data.scenes``; a bench by name."""
    place = path.relative_to(root).parts
    if place[0] == BENCH:
        return f"{BENCH}.{path.stem}"
    parts = ["deeperradar", *place[:-1], path.stem]
    return ".".join(parts[:-1] if path.stem == "__init__" else parts)


def _literal(call: ast.Call) -> str | None:
    first = call.args[0] if call.args else None
    if isinstance(first, ast.Constant) and isinstance(first.value, str):
        return first.value
    return None


def _dynamic_call(node: ast.AST) -> ast.Call | None:
    if not isinstance(node, ast.Call):
        return None
    func = node.func
    name = func.attr if isinstance(func, ast.Attribute) else getattr(func, "id", None)
    return node if name in _DYNAMIC else None


def read_imports(root: Path, path: Path) -> tuple[set[str], list[int]]:
    """The absolute names ``path`` imports (relative ones resolved), and the lines of its
    dynamic imports whose name is not a literal."""
    name = module_name(root, path)
    package = name if path.stem == "__init__" else name.rsplit(".", 1)[0]
    found: set[str] = set()
    computed: list[int] = []

    def relative(level: int, module: str | None) -> str:
        base = package.split(".")
        base = base[: len(base) - level + 1]
        return ".".join([*base, module] if module else base)

    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            stem = relative(node.level, node.module) if node.level else node.module or ""
            found.add(stem)
            found.update(f"{stem}.{alias.name}" for alias in node.names)
        elif (call := _dynamic_call(node)) is not None:
            target = _literal(call)
            if target is None:
                computed.append(node.lineno)
            elif target.startswith("."):
                level = len(target) - len(target.lstrip("."))
                found.add(relative(level, target.lstrip(".") or None))
            else:
                found.add(target)
    return found, computed


def imports_of(path: Path, root: Path = REPO) -> set[str]:
    """The absolute names of every module ``path`` imports (relative imports resolved)."""
    return read_imports(root, path)[0]


def _place_of(module: str) -> str | None:
    parts = module.split(".")
    if len(parts) >= 2 and parts[0] == "deeperradar" and parts[1] in PLACES:
        return parts[1]
    return None


def project_files(root: Path) -> dict[str, Path]:
    """Every module of the project under ``root`` by its name (the places and the benches)."""
    files = {}
    for place in (*PLACES, BENCH):
        for path in sorted((root / place).rglob("*.py")):
            files[module_name(root, path)] = path
    return files


def _modules(place: str) -> list[Path]:
    return sorted((REPO / place).rglob("*.py"))


def _target(name: str, nodes: Mapping[str, Path], bench_stems: set[str]) -> str | None:
    """The project module an imported name lands in (the longest module prefix), if any."""
    if name.split(".")[0] in bench_stems:
        return f"{BENCH}.{name.split('.')[0]}"
    parts = name.split(".")
    for n in range(len(parts), 1, -1):
        if ".".join(parts[:n]) in nodes:
            return ".".join(parts[:n])
    return None


def import_graph(root: Path) -> dict[str, set[str]]:
    """Module -> the project modules it imports (at the top, lazily or via importlib).

    A ``from P import x`` where ``P.x`` is a module counts as an import of ``P.x`` only, so a
    package's ``__init__`` and its own modules do not make a circle by being siblings."""
    nodes = project_files(root)
    stems = {p.stem for n, p in nodes.items() if n.startswith(f"{BENCH}.")}
    graph: dict[str, set[str]] = {}
    for name, path in nodes.items():
        names = imports_of(path, root)
        # drop "P" when "P.x" names a module: it came from "from P import x"
        names = {n for n in names if not any(m in nodes and m.startswith(n + ".") for m in names)}
        own_stems = stems if name.startswith(f"{BENCH}.") else set()
        targets = {_target(n, nodes, own_stems) for n in names}
        graph[name] = {t for t in targets if t is not None and t != name}
    return graph


def circles(graph: Mapping[str, Iterable[str]]) -> list[list[str]]:
    """The strongly connected groups of more than one module (Tarjan), each sorted."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in graph.get(v, ()):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            group = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                group.append(w)
                if w == v:
                    break
            if len(group) > 1:
                found.append(sorted(group))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return sorted(found)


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


def experiment_importers(root: Path) -> list[str]:
    """Modules outside ``training/experiments/`` that import from it."""
    return [
        f"{name} imports {target}"
        for name, targets in sorted(import_graph(root).items())
        if not name.startswith(EXPERIMENTS)
        for target in sorted(targets)
        if target.startswith(EXPERIMENTS)
    ]


def test_the_experiments_sit_above_the_rest_of_training() -> None:
    """Nothing outside ``training/experiments/`` (the loop, export, demo, benches) imports it."""
    wrong = experiment_importers(REPO)
    assert not wrong, "\n".join(wrong)


def test_no_two_modules_import_each_other() -> None:
    found = circles(import_graph(REPO))
    assert not found, "import circles:\n" + "\n".join(" <-> ".join(c) for c in found)


def test_nothing_imports_a_bench() -> None:
    stems = {p.stem for p in _modules(BENCH)}
    wrong = [
        f"{path.relative_to(REPO)} imports {module}"
        for place in PLACES
        for path in _modules(place)
        for module in imports_of(path)
        if module.split(".")[0] in stems
    ]
    assert not wrong, "\n".join(wrong)


def test_every_computed_import_is_listed_with_its_reason() -> None:
    wrong = []
    for path in project_files(REPO).values():
        rel = str(path.relative_to(REPO))
        lines = read_imports(REPO, path)[1]
        if lines and rel not in COMPUTED_IMPORTS:
            wrong.append(f"{rel}:{lines[0]} imports a computed name")
    assert not wrong, "\n".join(wrong)
    stale = [
        f
        for f in COMPUTED_IMPORTS
        if not (REPO / f).exists() or not read_imports(REPO, REPO / f)[1]
    ]
    assert not stale, f"listed but importing no computed name: {stale}"


@pytest.mark.parametrize("place", ["hwconfig", "runtime"])
def test_the_vehicle_side_never_imports_the_training_libraries(place: str) -> None:
    wrong = [
        f"{path.relative_to(REPO)} imports {module}"
        for path in _modules(place)
        for module in imports_of(path)
        if module.split(".")[0] in HEAVY
    ]
    assert not wrong, "\n".join(wrong)


# The checker itself, on small trees of its own: each rule fails when broken.


def _tree(root: Path, files: dict[str, str]) -> Path:
    for rel, text in files.items():
        path = root / rel
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text)
    return root


def test_the_reader_resolves_relative_imports() -> None:
    """A relative import two levels up lands in the right place."""
    path = REPO / "training" / "experiments" / "attention.py"
    names = imports_of(path)
    assert "deeperradar.training.selection" in names
    assert not any(n.startswith("deeperradar.training.experiments.selection") for n in names)


def test_a_lazy_circle_and_an_import_module_circle_are_found(tmp_path: Path) -> None:
    root = _tree(
        tmp_path,
        {
            "training/__init__.py": "",
            "training/data/__init__.py": "from .a import x\n",
            "training/data/a.py": "def f():\n    from .b import y  # lazy\n",
            "training/data/b.py": "from . import a\n",
            "training/data/c.py": "import importlib\nimportlib.import_module('.d', __package__)\n",
            "training/data/d.py": "from importlib import import_module\n"
            "import_module('deeperradar.training.data.c')\n",
            "training/data/e.py": "from .a import x\n",  # one way: no circle
            "bench/one.py": "import two\n",
            "bench/two.py": "def g():\n    import one\n",
        },
    )
    found = circles(import_graph(root))
    assert found == [
        ["bench.one", "bench.two"],
        ["deeperradar.training.data.a", "deeperradar.training.data.b"],
        ["deeperradar.training.data.c", "deeperradar.training.data.d"],
    ]


def test_an_import_of_the_experiments_from_below_is_found(tmp_path: Path) -> None:
    root = _tree(
        tmp_path,
        {
            "training/experiments/plan.py": "X = 1\n",
            "training/loop.py": "def run():\n    from .experiments.plan import X\n",
            "training/ok.py": "from . import loop\n",
            "bench/b.py": "import importlib\n"
            "importlib.import_module('deeperradar.training.experiments.plan')\n",
        },
    )
    assert experiment_importers(root) == [
        f"bench.b imports {EXPERIMENTS}.plan",
        f"deeperradar.training.loop imports {EXPERIMENTS}.plan",
    ]


def test_a_computed_import_is_told_apart_from_a_literal(tmp_path: Path) -> None:
    path = tmp_path / "runtime" / "m.py"
    path.parent.mkdir()
    path.write_text("import importlib\nname = 'torch'\nimportlib.import_module(name)\n")
    assert read_imports(tmp_path, path) == ({"importlib"}, [3])
    path.write_text("import importlib\nimportlib.import_module('torch')\n")
    assert read_imports(tmp_path, path) == ({"importlib", "torch"}, [])
