"""Shared helpers of the belief tests: random GP problems and batch-means Monte Carlo checks.

Random problems follow SPEC §10's test problem: ``D = 4`` states, ``F = 1`` action (``d = 5``),
``E = D`` outputs, ``N = 30`` data (FITC: ``N = 40`` data, ``M = 10`` inducing inputs), ARD
length-scales in [0.8, 2.5], signal variances in [0.3, 1.5], noise variances in [0.005, 0.05]
and a random linear mean. Targets are drawn from that GP prior, so the posterior is typical.

Monte Carlo estimates carry a standard error from ``B`` batch means: the statistic (mean,
covariance, ...) is computed on each of ``B`` equal batches, the estimate is the average of the
batch values and its SE is their standard deviation over ``sqrt(B)``.
"""

from __future__ import annotations

from dataclasses import dataclass

import jax
import numpy as np

import algorithms.core as core

D, F = 4, 1
d = D + F
E = D
N_EXACT = 30
N_FITC, M_FITC = 40, 10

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


# ------------------------------------------------------------------------------------------------
# Random problems
# ------------------------------------------------------------------------------------------------


def random_spd(rng: np.random.Generator, n: int, scale: float) -> np.ndarray:
    """A random SPD ``(n, n)`` matrix with mean variance ``scale`` and random correlations."""
    G = rng.normal(size=(n, n))
    A = G @ G.T / n + 0.2 * np.eye(n)
    A *= scale / np.mean(np.diag(A))
    return 0.5 * (A + A.T)


def block_state(V_state: np.ndarray, F_: int = F) -> np.ndarray:
    """``blkdiag(V_state, 0_F)``: a belief covariance with a zero action block."""
    n = V_state.shape[0]
    V = np.zeros((n + F_, n + F_))
    V[:n, :n] = V_state
    return V


def _hyperparameters(rng: np.random.Generator):
    lengthscales = rng.uniform(0.8, 2.5, size=(E, d))
    signal_var = rng.uniform(0.3, 1.5, size=E)
    noise_var = rng.uniform(0.005, 0.05, size=E)
    phi = rng.normal(scale=0.4, size=(E, d))
    b = rng.normal(scale=0.3, size=E)
    return lengthscales, signal_var, noise_var, phi, b


def _prior_targets(rng, X, lengthscales, signal_var, noise_var, phi, b) -> np.ndarray:
    """Targets ``(N, E)`` drawn from the GP prior with the linear mean, plus noise."""
    n = X.shape[0]
    Y = X @ phi.T + b
    for a in range(E):
        diff = (X[:, None, :] - X[None, :, :]) / lengthscales[a]
        K = signal_var[a] * np.exp(-0.5 * np.sum(diff**2, axis=-1)) + noise_var[a] * np.eye(n)
        Y[:, a] += np.linalg.cholesky(K + 1e-10 * np.eye(n)) @ rng.normal(size=n)
    return Y


def random_gp(seed: int, fitc: bool = False) -> core.GPModel:
    """A random SE-ARD GP (``d = 5`` inputs, ``E = 4`` outputs) with a linear mean."""
    rng = np.random.default_rng(seed)
    hyp = _hyperparameters(rng)
    n = N_FITC if fitc else N_EXACT
    X = rng.normal(size=(n, d))
    Y = _prior_targets(rng, X, *hyp)
    if fitc:
        Xu = X[rng.choice(n, M_FITC, replace=False)] + 0.1 * rng.normal(size=(M_FITC, d))
        return core.gp_fitc(X, Y, Xu, *hyp)
    return core.gp_exact(X, Y, *hyp)


# ------------------------------------------------------------------------------------------------
# Sampling
# ------------------------------------------------------------------------------------------------


def psd_sqrt(S: np.ndarray) -> np.ndarray:
    """``L`` with ``L L^T = S`` for a PSD (possibly singular) ``S``, via ``eigh``."""
    w, U = np.linalg.eigh(0.5 * (S + S.T))
    return U * np.sqrt(np.clip(w, 0.0, None))


def sample_gaussian(rng: np.random.Generator, mean: np.ndarray, cov: np.ndarray, n: int):
    """``n`` draws ``(n, k)`` of ``N(mean, cov)``; ``mean`` may be ``(k,)`` or ``(n, k)``."""
    L = psd_sqrt(cov)
    return mean + rng.standard_normal((n, cov.shape[0])) @ L.T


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


# ------------------------------------------------------------------------------------------------
# Batch-means estimates and the comparison criterion
# ------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Estimate:
    """A Monte Carlo estimate with its batch-means standard error (same shape)."""

    value: np.ndarray
    se: np.ndarray


def _batches(x: np.ndarray, num_batches: int) -> np.ndarray:
    n = x.shape[0]
    if n % num_batches:
        raise ValueError(f"{n} samples do not split into {num_batches} equal batches")
    return x.reshape(num_batches, n // num_batches, *x.shape[1:])


def _from_batch_stats(stats: np.ndarray) -> Estimate:
    return Estimate(stats.mean(axis=0), stats.std(axis=0, ddof=1) / np.sqrt(stats.shape[0]))


def mc_mean(x: np.ndarray, num_batches: int = NUM_BATCHES) -> Estimate:
    """Mean of ``x (n, ...)`` over its first axis."""
    return _from_batch_stats(_batches(x, num_batches).mean(axis=1))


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
    xb = _batches(x, num_batches)
    yb = xb if y is None else _batches(y, num_batches)
    xc = xb - xb.mean(axis=1, keepdims=True)
    yc = yb - yb.mean(axis=1, keepdims=True)
    stats = np.einsum("bnp,bnq->bpq", xc, yc) / (xb.shape[1] - 1)
    if symmetric:
        stats = 0.5 * (stats + np.swapaxes(stats, 1, 2))
    return _from_batch_stats(stats)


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
