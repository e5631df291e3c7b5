"""The camera noise of a mechanical system, estimated from its observations' kinematics alone.

For a position ``p`` and its velocity ``v``, both observed with independent white noise
(``z^p_t = p_t + e^p_t``, ``z^v_t = v_t + e^v_t``, standard deviations ``s_p``, ``s_v``), the
*trapezoid residual* of one control step of length ``dt``

    r_t = z^p_{t+1} - z^p_t - (dt / 2) (z^v_t + z^v_{t+1})

carries almost no dynamics: for the latent state it is the trapezoid rule's error, zero when the
acceleration is constant over the step (a force held over the step nearly makes it so) and of
order ``dt^3 / 12`` times the jerk otherwise. Its noise part is a moving average of the four
noise terms: the residuals of one trajectory are jointly Gaussian with a tridiagonal Toeplitz
covariance,

    E[r_t^2]       = g0 = 2 s_p^2 + (dt^2 / 2) s_v^2
    E[r_t r_{t+1}] = g1 =  -s_p^2 + (dt^2 / 4) s_v^2,

so the two lags identify both variances (``s_v^2 = (g0 + 2 g1) / dt^2``,
``s_p^2 = (g0 - 2 g1) / 4``). :func:`kinematic_noise_std` starts from these moment estimates
and maximises the exact Gaussian likelihood of the residuals over ``(log s_p, log s_v)``,
which on the cartpole at ``k = 3`` has about a third less spread than the moments for the
velocities (``tests/test_noise_estimate.py``).

A camera that loses frames (``dropout:P``) repeats an older reading at a lost frame, so a
residual that uses one would see the wrong noise: with the delivered-frame flags only the
residuals whose two frames were both delivered enter (:func:`delivered_residuals`). Two kept
residuals share a frame only if they are consecutive in their trajectory, so the kept ones
form runs, each with the tridiagonal Toeplitz covariance above and independent of the others:
the likelihood stays exact.

No model of the dynamics is needed, so the estimate does not depend on the GP it informs:
that is what it adds to the Direct method, whose objective on one or two episodes prefers to
explain the camera noise as dynamics (``docs/direct-method.md``). Residuals never span two
trajectories. Written here because no library fits this two-parameter MA(1) structure.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import scipy.linalg
import scipy.optimize

from algorithms.core.frames import checked_frame_flags

# The smallest variance an estimate takes, as a fraction of E[r_t^2] in each variance's units:
# with very little data a sample moment can be zero or negative, and the likelihood's maximum
# can lie at a zero variance (one 15-step episode: a thetadot noise of 7e-8 rad/s against
# 0.9), which a model holding it would take for a noise-free sensor.
_FLOOR_FRACTION = 1e-3


def trapezoid_residuals(Z: np.ndarray, dt: float, position: int, velocity: int) -> np.ndarray:
    """``(R, T)`` residuals ``r_t`` (module docstring) of the pair ``(position, velocity)``."""
    zp, zv = Z[..., position], Z[..., velocity]
    return np.diff(zp, axis=1) - 0.5 * dt * (zv[:, 1:] + zv[:, :-1])


def delivered_residuals(Z: np.ndarray, dt: float, position: int, velocity: int,
                        valid: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The residuals of the pair whose frames were both delivered, as one series ``(n,)``, and
    ``linked (n,)`` bool: whether each shares a frame with the one before it in the series.

    ``r_t`` uses frames ``t`` and ``t + 1`` of ``Z (R, T+1, D)``; ``valid (R, T+1)`` marks the
    delivered frames. ``linked`` is True exactly where the previous entry is ``r_{t-1}`` of the
    same trajectory (never across trajectories or a lost frame), which is where the series'
    covariance has its lag-one entry ``g1``.
    """
    r = trapezoid_residuals(Z, dt, position, velocity)
    kept = valid[:, 1:] & valid[:, :-1]
    linked = np.zeros_like(kept)
    linked[:, 1:] = kept[:, 1:] & kept[:, :-1]
    return r[kept], linked[kept]


def residual_moments_variances(r: np.ndarray, dt: float,
                               linked: np.ndarray | None = None) -> tuple[float, float]:
    """Moment estimates ``(s_p^2, s_v^2)`` from residuals ``r (R, T)``, floored above 0
    (:func:`variance_floors`); with ``linked`` a series ``r (n,)`` whose lag-one products are
    taken where ``linked`` (:func:`delivered_residuals`)."""
    g0 = float(np.mean(r * r))
    if linked is None:
        g1 = float(np.mean(r[:, 1:] * r[:, :-1]))
    else:
        g1 = float(np.mean((r[1:] * r[:-1])[linked[1:]]))
    floor_p, floor_v = variance_floors(r, dt)
    return max((g0 - 2.0 * g1) / 4.0, floor_p), max((g0 + 2.0 * g1) / dt**2, floor_v)


