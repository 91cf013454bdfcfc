"""The receiver experiment's ``selection.json`` and ``splits.json`` written again by code, with
provenance, from what is committed: refused where anything but the provenance would change.

* ``selection.json``: every choice recomputed with the experiment's own rules
  (``receiver.choose_training``, ``choose_lambdas``, ``read_off``) from its committed inputs:
  the pilots' validation curves and budget APs (recorded in ``selection.json`` itself; the
  pilots' checkpoints and predictions are not committed, so those APs are taken as recorded)
  and the validation records of the reported runs (``runs/*/run.json``). The plan is the
  ``receiver`` plan, which now names its validation protocol (``val_protocol``).
* ``splits.json`` (``--splits``): the manifest recomputed from the frames of the three splits
  (simulated again into the frame cache, minutes), written only when every field but the
  provenance is the committed one (else each differing field is named and the file is left
  as it is); and a check that the test frame cache's boxes and ignore flags are those of the
  committed dumps, the flags the final evaluation scored with.

    python -m deeperradar.training.experiments.receiver_rederive [--splits]
"""

from __future__ import annotations

import json
import logging
import sys
from pathlib import Path
from typing import Any

import numpy as np

from deeperradar.hwconfig.cli_common import module_parser
from deeperradar.hwconfig.errors import DataError, DeeperRadarError

from .receiver import (
    Dirs,
    choose_lambdas,
    choose_training,
    full_array_val,
    manifest,
    read_off,
)
from .receiver_plan import (
    PLANS,
    Plan,
    budget_runs,
    key_runs,
    other_runs,
    plan_profile,
    plan_record,
)
from .records import read_json, renamed, write_json

log = logging.getLogger(__name__)
WRITTEN_BY = "training.experiments.receiver_rederive"


def _differences(old: dict[str, Any], new: dict[str, Any]) -> list[str]:
    keys = sorted(set(old) | set(new))
    return [k for k in keys if k != "provenance" and old.get(k) != new.get(k)]


def _stamped(new: dict[str, Any], old: dict[str, Any], **note: Any) -> dict[str, Any]:
    """``new`` in ``old``'s key order, with this process's provenance (and ``note``)."""
    from ..provenance import provenance

    ordered = {k: new[k] for k in old if k in new} | new
    return {**ordered, "provenance": {**provenance(), "written_by": WRITTEN_BY, **note}}


def selection(plan: Plan, dirs: Dirs) -> dict[str, Any]:
    """The selection recomputed from the committed inputs (DataError if a choice differs)."""
    old = read_json(dirs.selection)
    if old is None:
        raise DataError(f"{dirs.selection} does not exist")
    recs = {}
    for path in sorted((dirs.out / "runs").glob("*/run.json")):
        rec = renamed(json.loads(path.read_text()))
        recs[rec["run"]["name"]] = rec
    n_full = int(plan_profile(plan).n_rx)
    training = choose_training(old["training"]["curves"], plan.tol_ap)
    recorded = old["lambdas"]
    pilots = {
        float(lam): {"val": {plan.metric: ap}, "mimo": {"n_r": recorded["n_r_star"][lam]}}
        for lam, ap in recorded["val_ap"].items()
    }
    full = full_array_val({"training": training})
    lambdas = choose_lambdas(pilots, full, plan.tol_ap, plan.metric)
    lams = tuple(lambdas["lambdas"])
    planned = key_runs(plan, n_full) + budget_runs(plan, lams) + other_runs(plan, n_full, lams[0])
    new = {
        "plan": plan_record(plan),
        "lambdas": lambdas,
        "training": training,
        "n_r_star": read_off(recs, n_full, plan.tol_ap, plan.metric),
        "trained": sorted(recs),
        "not_trained": sorted(r.name for r in planned if r.name not in recs),
    }
    new = json.loads(json.dumps(new))  # as the file holds it (float keys as strings)
    added = set(new["plan"]) - set(old["plan"])
    was = {**old, "plan": {**old["plan"], **{k: new["plan"][k] for k in added}}}
    if diff := _differences(was, new):
        raise DataError(f"re-derived selection differs from {dirs.selection} in {diff}")
    return _stamped(new, old, plan_fields_added=sorted(added))


