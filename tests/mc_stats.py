"""Batch-means Monte Carlo comparison: analytic value vs MC estimate with standard errors."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np


def batch_statistics(
    samples: dict[str, np.ndarray], statistic: Callable[[dict[str, np.ndarray]], np.ndarray],
    batches: int = 20,
) -> tuple[np.ndarray, np.ndarray]:
    """Estimate ``statistic`` on all samples and its standard error from ``batches`` batch means.

    ``samples`` maps names to arrays whose first axis is the sample axis.
    """
    n = next(iter(samples.values())).shape[0]
    edges = np.linspace(0, n, batches + 1).astype(int)
    per_batch = np.stack([
        statistic({k: v[edges[i]:edges[i + 1]] for k, v in samples.items()})
        for i in range(batches)
    ])
    estimate = per_batch.mean(axis=0)
    standard_error = per_batch.std(axis=0, ddof=1) / np.sqrt(batches)
    return estimate, standard_error


def assert_mc_agrees(name: str, analytic, estimate, standard_error, max_z: float = 5.0,
                     floor: float = 1e-12) -> float:
    """Fail unless every entry is within ``max_z`` standard errors; returns the largest |z|.

    ``floor`` absorbs entries that are exactly determined (zero SE, e.g. structural zeros).
    With 20-50 compared entries, |z| up to ~3.5 is ordinary; 5 is the failure threshold.
    """
    analytic = np.asarray(analytic, dtype=float)
    diff = np.abs(analytic - estimate)
    z = diff / (standard_error + floor)
    worst = float(z.max())
    rel = float(np.linalg.norm(analytic - estimate) / max(np.linalg.norm(estimate), floor))
    print(f"{name}: max|z| = {worst:.2f}, rel err = {rel:.2e}")
    assert worst < max_z, f"{name}: analytic differs from MC by {worst:.1f} SE (rel {rel:.2e})"
    return worst


def sample_gaussian(rng: np.random.Generator, mu: np.ndarray, S: np.ndarray, n: int):
    """Samples of ``N(mu, S)`` for PSD (possibly singular) ``S`` via an eigendecomposition."""
    w, U = np.linalg.eigh(S)
    root = U * np.sqrt(np.clip(w, 0.0, None))
    return mu + rng.standard_normal((n, len(mu))) @ root.T


def mc_cov(a: np.ndarray, b: np.ndarray | None = None) -> np.ndarray:
    b = a if b is None else b
    return (a - a.mean(0)).T @ (b - b.mean(0)) / (len(a) - 1)
