"""The robustness report: runs scored under several conditions -> stack x condition tables."""

from __future__ import annotations

import json
import shutil
import zlib
from pathlib import Path

import numpy as np
import pytest

from deeperradar.hwconfig.errors import DataError
from deeperradar.training.cli_eval import main as eval_main
from deeperradar.training.cli_train import main as train_main
from deeperradar.training.eval.preds import FramePredictions, ap_from_dump
from deeperradar.training.experiments.dumps import compact, write_dump
from deeperradar.training.experiments.records import write_json
from deeperradar.training.experiments.robustness import collect, report, statement
from deeperradar.training.experiments.robustness import main as robustness_main

TINY = ["--n-train", "8", "--n-val", "4", "--n-test", "6", "--width", "8", "--batch-size", "2"]
TINY += ["--steps", "4", "--val-every", "2", "--keep-best", "--quiet"]
RUNS = {
    "cam": ["--stack", "C"],
    "full": ["--stack", "R+C", "--mode", "heuristic", "--n-r", "16"],
    "three": ["--stack", "R+C", "--mode", "heuristic", "--n-r", "3"],
}


def _score(run: Path, cache: Path, split: str, cond: str | None) -> None:
    name = split if cond is None else f"{split}-{cond}"
    args = [str(run / "checkpoint.pt"), "--split", split, "--cache-dir", str(cache)]
    args += ["--out", str(run / f"{name}.json"), "--dump-preds", str(run / f"{name}.jsonl.gz")]
    assert eval_main(args + ([] if cond is None else ["--condition", cond])) == 0


