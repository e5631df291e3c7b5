"""The report section of ``fpilco experiment cameras``: each method under each observation
model of ``harness/simulation/cameras.py`` (beyond the paper, which has only the Gaussian
camera).

Per (camera, method): the seeds that learnt (a learning episode whose evaluation's mean cost
over ``t = T/2 .. T`` fell below the balanced threshold) with a 95 % Clopper-Pearson interval,
the first such episode per seed, and the empirical loss per episode (the evaluation's mean
total cost, mean +- 1 standard error over seeds, each seed a thin line).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from harness.report import figures as fig
from harness.report.document import Document, Heading, Image, Paragraph, Table
from harness.report.load import Experiment, read_summaries
from harness.report.statistics import BALANCED_COST, first_below, success_interval


@dataclass(frozen=True)
class CameraRun:
    """One learning run: its seed, learning episodes ``(E,)``, the evaluation's mean cost
    over the window ``(E,)`` and its mean total cost, the empirical loss ``(E,)``."""

    seed: int
    episodes: np.ndarray
    window_mean: np.ndarray
    loss: np.ndarray


@dataclass(frozen=True)
class Cameras:
    """The finished runs per ``(camera, method)`` and the jobs not finished yet."""

    experiment: Experiment
    runs: dict[tuple[str, str], list[CameraRun]]
    unfinished: tuple[str, ...]


def collect_cameras(experiment: Experiment) -> Cameras:
    from harness.runs.experiments import CAMERA_METHODS, CAMERAS, camera_label

    runs: dict[tuple[str, str], list[CameraRun]] = {}
    unfinished = []
    for camera in CAMERAS:
        for method in CAMERA_METHODS:
            found = runs.setdefault((camera, method), [])
            for seed in experiment.spec.seeds:
                job_id = f"{method}-{camera_label(camera)}-seed{seed}"
                if job_id not in experiment.jobs:
                    unfinished.append(job_id)
                    continue
                found.append(_camera_run(experiment, job_id, seed))
    return Cameras(experiment, runs, tuple(unfinished))


def _camera_run(experiment: Experiment, job_id: str, seed: int) -> CameraRun:
    learning = [s for s in read_summaries(experiment, job_id) if s.get("kind") == "learning"]
    try:
        return CameraRun(seed, np.array([int(s["episode"]) for s in learning]),
                         np.array([s["evaluation"]["mean_second_half"] for s in learning]),
                         np.array([s["evaluation"]["total_mean"] for s in learning]))
    except (KeyError, TypeError) as error:
        raise ValueError(f"learning run {job_id} of {experiment.folder}: a summary line lacks "
                         f"{error}") from error


def render_cameras(data: Cameras, out: Path, document: Document, measured: Any
                   ) -> dict[str, np.ndarray]:
    """The section: its finding, the success table, the loss-per-episode figure; returns the
    arrays behind them (``<camera>|<method>_loss``, ``_window_mean``, ``_seeds``)."""
    del measured  # the paper has no claim on these cameras
    learner = data.experiment.config.learner
    document.add(Heading(1, "Cameras (beyond the paper)"), Paragraph(
        f"Each method under each observation model at k = "
        f"{data.experiment.sizes.noise_factor:g} (harness/simulation/cameras.py), "
        f"{data.experiment.sizes.sweep_episodes} learning episodes per seed, seeds "
        f"{', '.join(map(str, data.experiment.spec.seeds))}; a seed *learnt* at the first "
        f"episode whose evaluation ({learner.evaluation_executions} executions) has a mean "
        f"cost over t = T/2..T below {BALANCED_COST:g}. Intervals: 95 % Clopper-Pearson."))
    rows, arrays, panels, rates = [], {}, {}, []
    for (camera, method), runs in data.runs.items():
        first = [first_below(r.episodes, r.window_mean) for r in runs]
        learnt = sum(e is not None for e in first)
        low, high = success_interval(learnt, len(runs))
        rows.append([f"`{camera}`", fig.method_label(method),
                     f"{learnt}/{len(runs)}" if runs else "not run",
                     _interval(low, high) if runs else "—",
                     ", ".join(f"{r.seed}: {'never' if e is None else e}"
                               for r, e in zip(runs, first, strict=True)) or "—"])
        if runs:
            rates.append(f"{fig.method_label(method)} under `{camera}` {learnt}/{len(runs)}")
            loss = _padded([r.loss for r in runs])
            key = f"{camera}|{method}"
            arrays[f"{key}_loss"] = loss
            arrays[f"{key}_window_mean"] = _padded([r.window_mean for r in runs])
            arrays[f"{key}_seeds"] = np.array([r.seed for r in runs])
            panels.setdefault(camera, []).append(_loss_band(method, len(panels.get(camera, [])),
                                                            loss))
    document.add(Paragraph("**Finding.** Seeds learnt within the episodes run: "
                           + ("; ".join(rates) if rates else "no run finished yet") + "."))
    document.add(Table(["camera", "method", "learnt", "95 % interval",
                        "first episode per seed"], rows))
    if panels:
        path = out / "figures" / "cameras_loss.png"
        fig.panels_figure(path, panels, fig.Labels(
            "Empirical loss per episode (mean ± 1 SE over seeds)", "learning episode",
            "mean total cost of the evaluation"))
        document.add(Image("figures/cameras_loss.png", "the evaluation's mean total cost after "
                           "each learning episode per camera; thin lines: single seeds"))
    if data.unfinished:
        document.add(Paragraph(f"Not finished yet ({len(data.unfinished)} jobs; the experiment "
                               f"resumes with the same command): "
                               f"{', '.join(data.unfinished[:10])}."))
    return arrays


def _interval(low: float, high: float) -> str:
    return "—" if not (math.isfinite(low) and math.isfinite(high)) else f"{low:.2f}-{high:.2f}"


def _padded(values: list[np.ndarray]) -> np.ndarray:
    """``(S, E)`` with NaN after a shorter run's last episode."""
    width = max(len(v) for v in values)
    return np.stack([np.pad(np.asarray(v, float), (0, width - len(v)), constant_values=np.nan)
                     for v in values])


def _loss_band(method: str, index: int, loss: np.ndarray) -> fig.Band:
    """Mean +- 1 standard error over the seeds of ``loss (S, E)``, the seeds as members."""
    count = np.sum(np.isfinite(loss), axis=0)
    mean = np.nanmean(loss, axis=0)
    se = np.where(count > 1, np.nanstd(loss, axis=0, ddof=min(1, loss.shape[0] - 1))
                  / np.sqrt(np.maximum(count, 1)), 0.0)
    style, marker = fig.method_style(method, index)
    return fig.Band(fig.method_label(method), np.arange(1, loss.shape[1] + 1), mean, se,
                    fig.method_color(method, index), style, marker, loss)