def check_test_flags(plan: Plan, dirs: Dirs, test: Any) -> int:
    """Frames whose cached test boxes and ignore flags equal those of every committed dump
    (DataError on the first that differs)."""
    from .dumps import compact, read_dump

    dumps = sorted((dirs.out / "runs").glob("*/test.jsonl.gz"))
    if not dumps:
        raise DataError(f"no committed dumps under {dirs.out / 'runs'}")
    for dump in dumps:
        _, gts, flags = read_dump(dump)
        if flags is None or len(gts) != len(test):
            raise DataError(f"{dump}: {len(gts)} frames, flags {flags is not None}")
        for i, (gt, f) in enumerate(zip(gts, flags, strict=True)):
            cached = compact(np.zeros((0, 8)), test.boxes[i])[1]
            if not (np.array_equal(cached, gt) and np.array_equal(test.ignore[i], f)):
                raise DataError(f"{dump}: frame {i} differs from the test frame cache")
    return len(test)


def field_differences(old: dict[str, Any], new: dict[str, Any]) -> list[str]:
    """Every ``split.field`` (or top-level field) of two manifests that differs, provenance
    aside."""
    out = []
    for key in sorted((set(old) | set(new)) - {"provenance"}):
        a, b = old.get(key), new.get(key)
        if isinstance(a, dict) and isinstance(b, dict):
            out += [f"{key}.{f}" for f in sorted(set(a) | set(b)) if a.get(f) != b.get(f)]
        elif a != b:
            out.append(key)
    return out


def splits_manifest(plan: Plan, dirs: Dirs) -> tuple[dict[str, Any], list[str], int]:
    """The splits' manifest recomputed, the fields where it differs from the committed one,
    and the number of test frames whose boxes and flags equal the committed dumps'."""
    from .. import splits
    from .receiver_plan import Run, train_config

    old = read_json(dirs.out / "splits.json")
    if old is None:
        raise DataError(f"{dirs.out / 'splits.json'} does not exist")
    new = json.loads(json.dumps(manifest(plan, dirs)))
    cfg = train_config(Run("R+C", "budget", None, 0), plan, 1, 0.0, 1)
    test = splits.load_split(cfg, plan_profile(plan), "test", "final", dirs.cache, run="rederive")
    n = check_test_flags(plan, dirs, test)
    return _stamped(new, old), field_differences(old, new), n


def main(argv: list[str] | None = None) -> int:
    ap = module_parser(
        "deeperradar.training.experiments.receiver_rederive",
        "write selection.json / splits.json again by code",
    )
    ap.add_argument("--plan", default="receiver", choices=sorted(PLANS))
    ap.add_argument("--out", type=Path, default=Path("docs/results/receiver"))
    ap.add_argument("--cache-dir", type=Path, default=Path("runs/cache"))
    ap.add_argument("--splits", action="store_true", help="also splits.json (simulates frames)")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s: %(message)s")
    plan = PLANS[args.plan]
    dirs = Dirs(args.out, Path("runs/receiver"), args.cache_dir)
    # this process's split reads go beside the checkpoints, not into the experiment's log
    dirs.access_log = dirs.work / "rederive_access.jsonl"
    dirs.work.mkdir(parents=True, exist_ok=True)
    try:
        sel = selection(plan, dirs)
        write_json(dirs.selection, sel)
        added = sel["provenance"]["plan_fields_added"]
        log.info("selection.json unchanged but its provenance (plan fields added: %s)", added)
        if args.splits:
            man, differ, n = splits_manifest(plan, dirs)
            log.info("%d test frames: cached boxes and ignore flags equal every dump's", n)
            if differ:
                log.warning("splits.json left as committed: the manifest now differs in %s", differ)
                return 1
            write_json(args.out / "splits.json", man)
            log.info("splits.json unchanged but its provenance")
    except (DeeperRadarError, OSError, ValueError, KeyError) as err:
        log.error("receiver_rederive: error: %s", err)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
