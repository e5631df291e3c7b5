"""Where the cart, pole and tip are for a state, and the tip's uncertainty under a Gaussian
belief: plain numpy shared by the rerun replay and the MuJoCo renderer."""

from __future__ import annotations

import xml.etree.ElementTree as ElementTree

import numpy as np

from algorithms.problem import POLE_LENGTH
from harness.records.episode import Episode


def pole_geometry(
    state: np.ndarray, l: float = POLE_LENGTH
) -> tuple[np.ndarray, np.ndarray]:
    """Cart pivot and pole tip in the world (x, z) plane, in the paper's convention.

    Args:
        state: ``(..., D)`` states with ``D >= 2`` and ``state[..., :2] = [x_c, theta]``.
        l: pole length (m).

    Returns:
        ``(cart, tip)``, each ``(..., 2)``: ``cart = (x_c, 0)`` and
        ``tip = (x_c - l sin(theta), l cos(theta))``.
    """
    state = np.asarray(state, dtype=np.float64)
    cart_x, theta = state[..., 0], state[..., 1]
    cart = np.stack([cart_x, np.zeros_like(cart_x)], axis=-1)
    tip = np.stack([cart_x - l * np.sin(theta), l * np.cos(theta)], axis=-1)
    return cart, tip


def tip_jacobian(state: np.ndarray, l: float = POLE_LENGTH) -> np.ndarray:
    """Jacobian of the tip position (x, z) w.r.t. the full state, ``(..., 4)`` -> ``(..., 2, 4)``.

    Only ``x_c`` and ``theta`` move the tip: ``d tip / d(x_c, theta) =
    [[1, -l cos(theta)], [0, -l sin(theta)]]``; the velocity columns are zero.
    """
    state = np.asarray(state, dtype=np.float64)
    theta = state[..., 1]
    jacobian = np.zeros((*theta.shape, 2, 4))
    jacobian[..., 0, 0] = 1.0
    jacobian[..., 0, 1] = -l * np.cos(theta)
    jacobian[..., 1, 1] = -l * np.sin(theta)
    return jacobian


def tip_covariance(
    state_mean: np.ndarray, state_cov: np.ndarray, l: float = POLE_LENGTH
) -> np.ndarray:
    """Covariance of the tip position under a Gaussian state, linearised at the mean.

    Args:
        state_mean: ``(..., 4)`` mean state.
        state_cov: ``(..., 4, 4)`` state covariance.
        l: pole length (m).

    Returns:
        ``(..., 2, 2)`` ``J V J^T`` with ``J`` the tip Jacobian (:func:`tip_jacobian`) at the mean.
    """
    jacobian = tip_jacobian(state_mean, l)
    state_cov = np.asarray(state_cov, dtype=np.float64)
    covariance = jacobian @ state_cov @ np.swapaxes(jacobian, -1, -2)
    return 0.5 * (covariance + np.swapaxes(covariance, -1, -2))


def covariance_ellipse(
    center: np.ndarray, covariance: np.ndarray, n_sigma: float = 2.0, num_points: int = 48
) -> np.ndarray:
    """Closed contour of the ``n_sigma`` ellipse of a 2-D Gaussian.

    Args:
        center: ``(2,)`` mean.
        covariance: ``(2, 2)`` symmetric positive semi-definite covariance.
        n_sigma: Mahalanobis radius of the contour.
        num_points: points on the contour; the first is repeated at the end to close it.

    Returns:
        ``(num_points + 1, 2)`` contour points.
    """
    eigenvalues, eigenvectors = np.linalg.eigh(np.asarray(covariance, dtype=np.float64))
    radii = n_sigma * np.sqrt(np.clip(eigenvalues, 0.0, None))
    angles = np.linspace(0.0, 2.0 * np.pi, num_points + 1)
    unit_circle = np.stack([np.cos(angles), np.sin(angles)], axis=-1)
    return np.asarray(center, dtype=np.float64) + (unit_circle * radii) @ eigenvectors.T


def pole_length_of(episode: Episode) -> float:
    """Pole length of the model an episode was simulated with: the ``tip`` site's distance from
    the pole's hinge in the episode's MJCF, or the paper's 0.2 m when the log has no MJCF."""
    if not episode.mjcf:
        return POLE_LENGTH
    root = ElementTree.fromstring(episode.mjcf)
    tip_site = root.find(".//site[@name='tip']")
    if tip_site is None or "pos" not in tip_site.attrib:
        return POLE_LENGTH
    return float(np.linalg.norm([float(value) for value in tip_site.attrib["pos"].split()]))
