"""Random test problems for the core (SPEC §10's test problem), drawn afresh from a seed."""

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


def random_hyperparameters(rng: np.random.Generator, E: int = D, inputs: int = d):
    """ARD length-scales in [0.8, 2.5], signal variances in [0.3, 1.5], noise in [0.005, 0.05]."""
    return (
        rng.uniform(0.8, 2.5, (E, inputs)),
        rng.uniform(0.3, 1.5, E),
        rng.uniform(0.005, 0.05, E),
        0.3 * rng.standard_normal((E, inputs)),
        0.3 * rng.standard_normal(E),
    )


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
