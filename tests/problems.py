"""Random test problems for the core (``docs/verification.md``, "Random problems"), drawn afresh
from a seed."""

from __future__ import annotations

import numpy as np

import algorithms.core as core

D, F = 4, 1
d = D + F


def random_spd(rng: np.random.Generator, n: int, scale: float = 1.0) -> np.ndarray:
    """A random SPD matrix with eigenvalues in roughly ``scale * [0.05, 1]``."""
    Q, _ = np.linalg.qr(rng.standard_normal((n, n)))
    eigenvalues = scale * rng.uniform(0.05, 1.0, n)
    return (Q * eigenvalues) @ Q.T


def random_hyperparameters(
    rng: np.random.Generator, E: int = D, inputs: int = d, phi_scale: float = 0.3
):
    """ARD length-scales in [0.8, 2.5], signal variances in [0.3, 1.5], noise in [0.005, 0.05],
    and a random linear mean (slopes with std ``phi_scale``, offsets with std 0.3)."""
    return (
        rng.uniform(0.8, 2.5, (E, inputs)),
        rng.uniform(0.3, 1.5, E),
        rng.uniform(0.005, 0.05, E),
        phi_scale * rng.standard_normal((E, inputs)),
        0.3 * rng.standard_normal(E),
    )


def random_spd_correlated(rng: np.random.Generator, n: int, scale: float) -> np.ndarray:
    """A random SPD ``(n, n)`` matrix with mean variance ``scale`` and random correlations."""
    G = rng.normal(size=(n, n))
    A = G @ G.T / n + 0.2 * np.eye(n)
    A *= scale / np.mean(np.diag(A))
    return 0.5 * (A + A.T)


def block_state(V_state: np.ndarray, num_actions: int = F) -> np.ndarray:
    """``blkdiag(V_state, 0_F)``: a belief covariance with a zero action block."""
    n = V_state.shape[0]
    V = np.zeros((n + num_actions, n + num_actions))
    V[:n, :n] = V_state
    return V


def random_data(rng: np.random.Generator, N: int, E: int = D, inputs: int = d):
    X = rng.standard_normal((N, inputs))
    Y = np.sin(X @ rng.standard_normal((inputs, E))) + 0.1 * rng.standard_normal((N, E))
    return X, Y


def random_gp(seed: int, N: int = 30, linear_mean: bool = True) -> core.GPModel:
    """Exact SE-ARD GP with ``d = 5`` inputs, ``E = 4`` outputs (optionally a linear mean)."""
    rng = np.random.default_rng(seed)
    X, Y = random_data(rng, N)
    ell, sf2, sn2, phi, b = random_hyperparameters(rng)
    if not linear_mean:
        phi, b = None, None
    return core.gp_exact(X, Y, ell, sf2, sn2, phi, b)


def random_fitc(seed: int, N: int = 40, M: int = 10) -> core.GPModel:
    rng = np.random.default_rng(seed)
    X, Y = random_data(rng, N)
    ell, sf2, sn2, phi, b = random_hyperparameters(rng)
    Xu = X[rng.choice(N, M, replace=False)] + 0.1 * rng.standard_normal((M, d))
    return core.gp_fitc(X, Y, Xu, ell, sf2, sn2, phi, b)


def _prior_targets(rng, X, lengthscales, signal_var, noise_var, phi, b) -> np.ndarray:
    """Targets ``(N, E)`` drawn from the GP prior with the linear mean, plus noise."""
    n, E = X.shape[0], phi.shape[0]
    Y = X @ phi.T + b
    for a in range(E):
        diff = (X[:, None, :] - X[None, :, :]) / lengthscales[a]
        K = signal_var[a] * np.exp(-0.5 * np.sum(diff**2, axis=-1)) + noise_var[a] * np.eye(n)
        Y[:, a] += np.linalg.cholesky(K + 1e-10 * np.eye(n)) @ rng.normal(size=n)
    return Y


def random_prior_gp(seed: int, fitc: bool = False) -> core.GPModel:
    """The belief tests' problem: targets drawn from the GP prior, so the posterior is typical.

    Exact: ``N = 30`` data; FITC: ``N = 40`` data and ``M = 10`` inducing inputs. ``d = 5``
    inputs, ``E = 4`` outputs, a random linear mean (slopes with std 0.4).
    """
    rng = np.random.default_rng(seed)
    hyp = random_hyperparameters(rng, phi_scale=0.4)
    n = 40 if fitc else 30
    X = rng.normal(size=(n, d))
    Y = _prior_targets(rng, X, *hyp)
    if fitc:
        M = 10
        Xu = X[rng.choice(n, M, replace=False)] + 0.1 * rng.normal(size=(M, d))
        return core.gp_fitc(X, Y, Xu, *hyp)
    return core.gp_exact(X, Y, *hyp)


def random_input(seed: int, singular: str | None = None, scale: float = 0.5):
    """A Gaussian input ``N(mu, S)`` on ``d`` dims; ``singular`` in {None, "action", "rank2"}."""
    rng = np.random.default_rng(seed + 1000)
    mu = 0.5 * rng.standard_normal(d)
    S = random_spd(rng, d, scale)
    if singular == "action":
        S[D:, :] = 0.0
        S[:, D:] = 0.0
    elif singular == "rank2":
        A = rng.standard_normal((d, 2)) * np.sqrt(scale / 2)
        S = A @ A.T
    return mu, S


def random_policy(seed: int, P: int = 10, umax: float = 3.0) -> core.RBFPolicy:
    rng = np.random.default_rng(seed + 2000)
    return core.RBFPolicy(
        centers=rng.standard_normal((P, 5)),
        weights=rng.standard_normal((1, P)),
        lengthscales=rng.uniform(0.8, 2.0, (1, 5)),
        umax=np.array([umax]),
        angle_idx=(1,),
        input_idx=(0, 2, 3, 4, 5),
    )
