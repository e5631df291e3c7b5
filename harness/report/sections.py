"""One report section per experiment: ``collect_*`` reads and checks it all (a bad folder is refused
before anything is written); ``render_*`` draws, writes the blocks and returns the raw arrays."""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from harness.report import figures as fig
from harness.report.document import Document, Heading, Image, Paragraph, Table
from harness.report.load import (
    Experiment,
    RunData,
    read_json,
    read_run,
    read_summaries,
)
from harness.report.paper import Measured
from harness.report.statistics import (
    BALANCED_COST,
    bootstrap_iqm_interval,
    bootstrap_mean_interval,
    first_below,
    interquartile_mean,
    mean_sd,
    success_interval,
    window_start,
)
from harness.runs.experiments import PAPER_METHODS

Arrays = dict[str, np.ndarray]


def fmt(value: float | None, digits: int = 2) -> str:
    if value is None or not math.isfinite(value):
        return "—"
    return f"{value:.{digits}f}"


def pm(mean: float, sd: float, digits: int = 2) -> str:
    return f"{mean:.{digits}f} ± {sd:.{digits}f}"


def seconds(value: float) -> str:
    return f"{value:.3g}"


def _figure_path(out: Path, name: str) -> tuple[Path, str]:
    relative = f"figures/{name}.png"
    return out / relative, relative


def _method_band(method: str, index: int, x, mean, sd, members=None) -> fig.Band:
    """A band in the method's colour, line style and marker."""
    style, marker = fig.method_style(method, index)
    return fig.Band(fig.method_label(method), np.asarray(x), np.asarray(mean), np.asarray(sd),
                    fig.method_color(method, index), style, marker, members)


