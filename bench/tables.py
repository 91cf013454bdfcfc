"""The measured tables in the docs, rendered from what made them, so they cannot go stale.

A table in ``README.md`` or ``docs/*.md`` sits between two markers that name its source::

    <!-- table: bench/results/runtime.md#1 -->
    | profile | stack | ... |
    <!-- /table -->

Sources:

- ``bench/results/NAME.md#N``: the N-th table of a bench's markdown, which the bench writes
  from the same rows as its JSON in the same run; ``docs/results/DIR/NAME.md#N`` likewise for
  an experiment's table (written with its results.json);
- ``bench/results/demo.json``, ``bench/results/first_run.json``: rendered from the JSON by
  that bench's own ``table`` function;
- ``demo-flags``: the flag table of ``deeperradar-demo``, from its argparse parser.

``python bench/tables.py`` rewrites every marked table; ``--check`` changes nothing and exits
1 naming each table that differs from its source (tests/test_docs_tables.py runs it).
"""

from __future__ import annotations

import argparse
import importlib
import json
import re
import sys
from collections.abc import Callable
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
MARKED = re.compile(r"(<!-- table: (?P<source>\S+) -->\n)(?P<body>.*?)(<!-- /table -->)", re.S)


def docs(root: Path = ROOT) -> list[Path]:
    """Every document that may hold a marked table."""
    return [root / "README.md", *sorted((root / "docs").glob("*.md"))]


def md_tables(text: str) -> list[str]:
    """The markdown tables of a text, each as its lines joined (a trailing newline)."""
    tables, current = [], []
    for line in text.splitlines():
        if line.startswith("|"):
            current.append(line)
        elif current:
            tables.append("\n".join(current) + "\n")
            current = []
    if current:
        tables.append("\n".join(current) + "\n")
    return tables


def _bench_md(root: Path, name: str, index: int) -> str:
    path = root / name
    tables = md_tables(path.read_text(encoding="utf-8"))
    if not 1 <= index <= len(tables):
        raise ValueError(f"{path} has {len(tables)} tables, not a table #{index}")
    return tables[index - 1]


def bench_json(root: Path, bench: str, name: str) -> str:
    """A bench's table rendered from its JSON (``NAME.json``) by the bench's own ``table``."""
    sys.path.insert(0, str(root / "bench"))
    module = importlib.import_module(bench)
    doc = json.loads((root / "bench" / "results" / f"{name}.json").read_text(encoding="utf-8"))
    rendered: str = module.table(doc)
    return rendered


def demo_flags() -> str:
    """``deeperradar-demo``'s flags with their defaults and help, from its parser."""
    sys.path.insert(0, str(ROOT))
    from deeperradar.demo.cli import TRAIN_DEFAULTS, build_parser

    rows = ["| flag | default | what |", "|---|---|---|"]
    for action in build_parser()._actions:
        if not action.option_strings or action.dest in ("help", "version"):
            continue
        flag = ", ".join(f"`{o}`" for o in action.option_strings)
        help_text = action.help or ""
        said = re.search(r"\s*\((?:default:?\s*)?([^()]*)\)$", help_text)
        what = help_text[: said.start()] if said else help_text  # the default has its column
        default = TRAIN_DEFAULTS.get(action.dest, action.default)
        if default is None or default is False:  # not a value: what the help says it means
            shown = said.group(1) if said else "-"
        else:
            shown = str(default)
        rows.append(f"| {flag} | {shown} | {what} |")
    return "\n".join(rows) + "\n"


def render(source: str, root: Path = ROOT) -> str:
    """The table a marker's source names."""
    special: dict[str, Callable[[], str]] = {
        "demo-flags": demo_flags,
    }
    if source in special:
        return special[source]()
    m = re.fullmatch(r"bench/results/((demo|first_run)(_\w+)?)\.json", source)
    if m is not None:  # e.g. first_run_nocache.json: bench/first_run.py --name first_run_nocache
        return bench_json(root, m.group(2), m.group(1))
    m = re.fullmatch(r"((?:bench/results|docs/results/[\w-]+)/[\w.-]+\.md)#(\d+)", source)
    if m is None:
        raise ValueError(f"unknown table source {source!r}")
    return _bench_md(root, m.group(1), int(m.group(2)))


def update(path: Path, root: Path = ROOT) -> tuple[str, list[str]]:
    """The text of ``path`` with every marked table rendered, and the sources that changed."""
    text = path.read_text(encoding="utf-8")
    changed: list[str] = []

    def one(m: re.Match[str]) -> str:
        fresh = render(m.group("source"), root)
        if fresh != m.group("body"):
            changed.append(m.group("source"))
        return m.group(1) + fresh + m.group(4)

    return MARKED.sub(one, text), changed


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--check", action="store_true", help="change nothing; exit 1 if stale")
    args = ap.parse_args(argv)
    stale = 0
    for path in docs():
        text, changed = update(path)
        for source in changed:
            stale += 1
            rel = path.relative_to(ROOT)
            print(f"{rel}: the table from {source} differs from its source", file=sys.stderr)
        if changed and not args.check:
            path.write_text(text, encoding="utf-8")
    if args.check and stale:
        print("run `python bench/tables.py` to render them again", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
