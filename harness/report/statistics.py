"""The statistics of runs and of the report, as pure functions of the raw arrays (so a reader can
recompute them from ``<report>/data/*.npz``): the evaluation summaries a run records,
per-timestep bands, rank-sum z-scores, learning episodes, gains."""

from __future__ import annotations

from typing import Any

import numpy as np
from scipy import stats

BALANCED_COST = 0.2  # a mean cost over t = T/2 .. T below this counts as balanced


def second_half(costs: np.ndarray) -> np.ndarray:
    """The rows ``t = T/2 .. T`` of ``costs (..., T+1)`` (``t = 30 .. 60`` for ``T = 60``, the
    window of the paper's statistics), as the last axis."""
    steps = costs.shape[-1] - 1
    return costs[..., steps // 2:]


def finite_or_none(value: float) -> float | None:
    """``value``, or None where it is not finite (JSON has no NaN)."""
    return float(value) if np.isfinite(value) else None


def cost_summary(costs: np.ndarray) -> dict[str, float | None]:
    return {"total": finite_or_none(np.sum(costs)),
            "mean_second_half": finite_or_none(np.mean(second_half(costs)))}


def evaluation_summary(costs: np.ndarray) -> dict[str, Any]:
    """Summary of ``costs (n, T+1)``: the mean cost over ``t = T/2 .. T`` and the totals.

    ``balanced_fraction``: the executions whose mean cost over that window is below
    :data:`BALANCED_COST` (the hanging pole costs 0.72, a pole swinging through the top about
    0.5).
    """
    window = second_half(costs).mean(axis=1)
    totals = costs.sum(axis=1)
    return {
        "executions": int(costs.shape[0]),
        "mean_second_half": float(window.mean()),
        "median_second_half": float(np.median(window)),
        "total_mean": float(totals.mean()),
        "total_sd": float(totals.std(ddof=1)) if costs.shape[0] > 1 else 0.0,
        "balanced_fraction": float(np.mean(window < BALANCED_COST)),
    }


def mean_sd(values: np.ndarray, axis: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Mean and sample standard deviation (``ddof=1``; 0 for a single value) along ``axis``."""
    values = np.asarray(values, dtype=float)
    mean = values.mean(axis=axis)
    if values.shape[axis] < 2:
        return mean, np.zeros_like(mean)
    return mean, values.std(axis=axis, ddof=1)


def window_start(steps: int) -> int:
    """The first row ``T/2`` of the window ``t = T/2 .. T`` for ``T = steps``."""
    return steps - second_half(np.zeros(steps + 1)).shape[-1] + 1


def execution_summary(costs: np.ndarray) -> dict[str, float]:
    """Of ``costs (n, T+1)``: the loss (total) mean and sd over executions, the mean cost over
    ``t = T/2 .. T`` and the fraction of executions whose window mean is below 0.2."""
    costs = np.asarray(costs, dtype=float)
    totals = costs.sum(axis=1)
    window = second_half(costs).mean(axis=1)
    total_mean, total_sd = mean_sd(totals)
    return {"total_mean": float(total_mean), "total_sd": float(total_sd),
            "window_mean": float(window.mean()),
            "balanced_fraction": float(np.mean(window < BALANCED_COST))}


def ranksum_z(other: np.ndarray, filtered: np.ndarray) -> np.ndarray:
    """Wilcoxon rank-sum z-score per timestep, ``(T+1,)``, of ``other (n, T+1)`` against
    ``filtered (m, T+1)``: positive where filtered-pilco's costs are lower."""
    other, filtered = np.asarray(other, dtype=float), np.asarray(filtered, dtype=float)
    return np.array([stats.ranksums(other[:, t], filtered[:, t]).statistic
                     for t in range(other.shape[1])])


def window_minimum(values: np.ndarray) -> float:
    """The minimum of ``values (T+1,)`` over ``t = T/2 .. T``."""
    return float(np.min(second_half(np.asarray(values, dtype=float))))


def first_below(episodes: np.ndarray, window_means: np.ndarray,
                threshold: float = BALANCED_COST) -> int | None:
    """The first of ``episodes (E,)`` whose ``window_means (E,)`` is below ``threshold``."""
    below = np.flatnonzero(np.asarray(window_means, dtype=float) < threshold)
    return int(np.asarray(episodes)[below[0]]) if below.size else None


def policy_gain(policy: Any, goal: np.ndarray, index: int = 1) -> float:
    """``d u / d x_index`` (N per unit of the state, N/rad for the pole angle) of the
    deterministic policy ``algorithms.core.policy_action`` at ``goal (D,)``, by ``jax.grad``."""
    import jax
    import jax.numpy as jnp

    from algorithms.core import policy_action

    goal = jnp.asarray(goal, dtype=jnp.float64)

    def action(value: jax.Array) -> jax.Array:
        return policy_action(policy, goal.at[index].set(value))[0]

    return float(jax.grad(action)(goal[index]))


def window_means(costs: np.ndarray) -> np.ndarray:
    """``(n,)`` each execution's mean cost over ``t = T/2 .. T`` of ``costs (n, T+1)``."""
    return second_half(np.asarray(costs, dtype=float)).mean(axis=1)


def paired_window_test(other: np.ndarray, filtered: np.ndarray) -> dict[str, float]:
    """The pre-specified test of one comparison: the Wilcoxon signed-rank test
    (``scipy.stats.wilcoxon``, two-sided) of each execution's window mean cost, ``other``
    against ``filtered`` (both ``(n, T+1)``), paired by execution: the methods were executed in
    the same ``n`` environments (initial states and camera noise). Returns the median of the
    paired differences (positive: Filtered PILCO's costs lower), the statistic and ``p``
    (NaN where every difference is zero)."""
    difference = window_means(other) - window_means(filtered)
    if not np.any(difference != 0):
        return {"median_difference": 0.0, "statistic": float("nan"), "pvalue": float("nan")}
    result = stats.wilcoxon(window_means(other), window_means(filtered))
    return {"median_difference": float(np.median(difference)),
            "statistic": float(result.statistic), "pvalue": float(result.pvalue)}


def holm_adjusted(pvalues: Any) -> np.ndarray:
    """Holm's step-down adjustment of a family of p-values
    (``statsmodels.stats.multitest.multipletests``); NaN entries stay NaN and are left out of
    the family."""
    from statsmodels.stats.multitest import multipletests

    pvalues = np.asarray(pvalues, dtype=float)
    adjusted = np.full_like(pvalues, np.nan)
    finite = np.isfinite(pvalues)
    if finite.any():
        adjusted[finite] = multipletests(pvalues[finite], alpha=0.05, method="holm")[1]
    return adjusted


def success_interval(successes: int, trials: int) -> tuple[float, float]:
    """95 % Clopper-Pearson interval of a success rate (``scipy.stats.binomtest``)."""
    if trials == 0:
        return (float("nan"), float("nan"))
    interval = stats.binomtest(int(successes), int(trials)).proportion_ci(0.95, method="exact")
    return (float(interval.low), float(interval.high))


def bootstrap_mean_interval(values: np.ndarray, seed: int = 0) -> tuple[float, float]:
    """95 % percentile-bootstrap interval of the mean of ``values (S,)``
    (``scipy.stats.bootstrap``, 9999 resamples, seeded); NaN for fewer than 2 values."""
    return _bootstrap_interval(values, np.mean, seed)


def interquartile_mean(values: np.ndarray, axis: int | None = None) -> np.ndarray | float:
    """The mean of the middle 50 % of ``values`` (``scipy.stats.trim_mean(values, 0.25)``):
    the aggregate ``rliable`` recommends over seeds (Agarwal et al. 2021), robust to a few
    outlying runs and less noisy than the median. rliable itself is not a dependency: its
    pinned ``arch < 8`` does not import with pandas 3, and for one task its IQM and
    stratified bootstrap are this and :func:`bootstrap_iqm_interval`."""
    return stats.trim_mean(np.asarray(values, dtype=float), 0.25, axis=axis)


def bootstrap_iqm_interval(values: np.ndarray, seed: int = 0) -> tuple[float, float]:
    """95 % percentile-bootstrap interval of the :func:`interquartile_mean` of ``values (S,)``
    over its runs (``scipy.stats.bootstrap``, 9999 resamples, seeded)."""
    return _bootstrap_interval(values, interquartile_mean, seed)


def _bootstrap_interval(values: np.ndarray, statistic, seed: int) -> tuple[float, float]:
    values = np.asarray(values, dtype=float)
    if values.size < 2 or np.all(values == values[0]):
        return (float("nan"), float("nan")) if values.size < 2 else (float(values[0]),) * 2
    result = stats.bootstrap((values,), statistic, confidence_level=0.95, n_resamples=9999,
                             method="percentile", rng=np.random.default_rng(seed))
    return (float(result.confidence_interval.low), float(result.confidence_interval.high))


def mean_interval(values: np.ndarray) -> tuple[float, float]:
    """95 % Student-t interval of the mean of ``values (S,)``
    (``scipy.stats.ttest_1samp(...).confidence_interval``): for a handful of independent
    repeats, such as the common-data-set experiment's data sets; NaN for fewer than 2 values,
    the value itself where all are equal."""
    values = np.asarray(values, dtype=float)
    if values.size < 2:
        return (float("nan"), float("nan"))
    if np.all(values == values[0]):
        return (float(values[0]), float(values[0]))
    interval = stats.ttest_1samp(values, 0.0).confidence_interval(0.95)
    return (float(interval.low), float(interval.high))