@pytest.fixture(scope="module")
def scored(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Three tiny runs trained on clear, scored on clear and fog, test and validation."""
    root = tmp_path_factory.mktemp("robust")
    cache = root / "cache"
    for name, flags in RUNS.items():
        run = root / name
        assert train_main([*TINY, *flags, "--out", str(run), "--cache-dir", str(cache)]) == 0
        _score(run, cache, "test", None)  # the run's own condition: the plain names
        _score(run, cache, "test", "fog")
        why = [json.loads(ln).get("why") for ln in (run / "access.jsonl").read_text().splitlines()]
        # each read of the sealed split is logged, naming the condition it read
        assert "deeperradar-eval --split test" in why
        assert "deeperradar-eval --split test --condition fog" in why
        for cond in ("clear", "fog"):
            _score(run, cache, "val", cond)
    return root


def test_report_tables_are_the_compacted_dumps_aps(scored: Path, tmp_path: Path) -> None:
    out = tmp_path / "report"
    runs = [str(scored / n) for n in RUNS]
    assert robustness_main([*runs, "--out", str(out), "--conditions", "clear,fog"]) == 0
    doc = json.loads((out / "results.json").read_text())
    names = sorted(r["name"] for r in doc["runs"])
    assert names == ["C-s0", "RC-heuristic-16-s0", "RC-heuristic-3-s0"]
    cam = next(r for r in doc["runs"] if r["name"] == "C-s0")
    assert cam["mode"] is None and cam["n_r"] is None  # no radar: the design is idle
    assert doc["same_scenes_as_clear"]["fog"] is True  # fog shows the clear frames' scenes
    ap = {(n, c): ap_from_dump(out / "runs" / n / f"test-{c}.jsonl.gz")["apbev"]
          for n in names for c in ("clear", "fog")}  # fmt: skip
    for cell in doc["cells"]:
        (name,) = [r["name"] for r in doc["runs"] if r["stack"] == cell["cell"][0]
                   and r["n_r"] == cell["cell"][2]]  # fmt: skip
        for cond in ("clear", "fog"):
            assert cell["ap"][cond]["apbev"]["point"] == pytest.approx(ap[name, cond])
    drop = next(d for d in doc["drops"] if d["label"] == "C")
    assert drop["apbev"]["point"] == pytest.approx(ap["C-s0", "fog"] - ap["C-s0", "clear"])
    gain = next(g for g in doc["comparisons"] if g["a"] == "R+C heuristic n_R 16")
    assert gain["kind"] == "over C" and gain["b"] == "C"
    full = "RC-heuristic-16-s0"
    want = ap[full, "fog"] - ap["C-s0", "fog"] - (ap[full, "clear"] - ap["C-s0", "clear"])
    assert gain["change_from_clear"]["fog"]["apbev"]["point"] == pytest.approx(want)
    read = doc["n_r_star"]["by_condition"]["fog"]["read_off"]["R+C heuristic"]
    assert read["n_r_star"] in (3, 16)
    val = {n: ap_from_dump(out / "runs" / n / "val-fog.jsonl.gz")["apbev"] for n in names[1:]}
    assert read["val_ap"] == {"3": pytest.approx(val["RC-heuristic-3-s0"])}  # JSON keys
    assert read["n_r_star"] == (3 if val["RC-heuristic-3-s0"] >= val[full] - 2.0 else 16)
    table = (out / "table.md").read_text()
    assert "per stack x condition" in table and "What a sensor or the mix adds" in table
    assert (out / "robustness.png").stat().st_size > 1000
    # again from the committed folder alone: the same numbers
    again = report(out, ("clear", "fog"))
    assert again["cells"] == json.loads(json.dumps(doc["cells"]))


def test_a_dump_under_another_condition_than_its_name_is_refused(
    scored: Path, tmp_path: Path
) -> None:
    run = tmp_path / "cam"
    shutil.copytree(scored / "cam", run)
    for ext in (".json", ".jsonl.gz"):  # the clear dump posing as the fog one
        shutil.copyfile(run / f"test{ext}", run / f"test-fog{ext}")
    with pytest.raises(DataError, match="not 'test' under 'fog'"):
        collect([run], tmp_path / "out", ("clear", "fog"))


def test_a_run_without_a_condition_s_test_dump_is_refused(scored: Path, tmp_path: Path) -> None:
    with pytest.raises(DataError, match="no test dump under 'rain'"):
        collect([scored / "cam"], tmp_path / "out", ("clear", "rain"))


def test_the_command_refuses_a_condition_list_without_clear(tmp_path: Path) -> None:
    with pytest.raises(SystemExit):
        robustness_main(["--out", str(tmp_path), "--conditions", "fog"])
    assert not list(tmp_path.iterdir())


def _frames(seed: int, jitter: float, miss: float, n_frames: int = 40) -> list[FramePredictions]:
    """A detector on fixed scenes: true boxes shifted by ``jitter`` m, a share ``miss`` lost."""
    truth = np.random.default_rng(7)
    rng = np.random.default_rng(seed)
    out = []
    for i in range(n_frames):
        g = np.column_stack([truth.uniform(5, 60, 3), truth.uniform(-10, 10, 3), np.zeros(3)]
                            + [np.full(3, v) for v in (1.8, 4.5, 1.5, 0.0)])  # fmt: skip
        p = g[rng.random(3) >= miss].copy()
        p[:, :2] += rng.normal(0.0, jitter, (len(p), 2))
        pred = np.column_stack([rng.uniform(0.2, 1.0, len(p)), p])
        out.append(FramePredictions(i, *compact(pred, g), np.zeros(3, bool)))
    return out


def _fake_run(out: Path, stack: str, mode: str | None, n_r: int | None, seed: int,
              quality: dict[tuple[str, str], tuple[float, float, str]],
              trained_on: str = "clear") -> str:  # fmt: skip
    tag = stack.replace("+", "") + ("" if trained_on == "clear" else f"-{trained_on}")
    name = f"{tag}-s{seed}" if mode is None else f"{tag}-{mode}-{n_r}-s{seed}"
    rec = {"name": name, "stack": stack, "mode": mode, "n_r": n_r, "seed": seed,
           "trained_on": trained_on}  # fmt: skip
    (out / "runs" / name).mkdir(parents=True)
    write_json(out / "runs" / name / "run.json", rec)
    for (split, cond), (jitter, miss, noise) in quality.items():  # noise: the draws' name
        frames = _frames(zlib.crc32(f"{noise}-{seed}-{split}-{cond}".encode()), jitter, miss)
        write_dump(out / "runs" / name / f"{split}-{cond}.jsonl.gz", frames)
    return name


def test_gains_drops_and_n_r_star_follow_the_dumps(tmp_path: Path) -> None:
    """The camera loses in fog, the radar does not; n_R 3 keeps up with the full array in
    clear validation but not in fog: n_R* 3 in clear, the full array's 16 in fog."""
    conds = ("clear", "fog")
    names = {}
    for s in (0, 1, 2):
        names["C", s] = _fake_run(tmp_path, "C", None, None, s, {
            ("test", "clear"): (0.3, 0.1, "C"), ("test", "fog"): (0.3, 0.6, "C")})  # fmt: skip
        names["full", s] = _fake_run(tmp_path, "R+C", "heuristic", 16, s, {
            ("test", "clear"): (0.2, 0.05, "full"), ("test", "fog"): (0.2, 0.1, "full"),
            ("val", "clear"): (0.2, 0.05, "full"), ("val", "fog"): (0.2, 0.1, "full")})  # fmt: skip
        names["R", s] = _fake_run(tmp_path, "R", "heuristic", 16, s, {
            ("test", "clear"): (0.4, 0.3, "R"), ("test", "fog"): (0.4, 0.3, "R")})  # fmt: skip
        # n_R 3 is the full array in clear (the same boxes), far worse in fog
        names["three", s] = _fake_run(tmp_path, "R+C", "heuristic", 3, s, {
            ("test", "clear"): (0.2, 0.05, "full"), ("test", "fog"): (0.2, 0.5, "3"),
            ("val", "clear"): (0.2, 0.05, "full"), ("val", "fog"): (0.2, 0.5, "3")})  # fmt: skip
    # one seed trained on the mix: its own cell, compared with clear's, kept out of n_R*
    names["mixed", 0] = _fake_run(tmp_path, "R+C", "heuristic", 16, 0, {
        ("test", "clear"): (0.2, 0.05, "m"), ("test", "fog"): (0.2, 0.05, "m"),
        ("val", "clear"): (0.2, 0.9, "m"), ("val", "fog"): (0.2, 0.9, "m")},
        trained_on="mixed")  # fmt: skip
    doc = report(tmp_path, conds)
    ap = {(k, s, split, c): ap_from_dump(tmp_path / "runs" / n / f"{split}-{c}.jsonl.gz")["apbev"]
          for (k, s), n in names.items() for split in ("test", "val") for c in conds
          if (tmp_path / "runs" / n / f"{split}-{c}.jsonl.gz").exists()}  # fmt: skip

    def mean(kind: str, cond: str, split: str = "test") -> float:
        return float(np.mean([ap[kind, s, split, cond] for s in (0, 1, 2)]))

    cells = [c["label"] for c in doc["cells"]]
    assert cells[-1] == "R+C heuristic n_R 16, trained on mixed"  # after the clear-trained

    assert 10.0 < mean("C", "fog") < mean("C", "clear") - 10.0  # the fixture is not trivial
    cam = next(c for c in doc["cells"] if c["label"] == "C")
    assert cam["ap"]["fog"]["apbev"]["point"] == pytest.approx(mean("C", "fog"))
    drop = next(d for d in doc["drops"] if d["label"] == "C")
    assert drop["apbev"]["point"] == pytest.approx(mean("C", "fog") - mean("C", "clear"))
    assert drop["apbev"]["ci95"][1] < 0.0  # a real drop: the interval excludes 0
    by_name = {(g["kind"], g["a"]): g for g in doc["comparisons"]}
    gain = by_name["over C", "R+C heuristic n_R 16"]
    want = mean("full", "fog") - mean("C", "fog") - (mean("full", "clear") - mean("C", "clear"))
    change = gain["change_from_clear"]["fog"]["apbev"]
    assert change["point"] == pytest.approx(want) and change["ci95"][0] > 0.0
    said = "\n".join(statement(doc))
    assert (
        "R+C heuristic n_R 16 - C (apbev, seeds [0, 1, 2]): the difference grows under fog" in said
    )
    over_r = by_name["over R", "R+C heuristic n_R 16"]["diff"]["fog"]["apbev"]["point"]
    assert over_r == pytest.approx(mean("full", "fog") - mean("R", "fog"))
    mix = by_name["mix over clear", "R+C heuristic n_R 16, trained on mixed"]
    assert mix["seeds"] == [0]
    want = ap["mixed", 0, "test", "fog"] - ap["full", 0, "test", "fog"]
    assert mix["diff"]["fog"]["apbev"]["point"] == pytest.approx(want)
    by = doc["n_r_star"]["by_condition"]
    assert set(by["fog"]["read_off"]) == {"R+C heuristic"}  # no learned design was trained
    assert by["clear"]["read_off"]["R+C heuristic"]["n_r_star"] == 3
    assert by["fog"]["read_off"]["R+C heuristic"]["n_r_star"] == 16
    assert by["fog"]["read_off"]["R+C heuristic"]["val_ap"][3] == pytest.approx(
        mean("three", "fog", "val")
    )


COMMITTED = Path(__file__).resolve().parents[2] / "docs" / "results" / "robustness"


@pytest.mark.skipif(not (COMMITTED / "results.json").is_file(), reason="no committed report")
def test_the_committed_report_is_its_dumps() -> None:
    doc = json.loads((COMMITTED / "results.json").read_text())
    mixed = next(c for c in doc["cells"] if c["label"].endswith("trained on mixed"))
    (name,) = [r["name"] for r in doc["runs"] if r.get("trained_on") == "mixed"]
    for cond in ("clear", "fog"):
        dump = COMMITTED / "runs" / name / f"test-{cond}.jsonl.gz"
        ap = ap_from_dump(dump)
        assert mixed["ap"][cond]["apbev"]["point"] == pytest.approx(ap["apbev"])
        run = json.loads((COMMITTED / "runs" / name / "run.json").read_text())
        assert run["scored"][f"test-{cond}"]["compact"]["apbev"] == pytest.approx(ap["apbev"])
    # every read of a sealed test split is in the run's own access log: the training run's own
    # at its end, then one per condition
    log = [
        json.loads(ln)
        for ln in (COMMITTED / "runs" / name / "access.jsonl").read_text().splitlines()
    ]
    whys = [e["why"] for e in log if e["event"] == "unseal-test"]
    assert whys == ["end of a training run"] + ["deeperradar-eval --split test"] * 5
    assert sum(e["event"] == "read" and e["split"] == "test" for e in log) == 6
