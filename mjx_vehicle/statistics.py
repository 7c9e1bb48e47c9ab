"""Paired statistics of a controller against a baseline: the ratio of their mean errors over the
pairs where neither run was lost, and a seeded bootstrap interval over conditions × training seeds.

A *pair* is a run of the controller (at condition c, from training seed t) and the baseline's run
at the same condition c. Lost runs (:func:`mjx_vehicle.metrics.lost`) are counted apart and never
enter a mean; where the baseline was lost in more than half the conditions there is no ratio.
"""

from __future__ import annotations

import numpy as np

RESAMPLES = 2000
"""Bootstrap resamples of one interval."""

LEVEL = 0.95
"""The interval's coverage (percentile bootstrap)."""


def ratio_of_means(errors: np.ndarray, baseline: np.ndarray, valid: np.ndarray) -> float | None:
    """Σ errors / Σ baseline over the ``valid`` pairs — the mean of the controller's errors over
    the mean of the baseline's on the same pairs (``errors``, ``valid`` ``[C, T]``, ``baseline``
    ``[C]``); None without a valid pair or with a zero baseline."""
    num = float(np.where(valid, errors, 0.0).sum())
    den = float(np.where(valid, baseline[:, None], 0.0).sum())
    return num / den if valid.any() and den > 0 else None


def bootstrap_interval(
    errors: np.ndarray,
    baseline: np.ndarray,
    valid: np.ndarray,
    resamples: int = RESAMPLES,
    level: float = LEVEL,
    seed: int = 0,
) -> tuple[float, float] | None:
    """The percentile interval of :func:`ratio_of_means` under a two-way bootstrap: each resample
    draws the C conditions and, independently, the T training seeds with replacement, and takes
    the valid pairs of their product (a condition's baseline run is shared by its T pairs, so
    conditions are resampled whole). Seeded: the same arrays give the same interval. None without
    a valid pair."""
    if not valid.any():
        return None
    n_c, n_t = valid.shape
    rng = np.random.default_rng(seed)
    wc = _counts(rng.integers(0, n_c, size=(resamples, n_c)), n_c)  # [R, C]: how often each condition
    wt = _counts(rng.integers(0, n_t, size=(resamples, n_t)), n_t)  # [R, T]
    num = np.einsum("rc,ct,rt->r", wc, np.where(valid, errors, 0.0), wt)
    den = np.einsum("rc,ct,rt->r", wc, np.where(valid, baseline[:, None], 0.0), wt)
    ratios = num[den > 0] / den[den > 0]
    tail = 100.0 * (1.0 - level) / 2.0
    low, high = np.percentile(ratios, [tail, 100.0 - tail])
    return float(low), float(high)


def _counts(draws: np.ndarray, n: int) -> np.ndarray:
    """``[R, n]``: how many times each index appears in each row of ``draws`` ``[R, k]``."""
    out = np.zeros((len(draws), n))
    np.add.at(out, (np.arange(len(draws))[:, None], draws), 1.0)
    return out


def paired_comparison(
    errors: np.ndarray,
    lost: np.ndarray,
    baseline: np.ndarray,
    baseline_lost: np.ndarray,
    resamples: int = RESAMPLES,
    seed: int = 0,
) -> dict:
    """A controller against a baseline over C conditions and T training seeds.

    Args:
        errors: ``[C, T]`` the controller's error (m) at condition c from training seed t; NaN
            where it has no run there.
        lost: ``[C, T]`` whether that run was lost.
        baseline: ``[C]`` the baseline's error at condition c (each condition has its run).
        baseline_lost: ``[C]`` whether the baseline's run was lost.

    Returns:
        ``pairs`` (the controller's runs), ``conditions`` (C), ``n`` (pairs where neither run was
        lost), ``lost`` (the controller's lost runs), ``baseline_lost`` (the baseline's lost
        conditions), ``ratio`` (:func:`ratio_of_means`) and ``ci`` (:func:`bootstrap_interval`,
        ``[low, high]``) — both None where the baseline was lost in more than half the conditions.
    """
    errors, baseline = np.asarray(errors, float), np.asarray(baseline, float)
    lost, baseline_lost = np.asarray(lost, bool), np.asarray(baseline_lost, bool)
    ran = np.isfinite(errors) | lost
    valid = ran & ~lost & ~baseline_lost[:, None] & np.isfinite(baseline)[:, None]
    out = {
        "pairs": int(ran.sum()),
        "conditions": len(baseline),
        "n": int(valid.sum()),
        "lost": int((ran & lost).sum()),
        "baseline_lost": int(baseline_lost.sum()),
        "ratio": None,
        "ci": None,
    }
    if 2 * out["baseline_lost"] > out["conditions"]:
        return out
    out["ratio"] = ratio_of_means(errors, baseline, valid)
    ci = bootstrap_interval(errors, baseline, valid, resamples, seed=seed)
    out["ci"] = list(ci) if ci is not None else None
    return out


def verdict(ci: list | tuple | None) -> str:
    """``"better"`` where the interval lies below 1, ``"worse"`` where above, else
    ``"undecided"`` (it contains 1, or there is none)."""
    if ci is None:
        return "undecided"
    return "better" if ci[1] < 1.0 else "worse" if ci[0] > 1.0 else "undecided"
