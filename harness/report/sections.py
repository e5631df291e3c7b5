"""One report section per experiment: ``collect_*`` reads and checks it all (a bad folder is refused
before anything is written); ``render_*`` draws, writes the blocks and returns the raw arrays."""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from algorithms.problem import CONTROL_TIMESTEP
from harness.report import figures as fig
from harness.report.document import Document, Heading, Image, Paragraph, Table
from harness.report.load import (
    Experiment,
    PolicyJob,
    RunData,
    read_arrays,
    read_json,
    read_policy_job,
    read_run,
    read_summaries,
)
from harness.report.paper import PAPER_GAIN, PAPER_Z_MIN, Measured
from harness.report.statistics import (
    BALANCED_COST,
    bootstrap_mean_interval,
    execution_summary,
    first_below,
    holm_adjusted,
    mean_sd,
    paired_window_test,
    policy_gain,
    ranksum_z,
    success_interval,
    window_minimum,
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


# -- common-dataset ---------------------------------------------------------------------------

@dataclass(frozen=True)
class CommonDataset:
    """The common-data-set experiment: the four methods' policy jobs and the data set.

    Attributes:
        jobs: method -> its policy job (paired executions: same n environments).
        dataset: episodes, seconds, N, M, P, T of the common data set.
        dataset_timing: wall time, dynamics and policy seconds of the data-set learning run.
        dynamics_s: wall time of the shared dynamics job's fit.
        steps: T.
    """

    experiment: Experiment
    jobs: dict[str, PolicyJob]
    dataset: dict[str, float]
    dataset_timing: dict[str, float]
    dynamics_s: float
    dynamics_job_s: float
    steps: int


def collect_common_dataset(experiment: Experiment) -> CommonDataset:
    jobs = {method: read_policy_job(experiment, f"policy-{method}") for method in PAPER_METHODS}
    shapes = {job.latent_cost.shape for job in jobs.values()}
    if len(shapes) != 1 or len(next(iter(shapes))) != 2:
        raise ValueError(f"the policy jobs of {experiment.folder} have evaluations of different "
                         f"shapes {sorted(shapes)}; they must be paired (n, T+1) arrays")
    steps = next(iter(shapes))[1] - 1
    what = f"job dataset of {experiment.folder}"
    config = read_json(experiment.job_dir("dataset") / "config.json", what)
    summaries = read_summaries(experiment, "dataset")
    learning = [s for s in summaries if s.get("kind") == "learning"]
    dynamics_record = experiment.jobs["dynamics"]
    result = dynamics_record.get("result") or {}
    inputs = read_arrays(experiment.job_dir("dynamics") / "dynamics.npz",
                         ("dynamics/model/inputs",), f"job dynamics of {experiment.folder}")
    dt = float((config.get("problem") or {}).get("dt", CONTROL_TIMESTEP))
    try:
        transitions = int(result["transitions"])
        dataset = {"episodes": int(result["trajectories"]), "seconds": transitions * dt,
                   "N": transitions, "M": int(inputs["dynamics/model/inputs"].shape[0]),
                   "P": int(np.asarray(jobs["filtered-pilco"].policy.centers).shape[0]),
                   "T": steps}
        dynamics_s = float((result.get("dynamics") or {}).get(
            "wall_time_s", dynamics_record["wall_time_s"]))
        dataset_timing = {
            "wall_s": float(experiment.jobs["dataset"]["wall_time_s"]),
            "dynamics_s": sum(float(s["timing"]["dynamics_s"]) for s in learning),
            "policy_s": sum(float(s["timing"]["policy_s"]) for s in learning)}
    except (KeyError, TypeError) as error:
        raise ValueError(f"{experiment.folder}: the dataset or dynamics job record lacks "
                         f"{error}; the report needs it") from error
    return CommonDataset(experiment, jobs, dataset, dataset_timing, dynamics_s,
                         float(dynamics_record.get("wall_time_s", 0.0)), steps)


def render_common_dataset(data: CommonDataset, out: Path, document: Document,
                          measured: Measured) -> Arrays:
    T, jobs = data.steps, data.jobs
    t = np.arange(T + 1)
    start = window_start(T)
    n = next(iter(jobs.values())).latent_cost.shape[0]
    summaries = {m: execution_summary(job.latent_cost) for m, job in jobs.items()}
    z = {m: ranksum_z(job.latent_cost, jobs["filtered-pilco"].latent_cost)
         for m, job in jobs.items() if m != "filtered-pilco"}
    z_min = {m: window_minimum(values) for m, values in z.items()}
    gains = {m: policy_gain(job.policy, job.goal) for m, job in jobs.items()}

    document.add(Heading(1, "Common data set (paper section 6.1)"), Paragraph(
        f"One PILCO learning run of 1 random + {data.experiment.sizes.dataset_episodes} "
        f"episodes collected the data ({data.dataset['episodes']:g} episodes, N = "
        f"{data.dataset['N']:g} transitions, {data.dataset['seconds']:.3g} s of interaction); "
        "one dynamics model was learnt from all of it (Direct method, M = "
        f"{data.dataset['M']:g} pseudo-inputs); each method optimised its policy (P = "
        f"{data.dataset['P']:g} RBF centres) from the same random start with its own "
        f"prediction and was executed n = {n} times in the same n environments (paired). "
        f"Horizon T = {T}; the window of the statistics is t = {start}..{T}."))
    conclusion_at = len(document.blocks)  # the finding opens the section, once computed
    path, relative = _figure_path(out, "common-dataset_fig5_predicted_cost")
    fig.band_figure(path, [_method_band(m, i, t, job.predicted_cost_mean,
                                        np.sqrt(np.maximum(job.predicted_cost_var, 0.0)))
                           for i, (m, job) in enumerate(jobs.items())],
                    "Predicted cost per timestep (paper Fig. 5)", "timestep t", "cost", start)
    document.add(Image(relative, "paper Fig. 5: predicted cost per timestep, mean ± 1 sd of "
                                 "each method's own prediction (Dallaire's MAP prediction has "
                                 "no variance; PILCO and Deisenroth & Peters make the same "
                                 "prediction, so their curves coincide: solid and dotted)"))
    path, relative = _figure_path(out, "common-dataset_fig6_empirical_cost")
    fig.band_figure(path, [_method_band(m, i, t, *mean_sd(job.latent_cost))
                           for i, (m, job) in enumerate(jobs.items())],
                    "Empirical cost per timestep (paper Fig. 6)", "timestep t", "cost", start)
    document.add(Image(relative, f"paper Fig. 6: empirical cost per timestep, mean ± 1 sd "
                                 f"over the n = {n} executions"))
    document.add(Table(
        ["method", "predicted total cost", "empirical total cost (mean ± sd)",
         f"mean empirical cost t = {start}..{T}", f"fraction balanced (< {BALANCED_COST:g})",
         "policy optimisation (s)", "iterations"],
        [[fig.method_label(m), fmt(job.predicted_total),
          pm(summaries[m]["total_mean"], summaries[m]["total_sd"]),
          fmt(summaries[m]["window_mean"], 3), fmt(summaries[m]["balanced_fraction"]),
          seconds(job.policy_s), str(job.iterations)] for m, job in jobs.items()],
        "Per method (total cost: the sum of the costs over t = 0..T; balanced: an execution "
        "whose mean cost over the window is below 0.2; the optimisation time includes JAX "
        "compilation where the persistent cache did not hold it):"))

    document.add(Heading(2, "Wilcoxon rank-sum test"), Paragraph(
        "At every timestep t, `scipy.stats.ranksums(other_costs[:, t], filtered_costs[:, t])"
        ".statistic` over the n executions of each method (positive: Filtered PILCO's costs "
        f"are lower; |z| > 1.96 is significant at 5 %). The table gives its minimum over "
        f"t = {start}..{T}."))
    document.add(Table(
        ["Filtered PILCO vs", f"min z, t = {start}..{T}", "at t", f"z at t = {T}",
         "paper min z"],
        [[fig.method_label(m), fmt(z_min[m]), str(start + int(np.argmin(values[start:]))),
          fmt(float(values[-1])), fmt(PAPER_Z_MIN.get(m))] for m, values in z.items()]))
    path, relative = _figure_path(out, "common-dataset_wilcoxon_z")
    fig.z_figure(path, t, z, start)
    document.add(Image(relative, "Wilcoxon rank-sum z of each method's costs against "
                                 "Filtered PILCO's, per timestep"))
    tests = {m: paired_window_test(job.latent_cost, jobs["filtered-pilco"].latent_cost)
             for m, job in jobs.items() if m != "filtered-pilco"}
    adjusted = dict(zip(tests, holm_adjusted([r["pvalue"] for r in tests.values()]),
                        strict=True))
    document.add(Heading(2, "Pre-specified paired test"), Paragraph(
        f"The per-timestep z above is the paper's statistic; its minimum over a window is "
        f"not a test with a known error rate. The test fixed in advance for each comparison: "
        f"the Wilcoxon signed-rank test (`scipy.stats.wilcoxon`, two-sided) of each "
        f"execution's mean cost over t = {start}..{T}, paired by execution (the methods ran "
        f"in the same n = {n} environments), with Holm's correction over the "
        f"{len(tests)} comparisons (`statsmodels.stats.multitest.multipletests`)."))
    document.add(Table(
        ["Filtered PILCO vs", "median paired difference (other − Filtered PILCO)",
         "signed-rank statistic", "p", "Holm-adjusted p", "significant at 5 %"],
        [[fig.method_label(m), fmt(r["median_difference"], 3), fmt(r["statistic"], 1),
          f"{r['pvalue']:.2g}", f"{adjusted[m]:.2g}",
          "yes" if adjusted[m] < 0.05 else "no"] for m, r in tests.items()]))

    windows = {m: summaries[m]["window_mean"] for m in jobs}
    document.blocks.insert(conclusion_at, Paragraph(
        _common_dataset_finding(windows, tests, adjusted, z_min, f"t = {start}..{T}")))
    same = _same_policy(jobs["pilco"].policy, jobs["deisenroth-peters"].policy)
    document.add(Heading(2, "Linearised policy gain at the goal"), Paragraph(
        "d u / d theta (N/rad) of the deterministic policy `policy_action(policy, x)` at the "
        "upright goal x = [0, 0, 0, 0], by `jax.grad` (theta = 0 upright; a negative gain "
        "pushes the cart under a falling pole). PILCO and Deisenroth & Peters optimise the same "
        "prediction from the same start: their optimised policies are "
        f"{'identical' if same else 'different (they should be identical)'} here."))
    document.add(Table(["method", "d u / d theta (N/rad)", "paper"],
                       [[fig.method_label(m), fmt(gains[m], 1), fmt(PAPER_GAIN.get(m), 1)]
                        for m in jobs]))

    measured.z_min, measured.gains, measured.dataset = z_min, gains, dict(data.dataset)
    measured.hours = {"dataset": data.dataset_timing["wall_s"] / 3600.0,
                      "policy": float(np.mean([job.policy_s for job in jobs.values()])) / 3600}
    arrays: Arrays = {"methods": np.array(list(jobs)), "t": t, "window_start": np.array(start)}
    for m, job in jobs.items():
        arrays[f"{m}/latent_cost"] = job.latent_cost
        arrays[f"{m}/predicted_cost_mean"] = job.predicted_cost_mean
        arrays[f"{m}/predicted_cost_var"] = job.predicted_cost_var
        arrays[f"{m}/predicted_total"] = np.array(job.predicted_total)
        arrays[f"{m}/policy_gain"] = np.array(gains[m])
        if m in z:
            arrays[f"z/{m}"] = z[m]
            arrays[f"paired_test/{m}"] = np.array([tests[m]["median_difference"],
                                                   tests[m]["statistic"], tests[m]["pvalue"],
                                                   adjusted[m]])
    return arrays


def _common_dataset_finding(windows: dict[str, float], tests: dict[str, dict],
                            adjusted: dict[str, float], z_min: dict[str, float],
                            window: str) -> str:
    """The common data set's finding in numbers, against the paper's claim."""
    best = min(windows, key=windows.get)
    costs = ", ".join(f"{fig.method_label(m)} {value:.3f}" for m, value in windows.items())
    verdicts = []
    for m, result in tests.items():
        lower = "lower" if result["median_difference"] > 0 else "not lower"
        verdicts.append(f"{fig.method_label(m)} p = {adjusted[m]:.2g} (Filtered PILCO {lower})")
    zs = ", ".join(f"{z_min[m]:.2f}" for m in PAPER_Z_MIN if m in z_min)
    return (f"**Finding.** Mean cost over {window} (lower is better): {costs}; lowest: "
            f"{fig.method_label(best)}. Filtered PILCO against each other method (paired "
            f"signed-rank test, Holm-adjusted): {'; '.join(verdicts)}. The paper: Filtered "
            f"PILCO significantly best, min rank-sum z 4.99, 8.08, 3.51 against PILCO, "
            f"Dallaire, Deisenroth & Peters; here {zs}.")


def _same_policy(first: Any, second: Any) -> bool:
    return all(np.array_equal(np.asarray(getattr(first, name)), np.asarray(getattr(second, name)))
               for name in ("centers", "weights", "lengthscales"))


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


def render_full_rl(data: FullRL, out: Path, document: Document, measured: Measured) -> Arrays:
    runs = data.runs
    seeds = sorted({run.seed for group in runs.values() for run in group})
    noise = next(iter(runs.values()))[0].noise_factor
    steps = next(iter(runs.values()))[0].mean_cost.shape[1] - 1
    start = window_start(steps)
    episodes = {m: group[0].episodes for m, group in runs.items()}
    predicted = {m: _stack(group, "predicted_total") for m, group in runs.items()}  # (S, E)
    empirical = {m: _stack(group, "total_cost").mean(axis=2) for m, group in runs.items()}
    window = {m: _stack(group, "window_mean").mean(axis=2) for m, group in runs.items()}

    document.add(Heading(1, "Full reinforcement learning (paper section 6.2)"), Paragraph(
        f"Each method learnt from its own data at noise factor k = {noise:g}: 1 random episode, "
        f"then {len(next(iter(episodes.values())))} learning episodes, for {len(seeds)} seed(s) "
        f"({', '.join(map(str, seeds))}); each episode's controller was evaluated on "
        f"{next(iter(runs.values()))[0].total_cost.shape[1]} executions. Loss: the sum of the "
        f"costs over t = 0..{steps}. Bands: mean ± 1 standard error over the seeds (the "
        f"paper's Fig. 8), thin lines: each seed; tables: mean ± 1 sd."))
    conclusion_at = len(document.blocks)  # the finding opens the section, once computed
    path, relative = _figure_path(out, "full-rl_fig7_predicted_loss")
    fig.band_figure(path, [_method_band(m, i, episodes[m], *mean_se(predicted[m]),
                                        members=predicted[m]) for i, m in enumerate(runs)],
                    "Predicted loss per episode (paper Fig. 7)", "episode", "predicted loss",
                    markers=True)
    document.add(Image(relative, "paper Fig. 7: predicted loss (the optimised policy's "
                                 "predicted total cost) per episode, mean ± 1 standard error "
                                 "over seeds; thin lines: each seed"))
    path, relative = _figure_path(out, "full-rl_fig8_empirical_loss")
    fig.band_figure(path, [_method_band(m, i, episodes[m], *mean_se(empirical[m]),
                                        members=empirical[m]) for i, m in enumerate(runs)],
                    "Empirical loss per episode (paper Fig. 8)", "episode", "empirical loss",
                    markers=True)
    document.add(Image(relative, "paper Fig. 8: empirical loss (mean over the evaluation's "
                                 "executions) per episode, mean ± 1 standard error over seeds "
                                 "as the paper's; thin lines: each seed"))
    learnt = {m: first_below(episodes[m], window[m].mean(axis=0)) for m in runs}
    per_seed = {m: {run.seed: first_below(episodes[m], window[m][i])
                    for i, run in enumerate(group)} for m, group in runs.items()}
    document.add(Table(
        ["method", *[f"seed {s}" for s in seeds], "seed-mean curve", "seeds that learnt"],
        [[fig.method_label(m),
          *[_episode_text(per_seed[m][s]) if s in per_seed[m] else "—" for s in seeds],
          _episode_text(learnt[m]),
          f"{sum(e is not None for e in per_seed[m].values())}/{len(group)}"]
         for m, group in runs.items()],
        f"First episode at which the mean cost over t = {start}..{steps} (mean over the "
        f"executions) fell below {BALANCED_COST:g} (episode 0 is the random one):"))
    document.add(Table(
        ["method", "seeds", "final predicted loss", "final empirical loss",
         f"final mean cost t = {start}..{steps}", "final fraction balanced"],
        [[fig.method_label(m), str(len(group)), pm(*mean_sd(predicted[m][:, -1])),
          pm(*mean_sd(empirical[m][:, -1])), fmt(float(window[m][:, -1].mean()), 3),
          fmt(float(np.mean(_stack(group, "window_mean")[:, -1] < BALANCED_COST)))]
         for m, group in runs.items()],
        "The final episode (mean ± sd over seeds; balanced over all executions of all seeds):"))
    final_empirical = {m: empirical[m][:, -1] for m in runs}
    document.add(Table(
        ["method", "seeds below 0.2 at each episode", "final episode: rate (95 % interval)",
         "final empirical loss: mean (95 % bootstrap interval)"],
        [[fig.method_label(m),
          " ".join(str(int(np.sum(window[m][:, e] < BALANCED_COST)))
                   for e in range(window[m].shape[1])),
          _rate_text(int(np.sum(window[m][:, -1] < BALANCED_COST)), len(group)),
          f"{fmt(float(final_empirical[m].mean()))} "
          f"({_interval_text(bootstrap_mean_interval(final_empirical[m]))})"]
         for m, group in runs.items()],
        f"Success per episode: the number of seeds whose evaluation's mean cost over "
        f"t = {start}..{steps} is below {BALANCED_COST:g} (Clopper-Pearson interval of the "
        f"final rate; percentile bootstrap over seeds, `scipy.stats.bootstrap`):"))
    document.blocks.insert(conclusion_at, Paragraph(
        f"**Finding.** Seeds that learnt (evaluation mean cost over t = {start}..{steps} "
        f"below {BALANCED_COST:g}) by the last of the {len(next(iter(episodes.values())))} "
        f"episodes: " + ", ".join(
            f"{fig.method_label(m)} "
            f"{_rate_text(sum(e is not None for e in per_seed[m].values()), len(group))}"
            for m, group in runs.items())
        + "; first episode of the seed-mean curve below it: " + ", ".join(
            f"{fig.method_label(m)} {_episode_text(learnt[m])}" for m in runs)
        + ". The paper: Filtered PILCO learnt by episode 7 at k = 3, the others later or "
        "not at all."))
    if "filtered-pilco" in runs:
        measured.learnt = (learnt["filtered-pilco"], noise, len(runs["filtered-pilco"]),
                           len(episodes["filtered-pilco"]))
    arrays = _run_arrays([run for group in runs.values() for run in group])
    arrays["methods"], arrays["seeds"] = np.array(list(runs)), np.array(seeds)
    return arrays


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


def render_noise_sweep(data: NoiseSweep, out: Path, document: Document,
                       measured: Measured) -> Arrays:
    runs = data.runs
    levels = sorted({k for _, k in runs})
    methods = sorted({m for m, _ in runs}, key=_method_rank)
    colors = {m: fig.method_color(m, i) for i, m in enumerate(methods)}
    steps = next(iter(runs.values()))[0].mean_cost.shape[1] - 1
    start = window_start(steps)
    pooled = {key: np.concatenate(list(_stack(group, "total_cost")), axis=1)  # (E, S n)
              for key, group in runs.items()}
    predicted = {key: _stack(group, "predicted_total") for key, group in runs.items()}
    seeds = sorted({run.seed for group in runs.values() for run in group})

    document.add(Heading(1, "Noise sweep (paper section 6.3)"), Paragraph(
        f"PILCO and Filtered PILCO learning at noise factors k = "
        f"{', '.join(f'{k:g}' for k in levels)} for {len(seeds)} seed(s); "
        f"{len(next(iter(runs.values()))[0].episodes)} learning episode(s) each. Bands and "
        "error bars: ± 1 sd over all executions of all seeds (empirical) or over seeds "
        "(predicted)."))
    conclusion_at = len(document.blocks)  # the conclusion opens the section, once known
    panels = {f"k = {k:g}": [_method_band(m, i, runs[(m, k)][0].episodes,
                                          *mean_sd(pooled[(m, k)], axis=1))
                             for i, m in enumerate(methods) if (m, k) in runs] for k in levels}
    path, relative = _figure_path(out, "noise-sweep_fig9_empirical_loss")
    fig.panels_figure(path, panels, "Empirical loss per episode (paper Fig. 9)", "episode",
                      "empirical loss")
    document.add(Image(relative, "paper Fig. 9: empirical loss per episode for each noise "
                                 "factor k, PILCO against Filtered PILCO"))
    bands = []
    for m in methods:
        ks = np.array([k for k in levels if (m, k) in runs])
        final = [mean_sd(pooled[(m, k)][-1]) for k in ks]
        bands.append(fig.Band(f"{fig.method_label(m)}, empirical", ks,
                              np.array([f[0] for f in final]), np.array([f[1] for f in final]),
                              colors[m], "-", fig.method_style(m)[1]))
        final = [mean_sd(predicted[(m, k)][:, -1]) for k in ks]
        bands.append(fig.Band(f"{fig.method_label(m)}, predicted", ks,
                              np.array([f[0] for f in final]), np.array([f[1] for f in final]),
                              colors[m], "--", fig.method_style(m)[1]))
    path, relative = _figure_path(out, "noise-sweep_fig10_final_loss")
    fig.sweep_figure(path, bands, "Final-episode loss against noise (paper Fig. 10)")
    document.add(Image(relative, "paper Fig. 10: final-episode empirical (solid) and predicted "
                                 "(dashed) loss against the noise factor k"))
    rows = []
    for (m, k), group in runs.items():
        windows = _stack(group, "window_mean")[:, -1]  # (S, n)
        rows.append([f"{k:g}", fig.method_label(m), str(len(group)),
                     pm(*mean_sd(predicted[(m, k)][:, -1])), pm(*mean_sd(pooled[(m, k)][-1])),
                     fmt(float(windows.mean()), 3), fmt(float(np.mean(windows < BALANCED_COST))),
                     ", ".join(_episode_text(first_below(r.episodes, r.window_mean.mean(axis=1)))
                               for r in group)])
    document.add(Table(
        ["k", "method", "seeds", "final predicted loss", "final empirical loss",
         f"final mean cost t = {start}..{steps}", "final fraction balanced",
         "first episode below 0.2 (per seed)"], rows,
        "The final episode per noise factor (empirical: mean ± sd over all executions):"))
    if {"pilco", "filtered-pilco"} <= set(methods):
        measured.sweep = {k: (float(pooled[("pilco", k)][-1].mean()),
                              float(pooled[("filtered-pilco", k)][-1].mean()))
                          for k in levels if ("pilco", k) in runs
                          and ("filtered-pilco", k) in runs}
        document.blocks.insert(conclusion_at, Paragraph(_sweep_conclusion(measured.sweep)))
    arrays = _run_arrays([run for group in runs.values() for run in group])
    arrays["methods"], arrays["noise_levels"] = np.array(methods), np.array(levels)
    arrays["seeds"] = np.array(seeds)
    return arrays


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
    sizes = data.experiment.sizes
    document.add(Heading(1, "Learning benchmark"), Paragraph(
        f"Which learner configurations learn the swing-up: each row runs one method from a "
        f"random episode through {sizes.sweep_episodes} learning episode(s) per seed; a seed "
        f"*learnt* at the first episode whose evaluation "
        f"({data.experiment.config.learner.evaluation_executions} "
        f"executions) has a mean cost over t = T/2..T "
        f"below {BALANCED_COST:g}. Rows from `paper` down add one learner option each "
        f"(harness/runs/experiments.py, BENCHMARK_ROWS). Success intervals: 95 % "
        f"Clopper-Pearson. Times: median seconds per learning episode on one core."))
    conclusion_at = len(document.blocks)
    table, arrays, rates = [], {}, {}
    for name, (row, runs) in data.rows.items():
        first = [first_below(r.episodes, r.window_mean) for r in runs]
        learnt = [e for e in first if e is not None]
        low, high = success_interval(len(learnt), len(runs))
        if runs:
            rates[name] = _rate_text(len(learnt), len(runs))
        phases = np.concatenate([r.phase_s for r in runs]) if runs else np.zeros((0, 3))
        median = np.median(phases, axis=0) if len(phases) else np.full(3, np.nan)
        table.append([
            name, f"{row.algorithm} k = {row.noise_factor:g}",
            f"{len(learnt)}/{len(runs)}" if runs else "not run",
            _interval_text((low, high)) if runs else "—",
            _median_first_text(first, max((len(r.window_mean) for r in runs), default=0)),
            ", ".join(f"{r.seed}: {_episode_text(e)}" for r, e in zip(runs, first, strict=True)),
            f"{seconds(float(median.sum()))} ({seconds(median[0])} / {seconds(median[1])} / "
            f"{seconds(median[2])})" if runs else "—"])
        if runs:
            width = max(len(r.window_mean) for r in runs)
            pad = [np.pad(r.window_mean, (0, width - len(r.window_mean)),
                          constant_values=np.nan) for r in runs]
            arrays[f"{name}_window_mean"] = np.stack(pad)
            arrays[f"{name}_seeds"] = np.array([r.seed for r in runs])
            arrays[f"{name}_phase_s"] = phases
    curves = {}
    for name, (_, runs) in data.rows.items():
        if runs:
            episodes = np.arange(1, max(len(r.window_mean) for r in runs) + 1)
            first = [first_below(r.episodes, r.window_mean) for r in runs]
            curves[name] = (episodes, np.array([np.mean([f is not None and f <= e
                                                         for f in first])
                                                for e in episodes]))
    if curves:
        path, relative = _figure_path(out, "learning-benchmark_learnt_by_episode")
        fig.learnt_by_episode_figure(path, curves, "Seeds learnt by each episode")
        document.add(Image(relative, "the fraction of each row's seeds whose evaluation had "
                                     f"fallen below {BALANCED_COST:g} by each learning episode"))
    document.add(Table(
        ["row", "method", "learnt", "95 % interval",
         "median first episode (every seed; one that never learnt counts as later than all)",
         "first episode per seed", "episode time (dynamics / policy / evaluation)"], table,
        "Seeds that learnt within the run's episodes:"))
    document.blocks.insert(conclusion_at, Paragraph(
        "**Finding.** Seeds that learnt within the episodes run (95 % interval): "
        + ("; ".join(f"`{name}` {rate}" for name, rate in rates.items()) or "no row run yet")
        + ". The target for a default learner: at least 9 of 10 seeds, as Filtered PILCO "
        "learnt by episode 7 in the paper."))
    if data.unfinished:
        shown = ", ".join(data.unfinished[:10])
        more = len(data.unfinished) - 10
        document.add(Paragraph(
            f"Not finished yet ({len(data.unfinished)} jobs; the experiment resumes with the "
            f"same command): {shown}{f' and {more} more' if more > 0 else ''}."))
    return arrays
