"""The per-episode picture of ``fpilco run``: what the method predicted against what happened.

Five panels over ``t = 0 .. T``: the cost, then the four states. Each shows the prediction's
mean and ±2 standard deviations (shaded), the executed episode (a line) and the evaluation's
executions (their mean and the 5-95 % band). A prediction far from the executions means the
model is wrong; a prediction that agrees and stays high means the optimiser is stuck.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from algorithms.problem import STATE_NAMES, STATE_UNITS
from harness.records.files import write_bytes_atomically

PREDICTION_COLOR = "#1f77b4"
EPISODE_COLOR = "#d62728"
EVALUATION_COLOR = "#7f7f7f"


def save_episode_figure(path: Path | str, prediction, episode, evaluation=None,
                        title: str = "") -> Path:
    """Draw the figure into the PNG ``path`` (atomically).

    Args:
        prediction: anything with ``cost_mean (T+1,)``, ``cost_var``, ``state_mean (T+1, D)``
            and ``state_cov (T+1, D, D)`` (an ``algorithms.methods.Prediction``).
        episode: the executed episode, with ``cost (1, T+1)`` and ``latent_state (1, T+1, D)``
            (a one-row ``harness.simulation.episodes.Executions``).
        evaluation: the evaluation's executions (same fields, ``n`` rows), or None.
    """
    cost_mean = np.asarray(prediction.cost_mean)
    cost_sd = np.sqrt(np.maximum(np.asarray(prediction.cost_var), 0.0))
    state_mean = np.asarray(prediction.state_mean)
    state_sd = np.sqrt(np.maximum(np.diagonal(np.asarray(prediction.state_cov), axis1=1,
                                              axis2=2), 0.0))
    t = np.arange(cost_mean.shape[0])
    figure, axes = plt.subplots(1, 5, figsize=(20, 3.6), constrained_layout=True)
    panels = [("cost", cost_mean, cost_sd, np.asarray(episode.cost)[0],
               None if evaluation is None else np.asarray(evaluation.cost))]
    runs = None if evaluation is None else np.asarray(evaluation.latent_state)
    for dim, name in enumerate(STATE_NAMES):
        panels.append((f"{name} ({STATE_UNITS[dim]})", state_mean[:, dim], state_sd[:, dim],
                       np.asarray(episode.latent_state)[0, :, dim],
                       None if runs is None else runs[..., dim]))
    for axis, (label, mean, sd, executed, runs) in zip(axes, panels, strict=True):
        axis.fill_between(t, mean - 2 * sd, mean + 2 * sd, color=PREDICTION_COLOR, alpha=0.2,
                          linewidth=0)
        axis.plot(t, mean, color=PREDICTION_COLOR, label="predicted (mean ± 2 sd)")
        if runs is not None and len(runs):
            low, high = np.percentile(runs, [5, 95], axis=0)
            axis.fill_between(t, low, high, color=EVALUATION_COLOR, alpha=0.25, linewidth=0)
            axis.plot(t, runs.mean(axis=0), color=EVALUATION_COLOR, linestyle="--",
                      label=f"evaluation (mean, 5-95 %, n = {len(runs)})")
        axis.plot(t, executed, color=EPISODE_COLOR, label="this episode")
        axis.set_xlabel("time step t")
        axis.set_title(label)
        axis.set_xlim(0, t[-1])
    axes[0].set_ylim(-0.05, 1.05)
    axes[0].legend(loc="lower left", fontsize=7)
    if title:
        figure.suptitle(title)
    from io import BytesIO

    buffer = BytesIO()
    figure.savefig(buffer, format="png", dpi=90)
    plt.close(figure)
    return write_bytes_atomically(path, buffer.getvalue())
