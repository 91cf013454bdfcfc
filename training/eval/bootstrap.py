"""How sure an AP is: a bootstrap over the test frames, alone or paired with a second detector.

The test frames are drawn with replacement, ``n_resamples`` times; each draw counts every
frame as often as it was drawn (its ground truth and its matched predictions; the matching
within a frame does not change) and recomputes the AP. The spread of those APs is the
uncertainty that comes from which frames the test split happens to hold. For two detectors
on the same frames (``baseline``), every draw takes the same frames for both, so the paired
difference ``AP - AP_baseline`` cancels what the frames share, as per-seed pairing does for
training runs.

Reported per AP key: the AP itself, the mean and standard deviation of the resampled APs
and their 2.5 / 97.5 percentiles (``ci95``); for a pair also ``diff``, its spread, interval
and ``p_not_better`` (the fraction of draws where the detector does not beat the baseline).
Draws with no ground truth in a band (AP undefined) are left out and counted (``n_undefined``).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
import numpy.typing as npt

from deeperradar.hwconfig.errors import ConfigError, DataError
from deeperradar.training.eval.ap import Matches, match_frames


def _spread(values: list[float]) -> dict[str, Any]:
    if not values:
        return {"mean": None, "std": None, "ci95": None}
    a = np.asarray(values)  # (B,)
    lo, hi = np.percentile(a, [2.5, 97.5])
    std = float(a.std(ddof=1)) if len(a) > 1 else 0.0
    return {"mean": float(a.mean()), "std": std, "ci95": [float(lo), float(hi)]}


def resample_counts(n_frames: int, n_resamples: int, seed: int) -> npt.NDArray[np.int64]:
    """How often each of ``n_frames`` frames is drawn in each resample, (B, F) integers."""
    rng = np.random.default_rng(seed)
    draws = rng.integers(0, n_frames, size=(n_resamples, n_frames))  # (B, F) frame indices
    counts = np.zeros((n_resamples, n_frames), dtype=np.int64)  # (B, F)
    np.add.at(counts, (np.arange(n_resamples)[:, None], draws), 1)
    return counts


def bootstrap_ap(
    preds: Sequence[npt.ArrayLike],
    gts: Sequence[npt.ArrayLike],
    iou: float = 0.5,
    protocol: str = "coco",
    n_resamples: int = 200,
    seed: int = 0,
    baseline: Sequence[npt.ArrayLike] | None = None,
    min_score: float | None = None,
    ignore: Sequence[npt.ArrayLike] | None = None,
    ignored: str = "dontcare",
) -> dict[str, Any]:
    """Bootstrap spread of every AP of :func:`~deeperradar.training.eval.ap.evaluate`, and of
    the paired difference to ``baseline`` (predictions of another detector, same frames);
    ``ignore`` / ``ignored`` as there."""
    if isinstance(n_resamples, bool) or not isinstance(n_resamples, int) or n_resamples < 2:
        raise ConfigError(f"n_resamples must be an integer >= 2, got {n_resamples!r}")
    if len(gts) == 0:
        raise DataError("a bootstrap needs at least one frame")
    if baseline is not None and len(baseline) != len(gts):
        raise DataError(
            f"baseline needs one prediction array per frame: {len(baseline)} for {len(gts)}"
        )
    ours = _ranked(match_frames(preds, gts, iou, protocol, min_score, ignore, ignored))
    theirs = (
        None
        if baseline is None
        else _ranked(match_frames(baseline, gts, iou, protocol, min_score, ignore, ignored))
    )
    counts = resample_counts(len(gts), n_resamples, seed)  # (B, F)
    result: dict[str, Any] = {
        "protocol": protocol,
        "iou": float(iou),
        "n_frames": len(gts),
        "n_resamples": n_resamples,
        "seed": seed,
    }
    for key, m in ours.items():
        result[key] = _one_key(m, None if theirs is None else theirs[key], counts)
    return result


def _ranked(matches: dict[str, Matches]) -> dict[str, Matches]:
    """The same matches with predictions in rank order, so each draw's stable sort of the
    scores meets sorted input (one linear pass) and ranks exactly as ``evaluate`` does."""
    out = {}
    for key, m in matches.items():
        order = np.argsort(-m.score, kind="stable")  # (D,)
        out[key] = Matches(m.frame[order], m.score[order], m.tp[order], m.n_gt, m.used)
    return out


def _draw_aps(m: Matches, counts: npt.NDArray[np.int64]) -> npt.NDArray[np.float64]:
    """AP of each draw (B,), NaN where a draw holds no ground truth in the band."""
    aps = [m.curve(fw).ap for fw in counts]
    return np.array([np.nan if a is None else a for a in aps], dtype=np.float64)


def _one_key(m: Matches, base: Matches | None, counts: npt.NDArray[np.int64]) -> dict[str, Any]:
    entry: dict[str, Any] = {"ap": m.curve().ap}
    aps = _draw_aps(m, counts)  # (B,)
    # Under "echofusion" each detector keeps its own frames, so a draw can leave the
    # baseline without ground truth where this one has some: such draws are left out.
    defined = ~np.isnan(aps)
    if base is not None:
        base_aps = _draw_aps(base, counts)  # (B,)
        defined &= ~np.isnan(base_aps)
    entry.update(_spread(aps[defined].tolist()))
    entry["n_undefined"] = int((~defined).sum())
    if base is not None:
        ap_base = base.curve().ap
        entry["ap_baseline"] = ap_base
        point = None if entry["ap"] is None or ap_base is None else entry["ap"] - ap_base
        diffs = (aps - base_aps)[defined]  # (B',)
        entry["diff"] = {
            "point": point,
            **_spread(diffs.tolist()),
            "p_not_better": float(np.mean(diffs <= 0.0)) if diffs.size else None,
        }
    return entry


# --------------------------------------------------------------------------- seeds x frames
# The runs of an experiment are scored on one test set and trained from several seeds; an
# interval for "method A vs method B" must hold both sources of chance. Each draw resamples
# the frames (one draw shared by every run, as the test set is one) and the seeds (paired:
# seed s of A goes with seed s of B), and recomputes every run's AP on the drawn frames.
Z_975, Z_80 = 1.959964, 0.841621  # normal quantiles: two-sided 5 % test, 80 % power


def frame_draw_aps(
    preds: Sequence[npt.ArrayLike],
    gts: Sequence[npt.ArrayLike],
    counts: npt.NDArray[np.int64],
    keys: Sequence[str] = ("ap3d",),
    iou: float = 0.5,
    protocol: str = "coco",
    min_score: float | None = None,
    ignore: Sequence[npt.ArrayLike] | None = None,
    ignored: str = "dontcare",
) -> dict[str, tuple[float | None, npt.NDArray[np.float64]]]:
    """Per AP key: the AP on all frames and the APs (B,) on the frame draws ``counts`` (B, F)
    (NaN where a draw holds no ground truth in the band); ``ignore`` / ``ignored`` as in
    ``ap.evaluate``."""
    if counts.ndim != 2 or counts.shape[1] != len(gts):
        raise DataError(f"counts must be (B, {len(gts)}) frame counts, got {counts.shape}")
    matches = _ranked(match_frames(preds, gts, iou, protocol, min_score, ignore, ignored))
    missing = [k for k in keys if k not in matches]
    if missing:
        raise ConfigError(f"unknown AP keys {missing}; known: {sorted(matches)}")
    return {k: (matches[k].curve().ap, _draw_aps(matches[k], counts)) for k in keys}


def seeds_frames_interval(
    point_a: Sequence[float],
    draws_a: npt.ArrayLike,
    point_b: Sequence[float] | None = None,
    draws_b: npt.ArrayLike | None = None,
    seed: int = 0,
) -> dict[str, Any]:
    """Mean over seeds of AP_a (or of AP_a - AP_b, paired by seed) with its bootstrap spread.

    ``point_*`` (S,) are the APs of S seeds on all test frames, ``draws_*`` (S, B) their APs on
    B frame draws (the same draws for every run). Draw j also resamples the S seeds with
    replacement. Returns ``point``, ``mean``/``std``/``ci95`` of the draws, ``ci90`` (for an
    equivalence test), ``p_not_better`` (share of draws <= 0), ``mde80`` (the smallest true
    difference a two-sided 5 % test would detect with 80 % power: (z_.975 + z_.80) * std),
    ``n_seeds`` and ``n_draws``."""
    pa = np.asarray(point_a, dtype=np.float64)  # (S,)
    da = np.asarray(draws_a, dtype=np.float64)  # (S, B)
    if pa.ndim != 1 or da.ndim != 2 or da.shape[0] != pa.size or pa.size == 0:
        raise DataError(f"need S point values and (S, B) draws, got {pa.shape} and {da.shape}")
    if (point_b is None) != (draws_b is None):
        raise ConfigError("give both point_b and draws_b, or neither")
    if point_b is not None and draws_b is not None:
        pb = np.asarray(point_b, dtype=np.float64)
        db = np.asarray(draws_b, dtype=np.float64)
        if pb.shape != pa.shape or db.shape != da.shape:
            raise DataError(f"paired runs need equal shapes, got {pb.shape}/{db.shape}")
        pa, da = pa - pb, da - db
    s, b = da.shape
    pick = np.random.default_rng([seed, 1879]).integers(0, s, size=(b, s))  # (B, S) seeds
    values = np.nanmean(da[pick, np.arange(b)[:, None]], axis=1)  # (B,) seed mean per draw
    values = values[~np.isnan(values)]
    if values.size < 2:
        raise DataError("fewer than 2 defined bootstrap draws")
    lo90, hi90 = np.percentile(values, [5.0, 95.0])
    spread = _spread(values.tolist())
    return {
        "point": float(pa.mean()),
        **spread,
        "ci90": [float(lo90), float(hi90)],
        "p_not_better": float(np.mean(values <= 0.0)),
        "mde80": float((Z_975 + Z_80) * spread["std"]),
        "n_seeds": int(s),
        "n_draws": int(values.size),
    }


def runs_interval(
    draws: Mapping[str, Mapping[str, tuple[float | None, npt.ArrayLike]]],
    key: str,
    names_a: Sequence[str],
    names_b: Sequence[str] | None = None,
) -> dict[str, Any]:
    """``seeds_frames_interval`` of named runs: ``draws[name][key]`` is a run's
    ``frame_draw_aps`` entry (its AP on all frames, its APs on the shared draws); ``names_a``
    are the seeds of one cell and ``names_b``, paired with them seed by seed, the other's (an
    AP undefined on all frames, a band without ground truth, enters as NaN)."""

    def points(names: Sequence[str]) -> list[float]:
        aps = [draws[n][key][0] for n in names]
        return [np.nan if ap is None else float(ap) for ap in aps]

    da = np.stack([np.asarray(draws[n][key][1]) for n in names_a])  # (S, B)
    if names_b is None:
        return seeds_frames_interval(points(names_a), da)
    db = np.stack([np.asarray(draws[n][key][1]) for n in names_b])  # (S, B)
    return seeds_frames_interval(points(names_a), da, points(names_b), db)


def equivalence(interval: dict[str, Any], margin: float) -> dict[str, Any]:
    """Two one-sided tests at 5 % each: equivalent within +-``margin`` when the 90 % interval
    of the difference lies inside it; ``bound`` is the smallest margin the data support."""
    lo, hi = interval["ci90"]
    bound = float(max(abs(lo), abs(hi)))
    return {"margin": float(margin), "equivalent": bool(bound < margin), "bound": bound}