def mean_se(values: np.ndarray, axis: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Mean and standard error (sample sd / sqrt(n); 0 for one value) along ``axis``."""
    mean, sd = mean_sd(values, axis)
    return mean, sd / np.sqrt(np.asarray(values).shape[axis])


def _sweep_conclusion(sweep: dict[float, tuple[float, float]]) -> str:
    """The noise sweep's finding in numbers: the final empirical losses per k."""
    parts = [f"k = {k:g}: PILCO {p:.1f}, Filtered PILCO {f:.1f}" for k, (p, f) in
             sorted(sweep.items())]
    ahead = [k for k, (p, f) in sorted(sweep.items()) if f < p]
    return (f"**Finding.** Final-episode empirical loss (lower is better): {'; '.join(parts)}. "
            f"Filtered PILCO is ahead at "
            f"{', '.join(f'k = {k:g}' for k in ahead) if ahead else 'no noise factor'} "
            f"of the {len(sweep)} measured (the paper: the two alike at low noise, Filtered "
            f"PILCO ahead as the noise grows).")


def _interval_text(interval: tuple[float, float]) -> str:
    low, high = interval
    return "—" if not (math.isfinite(low) and math.isfinite(high)) else f"{fmt(low)}-{fmt(high)}"


def _rate_text(successes: int, trials: int) -> str:
    return f"{successes}/{trials} ({_interval_text(success_interval(successes, trials))})"


def _episode_text(episode: int | None) -> str:
    return "never" if episode is None else str(episode)


# -- learning runs: full-rl and noise-sweep -----------------------------------------------------

def _run_arrays(runs: list[RunData]) -> Arrays:
    arrays: Arrays = {}
    for run in runs:
        arrays[f"{run.job_id}/episodes"] = run.episodes
        arrays[f"{run.job_id}/predicted_total"] = run.predicted_total
        arrays[f"{run.job_id}/predicted_cost_mean"] = run.predicted_cost_mean.astype(np.float32)
        arrays[f"{run.job_id}/predicted_cost_var"] = run.predicted_cost_var.astype(np.float32)
        arrays[f"{run.job_id}/total_cost"] = run.total_cost
        arrays[f"{run.job_id}/window_mean"] = run.window_mean
        arrays[f"{run.job_id}/mean_cost"] = run.mean_cost.astype(np.float32)
    return arrays


def _stack(runs: list[RunData], name: str) -> np.ndarray:
    """``(S, E, ...)``: attribute ``name`` of every seed's run."""
    episodes = {tuple(run.episodes) for run in runs}
    if len(episodes) != 1:
        raise ValueError(f"the runs {', '.join(r.job_id for r in runs)} have different "
                         "episodes; they cannot be averaged")
    return np.stack([getattr(run, name) for run in runs])


@dataclass(frozen=True)
class FullRL:
    """full-rl: method -> its runs, one per seed (seed order)."""

    experiment: Experiment
    runs: dict[str, list[RunData]]


def collect_full_rl(experiment: Experiment) -> FullRL:
    runs: dict[str, list[RunData]] = {}
    for job_id in experiment.jobs:
        run = read_run(experiment, job_id)
        runs.setdefault(run.algorithm, []).append(run)
    order = [m for m in PAPER_METHODS if m in runs] + sorted(set(runs) - set(PAPER_METHODS))
    return FullRL(experiment, {m: sorted(runs[m], key=lambda r: r.seed) for m in order})


@dataclass(frozen=True)
class LearningCurves:
    """The full-rl section's per-episode curves, per method, stacked over its seeds.

    Attributes:
        seeds: every seed run (sorted); noise: the noise factor k; steps: T; start: the first
            timestep of the window ``T/2..T``.
        episodes: method -> the learning episodes' numbers ``(E,)``.
        predicted: method -> predicted loss ``(S, E)``; empirical: method -> empirical loss,
            the mean over the executions ``(S, E)``; window: method -> the executions' mean
            cost over the window ``(S, E)``.
        learnt: method -> the first episode its seed-mean window cost fell below the
            threshold (None: never); per_seed: method -> seed -> that episode for the seed.
    """

    seeds: list[int]
    noise: float
    steps: int
    start: int
    episodes: dict[str, np.ndarray]
    predicted: dict[str, np.ndarray]
    empirical: dict[str, np.ndarray]
    window: dict[str, np.ndarray]
    learnt: dict[str, int | None]
    per_seed: dict[str, dict[int, int | None]]

    @property
    def learning_episodes(self) -> int:
        """The number of learning episodes each run had."""
        return len(next(iter(self.episodes.values())))


def _learning_curves(data: FullRL) -> LearningCurves:
    """The curves and first-learnt episodes of every method's runs."""
    runs = data.runs
    first = next(iter(runs.values()))[0]
    steps = first.mean_cost.shape[1] - 1
    episodes = {m: group[0].episodes for m, group in runs.items()}
    window = {m: _stack(group, "window_mean").mean(axis=2) for m, group in runs.items()}
    return LearningCurves(
        seeds=sorted({run.seed for group in runs.values() for run in group}),
        noise=first.noise_factor, steps=steps, start=window_start(steps), episodes=episodes,
        predicted={m: _stack(group, "predicted_total") for m, group in runs.items()},
        empirical={m: _stack(group, "total_cost").mean(axis=2) for m, group in runs.items()},
        window=window,
        learnt={m: first_below(episodes[m], window[m].mean(axis=0)) for m in runs},
        per_seed={m: {run.seed: first_below(episodes[m], window[m][i])
                      for i, run in enumerate(group)} for m, group in runs.items()})


def render_full_rl(data: FullRL, out: Path, document: Document, measured: Measured) -> Arrays:
    """The full-RL section (paper section 6.2): its finding first, then the loss figures and
    the tables of the first-learnt episodes, the final episode and the success rates."""
    runs = data.runs
    curves = _learning_curves(data)
    document.add(Heading(1, "Full reinforcement learning (paper section 6.2)"),
                 Paragraph(_full_rl_intro(data, curves)),
                 Paragraph(_full_rl_finding(data, curves)),
                 *_full_rl_figures(data, curves, out),
                 _first_learnt_table(data, curves),
                 _full_rl_final_table(data, curves),
                 _full_rl_success_table(data, curves))
    if "filtered-pilco" in runs:
        measured.learnt = (curves.learnt["filtered-pilco"], curves.noise,
                           len(runs["filtered-pilco"]), len(curves.episodes["filtered-pilco"]))
    arrays = _run_arrays([run for group in runs.values() for run in group])
    arrays["methods"], arrays["seeds"] = np.array(list(runs)), np.array(curves.seeds)
    return arrays


def _full_rl_intro(data: FullRL, curves: LearningCurves) -> str:
    """What was run: noise factor, episodes, seeds, executions; what the bands show."""
    seeds, experiment = curves.seeds, data.experiment
    interim = ""
    if experiment.unfinished:
        interim = (f"**Interim report: {len(seeds)} of the experiment's "
                   f"{len(experiment.spec.seeds)} seeds** (the seeds whose four jobs are all "
                   f"finished; {len(experiment.unfinished)} jobs of the other seeds are left "
                   f"out until `{experiment.command()}` finishes them). ")
    return interim + (
        f"Each method learnt from its own data at noise factor k = {curves.noise:g}: 1 random "
        f"episode, then {curves.learning_episodes} learning episodes, for {len(seeds)} "
        f"seed(s) ({', '.join(map(str, seeds))}); each episode's controller was evaluated on "
        f"{next(iter(data.runs.values()))[0].total_cost.shape[1]} executions. Loss: the sum "
        f"of the costs over t = 0..{curves.steps}. Bands: mean ± 1 standard error over the "
        f"seeds (the paper's Fig. 8), thin lines: each seed; tables: mean ± 1 sd.")


def _full_rl_finding(data: FullRL, curves: LearningCurves) -> str:
    """The section's finding in numbers: seeds that learnt, and the seed-mean curve's first
    episode below the threshold, against the paper's claim."""
    rates = ", ".join(
        f"{fig.method_label(m)} "
        f"{_rate_text(sum(e is not None for e in curves.per_seed[m].values()), len(group))}"
        for m, group in data.runs.items())
    firsts = ", ".join(f"{fig.method_label(m)} {_episode_text(curves.learnt[m])}"
                       for m in data.runs)
    return (f"**Finding.** Seeds that learnt (evaluation mean cost over t = "
            f"{curves.start}..{curves.steps} below {BALANCED_COST:g}) by the last of the "
            f"{curves.learning_episodes} episodes: {rates}; first episode of the seed-mean "
            f"curve below it: {firsts}. The paper: Filtered PILCO learnt by episode 7 at "
            f"k = 3, the others later or not at all.")


def _full_rl_figures(data: FullRL, curves: LearningCurves, out: Path) -> list[Image]:
    """Paper Fig. 7 (predicted loss per episode) and Fig. 8 (empirical loss per episode)."""
    images = []
    for loss, name, labels, caption in (
            (curves.predicted, "full-rl_fig7_predicted_loss",
             fig.Labels("Predicted loss per episode (paper Fig. 7)", "episode", "predicted loss"),
             "paper Fig. 7: predicted loss (the optimised policy's predicted total cost) per "
             "episode, mean ± 1 standard error over seeds; thin lines: each seed"),
            (curves.empirical, "full-rl_fig8_empirical_loss",
             fig.Labels("Empirical loss per episode (paper Fig. 8)", "episode",
                        "empirical loss"),
             "paper Fig. 8: empirical loss (mean over the evaluation's executions) per "
             "episode, mean ± 1 standard error over seeds as the paper's; thin lines: each "
             "seed")):
        path, relative = _figure_path(out, name)
        fig.band_figure(path, [_method_band(m, i, curves.episodes[m], *mean_se(loss[m]),
                                            members=loss[m]) for i, m in enumerate(data.runs)],
                        labels, markers=True)
        images.append(Image(relative, caption))
    return images


def _first_learnt_table(data: FullRL, curves: LearningCurves) -> Table:
    """The first episode below the threshold per seed and of the seed-mean curve."""
    per_seed = curves.per_seed
    return Table(
        ["method", *[f"seed {s}" for s in curves.seeds], "seed-mean curve",
         "seeds that learnt"],
        [[fig.method_label(m),
          *[_episode_text(per_seed[m][s]) if s in per_seed[m] else "—" for s in curves.seeds],
          _episode_text(curves.learnt[m]),
          f"{sum(e is not None for e in per_seed[m].values())}/{len(group)}"]
         for m, group in data.runs.items()],
        f"First episode at which the mean cost over t = {curves.start}..{curves.steps} (mean "
        f"over the executions) fell below {BALANCED_COST:g} (episode 0 is the random one):")


def _full_rl_final_table(data: FullRL, curves: LearningCurves) -> Table:
    """The final episode's losses, window cost and balanced fraction per method."""
    return Table(
        ["method", "seeds", "final predicted loss", "final empirical loss",
         f"final mean cost t = {curves.start}..{curves.steps}", "final fraction balanced"],
        [[fig.method_label(m), str(len(group)), pm(*mean_sd(curves.predicted[m][:, -1])),
          pm(*mean_sd(curves.empirical[m][:, -1])),
          fmt(float(curves.window[m][:, -1].mean()), 3),
          fmt(float(np.mean(_stack(group, "window_mean")[:, -1] < BALANCED_COST)))]
         for m, group in data.runs.items()],
        "The final episode (mean ± sd over seeds; balanced over all executions of all seeds):")


def _full_rl_success_table(data: FullRL, curves: LearningCurves) -> Table:
    """Seeds below the threshold per episode, with intervals of the final rate and loss."""
    window = curves.window
    final_empirical = {m: curves.empirical[m][:, -1] for m in data.runs}
    return Table(
        ["method", "seeds below 0.2 at each episode", "final episode: rate (95 % interval)",
         "final empirical loss: mean (95 % bootstrap interval)",
         "final empirical loss: interquartile mean (95 % bootstrap interval)"],
        [[fig.method_label(m),
          " ".join(str(int(np.sum(window[m][:, e] < BALANCED_COST)))
                   for e in range(window[m].shape[1])),
          _rate_text(int(np.sum(window[m][:, -1] < BALANCED_COST)), len(group)),
          f"{fmt(float(final_empirical[m].mean()))} "
          f"({_interval_text(bootstrap_mean_interval(final_empirical[m]))})",
          f"{fmt(float(interquartile_mean(final_empirical[m])))} "
          f"({_interval_text(bootstrap_iqm_interval(final_empirical[m]))})"]
         for m, group in data.runs.items()],
        f"Success per episode: the number of seeds whose evaluation's mean cost over "
        f"t = {curves.start}..{curves.steps} is below {BALANCED_COST:g} (Clopper-Pearson "
        f"interval of the final rate; percentile bootstrap over seeds, "
        f"`scipy.stats.bootstrap`; interquartile mean: the mean of the middle half of the "
        f"seeds, `scipy.stats.trim_mean(x, 0.25)`, as rliable's IQM):")


@dataclass(frozen=True)
class NoiseSweep:
    """noise-sweep: (method, k) -> its runs, one per seed (seed order)."""

    experiment: Experiment
    runs: dict[tuple[str, float], list[RunData]]


def collect_noise_sweep(experiment: Experiment) -> NoiseSweep:
    runs: dict[tuple[str, float], list[RunData]] = {}
    for job_id in experiment.jobs:
        run = read_run(experiment, job_id)
        runs.setdefault((run.algorithm, run.noise_factor), []).append(run)
    return NoiseSweep(experiment, {key: sorted(runs[key], key=lambda r: r.seed)
                                   for key in sorted(runs, key=lambda key: (
                                       key[1], _method_rank(key[0])))})


def _method_rank(method: str) -> int:
    return PAPER_METHODS.index(method) if method in PAPER_METHODS else len(PAPER_METHODS)


@dataclass(frozen=True)
class SweepLosses:
    """The noise sweep's losses per (method, k), stacked over the seeds.

    Attributes:
        levels: the noise factors k (ascending); methods: in the report's order; seeds: every
            seed run (sorted); steps: T; start: the first timestep of the window ``T/2..T``.
        pooled: (method, k) -> empirical loss of every execution of every seed ``(E, S n)``.
        predicted: (method, k) -> predicted loss ``(S, E)``.
    """

    levels: list[float]
    methods: list[str]
    seeds: list[int]
    steps: int
    start: int
    pooled: dict[tuple[str, float], np.ndarray]
    predicted: dict[tuple[str, float], np.ndarray]


def _sweep_losses(data: NoiseSweep) -> SweepLosses:
    """The empirical and predicted losses of every (method, k) of the sweep."""
    runs = data.runs
    steps = next(iter(runs.values()))[0].mean_cost.shape[1] - 1
    return SweepLosses(
        levels=sorted({k for _, k in runs}),
        methods=sorted({m for m, _ in runs}, key=_method_rank),
        seeds=sorted({run.seed for group in runs.values() for run in group}),
        steps=steps, start=window_start(steps),
        pooled={key: np.concatenate(list(_stack(group, "total_cost")), axis=1)
                for key, group in runs.items()},
        predicted={key: _stack(group, "predicted_total") for key, group in runs.items()})


def render_noise_sweep(data: NoiseSweep, out: Path, document: Document,
                       measured: Measured) -> Arrays:
    """The noise-sweep section (paper section 6.3): its conclusion first (when both PILCO
    and Filtered PILCO ran), then Fig. 9, Fig. 10 and the final episode per noise factor."""
    losses = _sweep_losses(data)
    document.add(Heading(1, "Noise sweep (paper section 6.3)"),
                 Paragraph(_sweep_intro(data, losses)))
    sweep = _final_loss_pairs(data, losses)
    if sweep is not None:
        measured.sweep = sweep
        document.add(Paragraph(_sweep_conclusion(sweep)))
    document.add(*_sweep_figures(data, losses, out), _sweep_table(data, losses))
    arrays = _run_arrays([run for group in data.runs.values() for run in group])
    arrays["methods"], arrays["noise_levels"] = np.array(losses.methods), np.array(losses.levels)
    arrays["seeds"] = np.array(losses.seeds)
    return arrays


def _sweep_intro(data: NoiseSweep, losses: SweepLosses) -> str:
    """What was run: noise factors, seeds, episodes; what the bands show."""
    return (f"PILCO and Filtered PILCO learning at noise factors k = "
            f"{', '.join(f'{k:g}' for k in losses.levels)} for {len(losses.seeds)} seed(s); "
            f"{len(next(iter(data.runs.values()))[0].episodes)} learning episode(s) each. "
            "Bands and error bars: ± 1 sd over all executions of all seeds (empirical) or "
            "over seeds (predicted).")


def _final_loss_pairs(data: NoiseSweep, losses: SweepLosses
                      ) -> dict[float, tuple[float, float]] | None:
    """k -> (PILCO's, Filtered PILCO's) final-episode empirical loss, at every k both ran;
    None when the sweep lacks one of the two methods."""
    if not {"pilco", "filtered-pilco"} <= set(losses.methods):
        return None
    pooled = losses.pooled
    return {k: (float(pooled[("pilco", k)][-1].mean()),
                float(pooled[("filtered-pilco", k)][-1].mean()))
            for k in losses.levels if ("pilco", k) in data.runs
            and ("filtered-pilco", k) in data.runs}


def _sweep_figures(data: NoiseSweep, losses: SweepLosses, out: Path) -> list[Image]:
    """Paper Fig. 9 (empirical loss per episode, a panel per k) and Fig. 10 (final-episode
    loss against k)."""
    runs, methods = data.runs, losses.methods
    panels = {f"k = {k:g}": [_method_band(m, i, runs[(m, k)][0].episodes,
                                          *mean_sd(losses.pooled[(m, k)], axis=1))
                             for i, m in enumerate(methods) if (m, k) in runs]
              for k in losses.levels}
    path, fig9 = _figure_path(out, "noise-sweep_fig9_empirical_loss")
    fig.panels_figure(path, panels, fig.Labels("Empirical loss per episode (paper Fig. 9)",
                                               "episode", "empirical loss"))
    path, fig10 = _figure_path(out, "noise-sweep_fig10_final_loss")
    fig.sweep_figure(path, _final_loss_bands(data, losses),
                     "Final-episode loss against noise (paper Fig. 10)")
    return [Image(fig9, "paper Fig. 9: empirical loss per episode for each noise "
                        "factor k, PILCO against Filtered PILCO"),
            Image(fig10, "paper Fig. 10: final-episode empirical (solid) and predicted "
                         "(dashed) loss against the noise factor k")]


def _final_loss_bands(data: NoiseSweep, losses: SweepLosses) -> list[fig.Band]:
    """Per method, its final-episode empirical and predicted loss (mean ± sd) against k."""
    bands = []
    for i, m in enumerate(losses.methods):
        color, marker = fig.method_color(m, i), fig.method_style(m)[1]
        ks = np.array([k for k in losses.levels if (m, k) in data.runs])
        for kind, style, final in (
                ("empirical", "-", [mean_sd(losses.pooled[(m, k)][-1]) for k in ks]),
                ("predicted", "--", [mean_sd(losses.predicted[(m, k)][:, -1]) for k in ks])):
            bands.append(fig.Band(f"{fig.method_label(m)}, {kind}", ks,
                                  np.array([f[0] for f in final]),
                                  np.array([f[1] for f in final]), color, style, marker))
    return bands


def _sweep_table(data: NoiseSweep, losses: SweepLosses) -> Table:
    """The final episode per (k, method): losses, window cost, balanced, first learnt."""
    rows = []
    for (m, k), group in data.runs.items():
        windows = _stack(group, "window_mean")[:, -1]  # (S, n)
        rows.append([f"{k:g}", fig.method_label(m), str(len(group)),
                     pm(*mean_sd(losses.predicted[(m, k)][:, -1])),
                     pm(*mean_sd(losses.pooled[(m, k)][-1])),
                     fmt(float(windows.mean()), 3), fmt(float(np.mean(windows < BALANCED_COST))),
                     ", ".join(_episode_text(first_below(r.episodes, r.window_mean.mean(axis=1)))
                               for r in group)])
    return Table(
        ["k", "method", "seeds", "final predicted loss", "final empirical loss",
         f"final mean cost t = {losses.start}..{losses.steps}", "final fraction balanced",
         "first episode below 0.2 (per seed)"], rows,
        "The final episode per noise factor (empirical: mean ± sd over all executions):")


# -- timing -----------------------------------------------------------------------------------

@dataclass(frozen=True)
class Timing:
    """timing: the content of ``timing/timing.json`` (see ``harness.runs.timing``)."""

    experiment: Experiment
    tables: dict[str, Any]


def collect_timing(experiment: Experiment) -> Timing:
    tables = read_json(experiment.job_dir("timing") / "timing.json",
                       f"job timing of {experiment.folder}")
    for key in ("dynamics", "policy"):
        if not isinstance(tables.get(key), dict):
            raise ValueError(f"{experiment.job_dir('timing') / 'timing.json'} lacks its "
                             f"{key!r} table; the report needs it")
    return Timing(experiment, tables)


def _series(table: dict[str, Any], variable: str) -> tuple[np.ndarray, np.ndarray]:
    values = table.get(f"per_evaluation_s_vs_{variable}") or {}
    pairs = sorted((float(size), float(s)) for size, s in values.items())
    return np.array([p[0] for p in pairs]), np.array([p[1] for p in pairs])


STATED = {"dynamics": {"N": "1 (O(D N M^2))", "M": "2 (O(D N M^2))"},
          "policy": {"M": "2 (O(M^2 D^2 (D+F)^2 T))", "P": "2 (O(P^2 D^2 F^2 T))",
                     "T": "1 (linear in T)"},
          "dallaire": {"M": "1 (O(M D (D+F) T))", "P": "1 (O(P D F T))", "T": "1 (linear in T)"}}


def render_timing(data: Timing, out: Path, document: Document, measured: Measured) -> Arrays:
    tables = data.tables
    dynamics, policy = tables["dynamics"], tables["policy"]
    machine = tables.get("machine") or {}
    fixed = tables.get("fixed") or {}
    document.add(Heading(2, "Seconds per objective evaluation (timing experiment)"), Paragraph(
        "Median seconds of one evaluation (value and gradient, after compilation) of the "
        "Direct dynamics objective against the transitions N and the pseudo-inputs M, and of "
        "each method's policy objective against M, the RBF centres P and the horizon T; "
        "exponent: the slope of log time on log size. Measured on "
        f"{machine.get('cpu', 'an unrecorded CPU')} ({machine.get('platform', '?')}, "
        f"{machine.get('cores_per_process', '?')} core per process). Fixed sizes of the policy "
        f"runs: {', '.join(f'{k} = {v}' for k, v in fixed.items()) or 'not recorded'}."))
    arrays: Arrays = {}
    exponents: dict[tuple[str, str], float | None] = {}
    panels: dict[str, dict[str, tuple[np.ndarray, np.ndarray]]] = {}
    rows = []
    for variable in ("N", "M"):
        size, secs = _series(dynamics, variable)
        exponent = dynamics.get(f"exponent_{variable}")
        exponents[("dynamics", variable)] = exponent
        arrays[f"dynamics/{variable}"], arrays[f"dynamics/seconds_vs_{variable}"] = size, secs
        panels.setdefault(variable, {})["dynamics"] = (size, secs)
        rows.append(["dynamics (Direct)", variable, ", ".join(f"{s:g}" for s in size),
                     ", ".join(f"{s:.3g}" for s in secs), fmt(exponent),
                     STATED["dynamics"][variable]])
    for method, table in policy.items():
        for variable in ("M", "P", "T"):
            size, secs = _series(table, variable)
            exponent = table.get(f"exponent_{variable}")
            exponents[(method, variable)] = exponent
            arrays[f"{method}/{variable}"] = size
            arrays[f"{method}/seconds_vs_{variable}"] = secs
            panels.setdefault(variable, {})[method] = (size, secs)
            stated = STATED["dallaire" if method == "dallaire" else "policy"][variable]
            rows.append([fig.method_label(method), variable, ", ".join(f"{s:g}" for s in size),
                         ", ".join(f"{s:.3g}" for s in secs), fmt(exponent), stated])
    document.add(Table(["objective", "grows with", "sizes", "seconds per evaluation",
                        "fitted exponent", "paper's complexity (exponent)"], rows))
    path, relative = _figure_path(out, "timing_seconds_per_evaluation")
    fig.timing_figure(path, panels)
    document.add(Image(relative, "seconds per objective evaluation against size (log-log)"))
    measured.exponents = exponents
    return arrays


@dataclass(frozen=True)
class BenchmarkRun:
    """One finished learning-benchmark job, from its ``summary.jsonl`` alone (so a committed
    job folder may keep just ``config.json``, ``summary.jsonl`` and ``job.json``).

    Attributes: seed; episodes ``(E,)`` the learning episodes' numbers; window_mean ``(E,)``
    the evaluation's mean cost over t = T/2..T per
    learning episode; balanced ``(E,)`` its fraction of executions below the threshold;
    phase_s ``(E, 3)`` seconds of dynamics fit, policy search and execution with evaluation.
    """

    seed: int
    episodes: np.ndarray
    window_mean: np.ndarray
    balanced: np.ndarray
    phase_s: np.ndarray


@dataclass(frozen=True)
class LearningBenchmark:
    """learning-benchmark: row name -> (its row, its finished runs); the unfinished job ids."""

    experiment: Experiment
    rows: dict[str, tuple[Any, list[BenchmarkRun]]]
    unfinished: tuple[str, ...]


PHASES = ("dynamics_s", "policy_s", "execution_and_evaluation_s")


def collect_learning_benchmark(experiment: Experiment) -> LearningBenchmark:
    from harness.runs.experiments import BENCHMARK_ROWS

    rows: dict[str, tuple[Any, list[BenchmarkRun]]] = {}
    unfinished = []
    for row in BENCHMARK_ROWS:
        runs = []
        for seed in row.seeds_of(experiment.spec.seeds):
            job_id = f"{row.name}-seed{seed}"
            if job_id not in experiment.jobs:
                unfinished.append(job_id)
                continue
            learning = [s for s in read_summaries(experiment, job_id)
                        if s.get("kind") == "learning"]
            try:
                runs.append(BenchmarkRun(
                    seed, np.array([int(s["episode"]) for s in learning]),
                    np.array([s["evaluation"]["mean_second_half"] for s in learning]),
                    np.array([s["evaluation"]["balanced_fraction"] for s in learning]),
                    np.array([[s["timing"][p] for p in PHASES] for s in learning])))
            except (KeyError, TypeError) as error:
                raise ValueError(f"learning run {job_id} of {experiment.folder}: a summary "
                                 f"line lacks {error}") from error
        rows[row.name] = (row, runs)
    return LearningBenchmark(experiment, rows, tuple(unfinished))


def _median_first_text(first: list[int | None], episodes: int) -> str:
    """The median of the first-learnt episodes over every seed, a seed that never learnt
    counting as later than the last episode: ``"> N"`` when the median falls there."""
    if not first:
        return "—"
    median = float(np.median([np.inf if e is None else e for e in first]))
    return f"> {episodes}" if not np.isfinite(median) else fmt(median, 1)


def render_learning_benchmark(data: LearningBenchmark, out: Path, document: Document,
                              measured: Measured) -> Arrays:
    """The learning-benchmark section: its finding first, then the seeds learnt by each
    episode, the table of every row and the jobs not finished yet."""
    document.add(Heading(1, "Learning benchmark"), Paragraph(_benchmark_intro(data)),
                 Paragraph(_benchmark_finding(data)),
                 *_learnt_by_episode_images(data, out),
                 Table(["row", "method", "learnt", "95 % interval",
                        "median first episode (every seed; one that never learnt counts as "
                        "later than all)",
                        "first episode per seed", "episode time (dynamics / policy / evaluation)"],
                       [_benchmark_row(name, row, runs)
                        for name, (row, runs) in data.rows.items()],
                       "Seeds that learnt within the run's episodes:"),
                 *_unfinished_paragraphs(data.unfinished))
    return _benchmark_arrays(data)


def _first_learnt(runs: list[BenchmarkRun]) -> list[int | None]:
    """Per run, the first episode its evaluation fell below the threshold (None: never)."""
    return [first_below(r.episodes, r.window_mean) for r in runs]


def _phase_seconds(runs: list[BenchmarkRun]) -> np.ndarray:
    """``(E, 3)``: seconds of each phase (:data:`PHASES`) of every episode of every run."""
    return np.concatenate([r.phase_s for r in runs]) if runs else np.zeros((0, 3))


def _benchmark_intro(data: LearningBenchmark) -> str:
    """What each row runs, when a seed counts as learnt, and what the times are."""
    sizes = data.experiment.sizes
    return (
        f"Which learner configurations learn the swing-up: each row runs one method from a "
        f"random episode through {sizes.sweep_episodes} learning episode(s) per seed; a seed "
        f"*learnt* at the first episode whose evaluation "
        f"({data.experiment.config.learner.evaluation_executions} "
        f"executions) has a mean cost over t = T/2..T "
        f"below {BALANCED_COST:g}. Rows from `paper` down add one learner option each "
        f"(harness/runs/experiments.py, BENCHMARK_ROWS). Success intervals: 95 % "
        f"Clopper-Pearson. Times: median seconds per learning episode on one core.")


def _benchmark_finding(data: LearningBenchmark) -> str:
    """The section's finding: each row's success rate, against the target for a default."""
    rates = {name: _rate_text(sum(e is not None for e in _first_learnt(runs)), len(runs))
             for name, (_, runs) in data.rows.items() if runs}
    return ("**Finding.** Seeds that learnt within the episodes run (95 % interval): "
            + ("; ".join(f"`{name}` {rate}" for name, rate in rates.items()) or "no row run yet")
            + ". The target for a default learner: at least 9 of 10 seeds, as Filtered PILCO "
            "learnt by episode 7 in the paper.")


def _benchmark_row(name: str, row: Any, runs: list[BenchmarkRun]) -> list[str]:
    """One row's table cells: its success count and interval, first-learnt episodes and its
    median episode time split into phases."""
    first = _first_learnt(runs)
    learnt = [e for e in first if e is not None]
    cells = [name, f"{row.algorithm} k = {row.noise_factor:g}"]
    median_first = _median_first_text(first, max((len(r.window_mean) for r in runs), default=0))
    per_seed = ", ".join(f"{r.seed}: {_episode_text(e)}" for r, e in zip(runs, first, strict=True))
    if not runs:
        return [*cells, "not run", "—", median_first, per_seed, "—"]
    median = np.median(_phase_seconds(runs), axis=0)
    return [*cells, f"{len(learnt)}/{len(runs)}",
            _interval_text(success_interval(len(learnt), len(runs))), median_first, per_seed,
            f"{seconds(float(median.sum()))} ({seconds(median[0])} / {seconds(median[1])} / "
            f"{seconds(median[2])})"]


def _learnt_by_episode_images(data: LearningBenchmark, out: Path) -> list[Image]:
    """The figure of the fraction of each row's seeds learnt by each episode (none when no
    row has run)."""
    curves = {}
    for name, (_, runs) in data.rows.items():
        if runs:
            episodes = np.arange(1, max(len(r.window_mean) for r in runs) + 1)
            first = _first_learnt(runs)
            curves[name] = (episodes, np.array([np.mean([f is not None and f <= e
                                                         for f in first])
                                                for e in episodes]))
    if not curves:
        return []
    path, relative = _figure_path(out, "learning-benchmark_learnt_by_episode")
    fig.learnt_by_episode_figure(path, curves, "Seeds learnt by each episode")
    return [Image(relative, "the fraction of each row's seeds whose evaluation had "
                            f"fallen below {BALANCED_COST:g} by each learning episode")]


def _unfinished_paragraphs(unfinished: tuple[str, ...]) -> list[Paragraph]:
    """The jobs not finished yet, the first ten by name (none when all are finished)."""
    if not unfinished:
        return []
    more = len(unfinished) - 10
    return [Paragraph(
        f"Not finished yet ({len(unfinished)} jobs; the experiment resumes with the "
        f"same command): {', '.join(unfinished[:10])}"
        f"{f' and {more} more' if more > 0 else ''}.")]


def _benchmark_arrays(data: LearningBenchmark) -> Arrays:
    """The raw arrays of ``data/learning-benchmark.npz``, per row that ran: the window mean
    per seed and episode (NaN-padded to the longest run), the seeds and the phase seconds."""
    arrays: Arrays = {}
    for name, (_, runs) in data.rows.items():
        if runs:
            width = max(len(r.window_mean) for r in runs)
            pad = [np.pad(r.window_mean, (0, width - len(r.window_mean)),
                          constant_values=np.nan) for r in runs]
            arrays[f"{name}_window_mean"] = np.stack(pad)
            arrays[f"{name}_seeds"] = np.array([r.seed for r in runs])
            arrays[f"{name}_phase_s"] = _phase_seconds(runs)
    return arrays
