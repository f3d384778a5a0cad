"""Confidence intervals over scenes: a benchmark's samples come in groups (several samples of one scene are
not independent), so the bootstrap resamples whole scenes.

:func:`scene_bootstrap` gives the mean of the per-scene means with its percentile interval;
:func:`paired_relative_bootstrap` the relative change ``(b - a) / a`` of two systems evaluated on the same
samples, resampling the same scenes for both (paired); :func:`paired_relative_by_group` the same within
each group of scenes (e.g. each scene type).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

__all__ = [
    "scene_means",
    "scene_bootstrap",
    "paired_relative_bootstrap",
    "paired_relative_by_group",
    "excludes_zero",
]


def scene_means(values: Sequence[float], scenes: Sequence[str]) -> tuple[list[str], np.ndarray]:
    """Per-scene means of ``values`` (NaN ignored; a scene with no finite value is dropped).

    Returns:
        ``(scene names (G,), means (G,))`` in sorted scene order.
    """
    if len(values) != len(scenes):
        raise ValueError(f"scene_means: {len(values)} values but {len(scenes)} scene labels")
    v = np.asarray(values, dtype=np.float64)
    names: list[str] = []
    means: list[float] = []
    for s in sorted(set(scenes)):
        x = v[[i for i, t in enumerate(scenes) if t == s]]
        x = x[np.isfinite(x)]
        if x.size:
            names.append(s)
            means.append(float(x.mean()))
    return names, np.asarray(means, dtype=np.float64)


def _draws(n: int, rounds: int, seed: int) -> np.ndarray:
    return np.random.default_rng(seed).integers(0, n, size=(rounds, n))


def scene_bootstrap(
    values: Sequence[float], scenes: Sequence[str], rounds: int = 2000, level: float = 0.95, seed: int = 0
) -> dict[str, float]:
    """Mean over scenes of the per-scene means and its ``level`` percentile bootstrap interval.

    Args:
        values, scenes: one value (NaN allowed) and its scene label per sample (N,).
        rounds: bootstrap resamples of the scenes.

    Returns:
        ``mean``, ``lo``, ``hi`` (NaN without any finite value), ``scenes`` (G) and ``samples`` (finite N).
    """
    names, m = scene_means(values, scenes)
    finite = int(np.isfinite(np.asarray(values, dtype=np.float64)).sum())
    if m.size == 0:
        return {"mean": float("nan"), "lo": float("nan"), "hi": float("nan"), "scenes": 0, "samples": 0}
    boot = m[_draws(m.size, rounds, seed)].mean(axis=1)
    a = (1.0 - level) / 2.0
    return {
        "mean": float(m.mean()),
        "lo": float(np.quantile(boot, a)),
        "hi": float(np.quantile(boot, 1 - a)),
        "scenes": len(names),
        "samples": finite,
    }


def paired_relative_bootstrap(
    base: Sequence[float],
    other: Sequence[float],
    scenes: Sequence[str],
    rounds: int = 2000,
    level: float = 0.95,
    seed: int = 0,
    min_base: float = 0.0,
) -> dict[str, float]:
    """Relative change ``(mean(other) - mean(base)) / mean(base)`` (a fraction) of two systems scored on
    the same samples, with a paired scene bootstrap interval (each resample draws the same scenes for
    both). Only scenes where both have a finite mean take part. Where ``|mean(base)| <= min_base`` the
    change is undefined (NaN), and such resamples are left out: a relative change of a near-zero score
    (a camera AUC of 1e-4) is noise, not a measurement.

    Returns:
        ``mean``, ``lo``, ``hi`` (fractions; NaN where undefined) and ``scenes`` (G).
    """
    if not (len(base) == len(other) == len(scenes)):
        raise ValueError("paired_relative_bootstrap: base, other and scenes must have one entry per sample")
    nb, mb = scene_means(base, scenes)
    no, mo = scene_means(other, scenes)
    common = sorted(set(nb) & set(no))
    if not common:
        return {"mean": float("nan"), "lo": float("nan"), "hi": float("nan"), "scenes": 0}
    b = np.asarray([mb[nb.index(s)] for s in common])
    o = np.asarray([mo[no.index(s)] for s in common])
    if abs(b.mean()) <= min_base:  # no relative change of a zero (or near-zero) mean
        return {"mean": float("nan"), "lo": float("nan"), "hi": float("nan"), "scenes": len(common)}
    idx = _draws(len(common), rounds, seed)
    bm = b[idx].mean(axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        rel = (o[idx].mean(axis=1) - bm) / bm
    rel = rel[np.isfinite(rel) & (np.abs(bm) > min_base)]  # resamples of (near-)zero-mean scenes: none
    a = (1.0 - level) / 2.0
    lo, hi = (
        (float(np.quantile(rel, a)), float(np.quantile(rel, 1 - a))) if rel.size else (math.nan, math.nan)
    )
    return {"mean": float((o.mean() - b.mean()) / b.mean()), "lo": lo, "hi": hi, "scenes": len(common)}


def paired_relative_by_group(
    base: Sequence[float],
    other: Sequence[float],
    scenes: Sequence[str],
    groups: Sequence[str],
    rounds: int = 2000,
    level: float = 0.95,
    seed: int = 0,
    min_base: float = 0.0,
) -> dict[str, dict[str, float]]:
    """:func:`paired_relative_bootstrap` within each group (one label per sample, e.g. the scene type):
    ``{group: {mean, lo, hi, scenes}}`` in sorted group order; each interval resamples that group's scenes.
    """
    if len(groups) != len(scenes):
        raise ValueError(f"paired_relative_by_group: {len(groups)} group labels but {len(scenes)} samples")
    out: dict[str, dict[str, float]] = {}
    for g in sorted(set(groups)):
        idx = [i for i, t in enumerate(groups) if t == g]
        out[g] = paired_relative_bootstrap(
            [base[i] for i in idx], [other[i] for i in idx], [scenes[i] for i in idx], rounds, level, seed,
            min_base,
        )
    return out


def excludes_zero(interval: dict[str, float]) -> bool:
    """Whether an interval (``lo``, ``hi``) lies wholly on one side of zero (NaN: no)."""
    return math.isfinite(interval["lo"]) and (interval["lo"] > 0 or interval["hi"] < 0)
