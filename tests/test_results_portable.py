"""No path of the machine that made them goes into a committed result or an exported manifest.

The committed results (``docs/results``, ``bench/results``) and an export's ``manifest.json``
are read as text and searched for an absolute machine path (``bench/record.MACHINE_PATH``:
``/work/...``, ``/tmp/...``, ``/home/...``); the benches' one writer (``bench/record.py``)
makes paths inside the checkout relative and refuses any other.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "bench"))
import record  # noqa: E402

from deeperradar.hwconfig.errors import ConfigError  # noqa: E402


def machine_paths(text: str) -> list[str]:
    return [m.group(0) for m in record.MACHINE_PATH.finditer(text)]


def _committed_results() -> list[Path]:
    listed = subprocess.run(
        ["git", "ls-files", "docs/results", "bench/results", "demo/shipped_model"],
        cwd=REPO, capture_output=True, text=True, check=True,
    ).stdout.split()  # fmt: skip
    return [REPO / f for f in listed if f.endswith((".json", ".jsonl", ".md", ".csv", ".txt"))]


def test_the_shipped_export_is_among_the_files_searched() -> None:
    assert REPO / "demo" / "shipped_model" / "export" / "manifest.json" in _committed_results()


def test_the_search_finds_what_it_should_and_only_that() -> None:
    assert machine_paths('"git_dir": "/work/wt-x/training"') == ["/work/wt-x/training"]
    assert machine_paths("ran /tmp/tmpab12/venv/bin/python -m pip") == [
        "/tmp/tmpab12/venv/bin/python"
    ]
    assert machine_paths("`/home/me/data/radial.csv` (cars)") == ["/home/me/data/radial.csv"]
    assert machine_paths("12 km/h, 3 m/s, ap3d_0_50/100, docs/results/x.json, 1/2") == []


def test_no_committed_result_holds_a_machine_path() -> None:
    files = _committed_results()
    assert len(files) > 100  # the results are there to be searched
    wrong = [
        f"{path.relative_to(REPO)}: {found}"
        for path in files
        for found in machine_paths(path.read_text(encoding="utf-8", errors="replace"))[:1]
    ]
    assert not wrong, "\n".join(wrong[:20])


def test_every_bench_result_starts_with_its_provenance() -> None:
    wrong = []
    for path in sorted((REPO / "bench" / "results").glob("*.json")):
        doc = json.loads(path.read_text())
        if not isinstance(doc, dict) or next(iter(doc), None) != "provenance":
            wrong.append(path.name)
    assert not wrong, f"bench results without provenance first: {wrong}"


def test_the_writer_makes_checkout_paths_relative_and_refuses_others(tmp_path: Path) -> None:
    doc = {"provenance": {"commit": "abc"}, "labels": REPO / "docs" / "x.csv", "n": [1, 2.5]}
    path = record.write_results("t", doc, f"made in {REPO}/bench", tmp_path)
    written = json.loads(path.read_text())
    assert list(written) == ["provenance", "labels", "n"]
    assert written["labels"] == "docs/x.csv" and written["n"] == [1, 2.5]
    assert "load_average_end" in written["provenance"]
    assert (tmp_path / "t.md").read_text() == "made in bench\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["t.json", "t.md"]  # no temp left
    bad = {"provenance": {}, "cases": [{"checkpoint": "/tmp/run7/checkpoint.pt"}]}
    with pytest.raises(ConfigError, match=r"\.cases\[0\]\.checkpoint holds .*/tmp/run7"):
        record.write_results("u", bad, None, tmp_path)
    with pytest.raises(ConfigError, match="provenance"):
        record.write_results("v", {"cases": []}, None, tmp_path)
    assert not (tmp_path / "u.json").exists() and not (tmp_path / "v.json").exists()


def test_the_shared_provenance_names_the_cpu_threads_and_load() -> None:
    prov = record.provenance(threads=2)
    for key in ("commit", "versions", "cpu_model", "cpu_flags", "threads", "load_average_start"):
        assert key in prov
    assert prov["threads"] == 2 and not machine_paths(json.dumps(prov))
