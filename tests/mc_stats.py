"""Monte Carlo machinery of the tests: Gaussian sampling, batch-means standard errors and the
comparison of an analytic value with an MC estimate.

Estimates carry a standard error from ``B`` batch means: the statistic (mean, covariance, ...) is
computed on each of ``B`` batches, the estimate is the average of the batch values and its SE is
their standard deviation over ``sqrt(B)`` (:func:`batch_statistics`). The core tests compare
entrywise (:func:`assert_mc_agrees`); the belief tests also bound the Frobenius error
(:func:`compare`).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import jax
import numpy as np

import algorithms.core as core

# Batches for the batch-means standard errors.
NUM_BATCHES = 50
# |z| limit per entry. The SE comes from 50 batch means (a t-statistic with 49 degrees of
# freedom): P(|t_49| > 5) ~ 8e-6 per entry, so over the ~1000 entries of a test module the
# family-wise false-alarm probability is ~1 %; with 16-25 entries per quantity a max |z| of
# 2.5-3.5 is the normal range.
Z_LIMIT = 5.0
# ||analytic - MC||_F <= FROB_FACTOR * ||SE||_F. For independent entry errors the ratio is
# ~ rms(z) ~ 1; only if the entries' errors were fully correlated would it reach |z| (~N(0, 1)).
FROB_FACTOR = 4.0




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


def assert_mc_agrees(name: str, analytic, estimate, standard_error, max_z: float = Z_LIMIT,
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


def assert_transform_moments_agree(name: str, mean, cov, cross, x: np.ndarray, y: np.ndarray
                                   ) -> None:
    """Analytic moments of ``y = g(x)`` against MC of the samples ``x (n, p)``, ``y (n, q)``:
    ``mean = E[y]``, ``cov = Cov[y]`` and ``cross = Cov[x, y]`` (each via
    :func:`assert_mc_agrees`)."""
    samples = {"x": x, "y": y}
    assert_mc_agrees(f"{name} mean", mean, *batch_statistics(samples, lambda s: s["y"].mean(0)))
    assert_mc_agrees(f"{name} cov", cov, *batch_statistics(samples, lambda s: sample_cov(s["y"])))
    assert_mc_agrees(f"{name} cross", cross,
                     *batch_statistics(samples, lambda s: sample_cov(s["x"], s["y"])))


def psd_sqrt(S: np.ndarray) -> np.ndarray:
    """``L`` with ``L L^T = S`` for a PSD (possibly singular) ``S``, via ``eigh``."""
    w, U = np.linalg.eigh(0.5 * (S + S.T))
    return U * np.sqrt(np.clip(w, 0.0, None))


def sample_gaussian(rng: np.random.Generator, mean: np.ndarray, cov: np.ndarray, n: int):
    """``n`` draws ``(n, k)`` of ``N(mean, cov)`` for PSD (possibly singular) ``cov``; ``mean``
    may be ``(k,)`` or ``(n, k)``."""
    return mean + rng.standard_normal((n, cov.shape[0])) @ psd_sqrt(cov).T


def sample_cov(a: np.ndarray, b: np.ndarray | None = None) -> np.ndarray:
    """Sample (cross-)covariance ``(p, q)`` of ``a (n, p)`` and ``b (n, q)`` (``ddof = 1``)."""
    b = a if b is None else b
    return (a - a.mean(0)).T @ (b - b.mean(0)) / (len(a) - 1)


@dataclass(frozen=True)
class Estimate:
    """A Monte Carlo estimate with its batch-means standard error (same shape)."""

    value: np.ndarray
    se: np.ndarray


def _check_equal_batches(n: int, num_batches: int) -> None:
    if n % num_batches:
        raise ValueError(f"{n} samples do not split into {num_batches} equal batches")


def mc_mean(x: np.ndarray, num_batches: int = NUM_BATCHES) -> Estimate:
    """Mean of ``x (n, ...)`` over its first axis."""
    _check_equal_batches(x.shape[0], num_batches)
    return Estimate(*batch_statistics({"x": x}, lambda s: s["x"].mean(axis=0), num_batches))


def mc_cov(
    x: np.ndarray,
    y: np.ndarray | None = None,
    num_batches: int = NUM_BATCHES,
    symmetric: bool = False,
) -> Estimate:
    """(Cross-)covariance ``Cov[x, y]`` of ``x (n, p)`` and ``y (n, q)`` (``y = x`` if None).

    Each batch uses its own mean and ``ddof = 1``. ``symmetric`` symmetrises a cross-covariance
    of two draws of the same quantity (``p = q``) per batch.
    """
    _check_equal_batches(x.shape[0], num_batches)

    def statistic(s):
        value = sample_cov(s["x"], s["y"])
        return 0.5 * (value + value.T) if symmetric else value

    samples = {"x": x, "y": x if y is None else y}
    return Estimate(*batch_statistics(samples, statistic, num_batches))


@dataclass(frozen=True)
class Comparison:
    """Result of comparing an analytic value with an MC estimate."""

    name: str
    max_z: float
    rel_err: float
    rel_se: float
    frob_ratio: float  # ||analytic - MC||_F / ||SE||_F

    @property
    def ok(self) -> bool:
        return self.max_z <= Z_LIMIT and self.frob_ratio <= FROB_FACTOR

    def line(self) -> str:
        return (f"{self.name:<64s} max|z|={self.max_z:6.2f}  rel_err={self.rel_err:.2e}  "
                f"rel_se={self.rel_se:.2e}  |err|/|se|={self.frob_ratio:5.2f}")


def compare(name: str, analytic, estimate: Estimate, scale: float | None = None) -> Comparison:
    """z-scores and relative Frobenius error of ``analytic`` against ``estimate``.

    ``scale`` replaces ``||MC||_F`` as the denominator of the relative errors (for quantities
    whose true value is zero). Entries whose SE is at rounding level (deterministic in the MC,
    e.g. the covariance of a constant) must agree to 1e-12 of the scale, otherwise z is inf.
    """
    analytic = np.asarray(analytic, dtype=np.float64)
    if analytic.shape != estimate.value.shape:
        raise ValueError(f"{name}: shape {analytic.shape} vs MC {estimate.value.shape}")
    diff = analytic - estimate.value
    denom = float(np.linalg.norm(estimate.value)) if scale is None else float(scale)
    denom = max(denom, 1e-300)
    z = np.zeros_like(diff)
    # Entries that are constant in the MC (e.g. the covariance of a fixed belief mean) have an SE
    # of pure rounding error; they are checked deterministically instead.
    random = estimate.se > 1e-12 * max(denom, float(np.max(np.abs(estimate.value))), 1e-300)
    z[random] = np.abs(diff[random]) / estimate.se[random]
    fixed_bad = (~random) & (np.abs(diff) > 1e-12 * max(denom, 1.0))
    z[fixed_bad] = np.inf
    se_norm = float(np.linalg.norm(estimate.se))
    diff_norm = float(np.linalg.norm(diff[random])) if np.any(random) else 0.0
    frob_ratio = diff_norm / se_norm if se_norm > 0 else 0.0
    return Comparison(
        name,
        float(np.max(z)) if z.size else 0.0,
        float(np.linalg.norm(diff)) / denom,
        se_norm / denom,
        frob_ratio,
    )


def check(name: str, analytic, estimate: Estimate, scale: float | None = None) -> Comparison:
    """Print the comparison and return it (collect and assert ``ok`` in the test)."""
    result = compare(name, analytic, estimate, scale)
    print(("  ok   " if result.ok else "  FAIL ") + result.line())
    return result


def check_rejected(name: str, wrong, estimate: Estimate, scale: float | None = None) -> bool:
    """Negative control: True when the same criterion rejects a known-wrong formula."""
    result = compare(name, wrong, estimate, scale)
    print(("  rejected (good) " if not result.ok else "  NOT REJECTED   ") + result.line())
    return not result.ok


def assert_all_ok(results: list[Comparison]) -> None:
    """Fail listing every comparison outside the criterion."""
    bad = [r.line() for r in results if not r.ok]
    assert not bad, "Monte Carlo disagreement:\n" + "\n".join(bad)


_gp_moments_batch = jax.jit(jax.vmap(core.gp_moments, in_axes=(None, 0, None)))

# Jitted core entry points (eager op-by-op dispatch is ~100x slower for these small problems).
gp_moments = jax.jit(core.gp_moments)
gp_moments_hierarchical = jax.jit(core.gp_moments_hierarchical)
belief_update = jax.jit(core.belief_update)
filtered_step_parts = jax.jit(core.filtered_step_parts)
filtered_step = jax.jit(core.filtered_step)


def per_particle_moments(model: core.GPModel, means: np.ndarray, V: np.ndarray, chunk=2000):
    """Exact GP moments at ``N(means[p], V)`` for every particle (vmapped, chunked).

    Returns ``h (n, E)``, ``V(M) (n, E, E)`` and ``C(M) (n, d, E)`` as numpy arrays. The last
    chunk is padded so that one compiled shape serves every call.
    """
    n = means.shape[0]
    out_h, out_V, out_C = [], [], []
    V = np.asarray(V)
    for start in range(0, n, chunk):
        block = means[start:start + chunk]
        pad = chunk - block.shape[0]
        if pad:
            block = np.concatenate([block, np.repeat(block[-1:], pad, axis=0)])
        h, Vm, C = _gp_moments_batch(model, block, V)
        keep = chunk - pad
        out_h.append(np.asarray(h)[:keep])
        out_V.append(np.asarray(Vm)[:keep])
        out_C.append(np.asarray(C)[:keep])
    return np.concatenate(out_h), np.concatenate(out_V), np.concatenate(out_C)


def gp_predict_np(model: core.GPModel, Xs: np.ndarray):
    """``core.gp_predict`` as numpy arrays: mean ``(n, E)`` and latent variance ``(n, E)``."""
    mean, var = core.gp_predict(model, Xs)
    return np.asarray(mean), np.asarray(var)
