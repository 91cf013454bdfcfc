"""The measured tables of README.md and docs/ are what bench/results and the code say.

``bench/tables.py`` renders each marked table from its source (a bench's results, the
demo's argparse parser); this fails when a document's copy differs, so a table cannot go
stale silently: run ``python bench/tables.py`` after a bench and commit the result.
"""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "bench"))
import tables  # noqa: E402

from deeperradar.demo.cli import TRAIN_DEFAULTS, build_parser  # noqa: E402


def test_every_marked_table_matches_its_source() -> None:
    proc = subprocess.run(
        [sys.executable, str(REPO / "bench" / "tables.py"), "--check"],
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert proc.returncode == 0, proc.stderr


def test_the_docs_mark_the_tables_that_must_not_go_stale() -> None:
    marked = {
        m.group("source")
        for path in tables.docs(REPO)
        for m in tables.MARKED.finditer(path.read_text(encoding="utf-8"))
    }
    assert {
        "demo-flags",
        "bench/results/demo.json",
        "bench/results/runtime.md#1",
        "bench/results/train.md#1",
        "bench/results/faults.md#1",
        *(source for _, source in MOVED_FROM_README),
    } <= marked, marked


# The measured tables the README links to instead of holding: where each lives now.
MOVED_FROM_README = (
    ("docs/simulator.md", "bench/results/ceiling.md#1"),
    ("docs/simulator.md", "bench/results/ceiling.md#2"),
    ("docs/simulator.md", "bench/results/realism.md#1"),
    ("docs/transmitters.md", "docs/results/transmitter/table.md#2"),
)
README_MAX_LINES = 250


def test_the_readme_opens_the_product_in_a_few_screens() -> None:
    text = (REPO / "README.md").read_text(encoding="utf-8")
    assert len(text.splitlines()) <= README_MAX_LINES
    in_readme = {m.group("source") for m in tables.MARKED.finditer(text)}
    assert not in_readme & {source for _, source in MOVED_FROM_README}, in_readme
    for place, source in MOVED_FROM_README:
        doc = (REPO / place).read_text(encoding="utf-8")
        assert f"<!-- table: {source} -->" in doc, (place, source)


def test_a_stale_table_is_found(tmp_path: Path) -> None:
    (tmp_path / "docs").mkdir()
    (tmp_path / "bench" / "results").mkdir(parents=True)
    (tmp_path / "bench" / "results" / "x.md").write_text("| a |\n|---|\n| 2 |\n")
    doc = tmp_path / "docs" / "d.md"
    doc.write_text(
        "text\n<!-- table: bench/results/x.md#1 -->\n| a |\n|---|\n| 1 |\n<!-- /table -->\n"
    )
    (tmp_path / "README.md").write_text("# r\n")
    text, changed = tables.update(doc, tmp_path)
    assert changed == ["bench/results/x.md#1"] and "| 2 |" in text and "| 1 |" not in text


def test_the_demo_flag_help_says_the_defaults_the_parser_has() -> None:
    """A default in a help text, ``(50)``, is the flag's real default (the table shows it)."""
    for action in build_parser()._actions:
        said = re.search(r"\(([^()]*)\)$", action.help or "")
        default = TRAIN_DEFAULTS.get(action.dest, action.default)
        if said and default is not None and default is not False:
            assert said.group(1) == str(default), (action.dest, action.help, default)