def variance_floors(r: np.ndarray, dt: float) -> tuple[float, float]:
    """The smallest ``(s_p^2, s_v^2)`` an estimate takes: ``1e-3 E[r_t^2]`` in the units of
    each (``/ 4`` and ``/ dt^2``, as in the moment estimates)."""
    g0 = float(np.mean(r * r))
    return _FLOOR_FRACTION * g0 / 4.0, _FLOOR_FRACTION * g0 / dt**2


def residual_nll(log_std: np.ndarray, r: np.ndarray, dt: float,
                 linked: np.ndarray | None = None) -> float:
    """Negative log-likelihood (less a constant) of residuals ``r (R, T)`` under
    ``(log s_p, log s_v)``: each row ``N(0, C)``, ``C`` tridiagonal Toeplitz (``g0``, ``g1``),
    positive definite for any positive variances (``|g1| < g0 / 2``). With ``linked``, ``r``
    is one series ``(n,)`` whose lag-one covariance is ``g1`` where ``linked`` and 0 elsewhere
    (:func:`delivered_residuals`): a block of such matrices, one per run of linked entries."""
    sp2, sv2 = np.exp(2.0 * np.asarray(log_std, dtype=np.float64))
    g0, g1 = 2.0 * sp2 + 0.5 * dt**2 * sv2, -sp2 + 0.25 * dt**2 * sv2
    if linked is not None:
        banded = np.stack([np.where(linked, g1, 0.0), np.full(r.shape[0], g0)])
        factor = scipy.linalg.cholesky_banded(banded)
        solved = scipy.linalg.cho_solve_banded((factor, False), r)
        return 0.5 * float(r @ solved) + float(np.sum(np.log(factor[1])))
    T = r.shape[1]
    banded = np.zeros((2, T))  # upper banded form: superdiagonal, then diagonal
    banded[0, 1:], banded[1] = g1, g0
    factor = scipy.linalg.cholesky_banded(banded)
    solved = scipy.linalg.cho_solve_banded((factor, False), r.T)  # C^-1 r, (T, R)
    return 0.5 * float(np.sum(r.T * solved)) + r.shape[0] * float(np.sum(np.log(factor[1])))


def kinematic_noise_std(Z: np.ndarray, dt: float, pairs: Sequence[tuple[int, int]],
                        valid: np.ndarray | None = None) -> np.ndarray:
    """``(D,)`` maximum-likelihood standard deviations of the white observation noise of
    ``Z (R, T+1, D)`` from its trapezoid residuals (module docstring).

    Args:
        Z: observations of ``R`` trajectories of ``T + 1`` steps (``T >= 2``).
        dt: the time between two observations.
        pairs: ``(position index, velocity index)`` pairs naming every state variable once
            (the cartpole: ``((0, 2), (1, 3))``).
        valid: ``(R, T+1)`` bool, the delivered frames of a camera that loses frames (None:
            all delivered); only residuals whose two frames were delivered enter, so the
            readings at lost frames do not matter.
    Raises: ValueError for bad shapes or values, or flags that leave no two consecutive
        residuals (three consecutive delivered frames) to identify both variances.
    """
    Z = np.asarray(Z, dtype=np.float64)
    if Z.ndim != 3 or Z.shape[1] < 3:
        raise ValueError(f"Z must be (R, T+1, D) with T >= 2, got shape {Z.shape}")
    if not np.all(np.isfinite(Z)):
        raise ValueError("Z holds non-finite observations")
    if isinstance(dt, bool) or not isinstance(dt, int | float) or not (np.isfinite(dt)
                                                                        and dt > 0):
        raise ValueError(f"dt must be a positive finite number, got {dt!r}")
    D = Z.shape[2]
    if sorted(i for pair in pairs for i in pair) != list(range(D)):
        raise ValueError(f"pairs must name each of the {D} state variables once, got {pairs}")
    valid = checked_frame_flags(valid, Z.shape[:2], 3, ": the lag-one moment of the "
                                "residuals, needed for both variances, is unknown")
    std = np.empty(D)
    for position, velocity in pairs:
        if valid is None:
            r, extra = trapezoid_residuals(Z, dt, position, velocity), ()
        else:
            r, linked = delivered_residuals(Z, dt, position, velocity, valid)
            extra = (linked,)
        start = 0.5 * np.log(residual_moments_variances(r, dt, *extra))
        result = scipy.optimize.minimize(residual_nll, start, args=(r, dt, *extra),
                                         method="Nelder-Mead",
                                         options={"xatol": 1e-6, "fatol": 1e-9})
        best = result.x if result.fun <= residual_nll(start, r, dt, *extra) else start
        floors = np.sqrt(variance_floors(r, dt))
        std[position], std[velocity] = np.maximum(np.exp(best), floors)
    return std


