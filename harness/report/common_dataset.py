"""The report's common-data-set section (paper section 6.1).

Per data set (one per seed of the experiment; job names:
:func:`~harness.runs.experiments.common_dataset_job_id`): one PILCO run collected the data,
one Direct fit on all of it is the shared model, and each of the four methods optimised its
policy on that model and was executed in the same ``n`` environments, so the methods' costs
are paired. The paper had one data set, so its statistics have no spread; with several data
sets the section opens with each statistic over them (mean, 95 % Student-t interval, range)
and then shows the first data set in detail.
"""

from __future__ import annotations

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
    read_arrays,
    read_json,
    read_policy_job,
    read_summaries,
)
from harness.report.paper import PAPER_GAIN, PAPER_Z_MIN, Measured
from harness.report.sections import Arrays, _figure_path, _method_band, fmt, pm, seconds
from harness.report.statistics import (
    BALANCED_COST,
    execution_summary,
    holm_adjusted,
    mean_interval,
    mean_sd,
    paired_window_test,
    policy_gain,
    ranksum_z,
    window_minimum,
    window_start,
)
from harness.runs.experiments import PAPER_METHODS, common_dataset_job_id


@dataclass(frozen=True)
class CommonDataset:
    """One data set of the common-data-set experiment: its four policy jobs and the data.

    Attributes:
        seed: the data set's seed.
        jobs: method -> its policy job (paired executions: same n environments).
        dataset: episodes, seconds, N, M, P, T of the data set.
        dataset_timing: wall time, dynamics and policy seconds of the data-set learning run.
        dynamics_s: seconds of the shared dynamics job's fit; dynamics_job_s: its wall time.
        steps: T.
    """

    seed: int
    jobs: dict[str, PolicyJob]
    dataset: dict[str, float]
    dataset_timing: dict[str, float]
    dynamics_s: float
    dynamics_job_s: float
    steps: int


@dataclass(frozen=True)
class CommonDatasets:
    """The common-data-set experiment: seed -> :class:`CommonDataset`, in the experiment's
    seed order (the first is the one shown in detail)."""

    experiment: Experiment
    sets: dict[int, CommonDataset]

    @property
    def first(self) -> CommonDataset:
        return next(iter(self.sets.values()))


def collect_common_dataset(experiment: Experiment) -> CommonDatasets:
    """Every data set of ``experiment``, read and checked (a missing file is refused)."""
    return CommonDatasets(experiment, {seed: _collect_one_dataset(experiment, seed)
                                       for seed in experiment.spec.seeds})


def _collect_one_dataset(experiment: Experiment, seed: int) -> CommonDataset:
    name = {key: common_dataset_job_id(key, seed) for key in ("dataset", "dynamics")}
    jobs = {method: read_policy_job(experiment, common_dataset_job_id(f"policy-{method}", seed))
            for method in PAPER_METHODS}
    shapes = {job.latent_cost.shape for job in jobs.values()}
    if len(shapes) != 1 or len(next(iter(shapes))) != 2:
        raise ValueError(f"the policy jobs of {experiment.folder} (seed {seed}) have "
                         f"evaluations of different shapes {sorted(shapes)}; they must be "
                         "paired (n, T+1) arrays")
    steps = next(iter(shapes))[1] - 1
    what = f"job {name['dataset']} of {experiment.folder}"
    config = read_json(experiment.job_dir(name["dataset"]) / "config.json", what)
    learning = [s for s in read_summaries(experiment, name["dataset"])
                if s.get("kind") == "learning"]
    dynamics_record = experiment.jobs[name["dynamics"]]
    result = dynamics_record.get("result") or {}
    inputs = read_arrays(experiment.job_dir(name["dynamics"]) / "dynamics.npz",
                         ("dynamics/model/inputs",),
                         f"job {name['dynamics']} of {experiment.folder}")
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
            "wall_s": float(experiment.jobs[name["dataset"]]["wall_time_s"]),
            "dynamics_s": sum(float(s["timing"]["dynamics_s"]) for s in learning),
            "policy_s": sum(float(s["timing"]["policy_s"]) for s in learning)}
    except (KeyError, TypeError) as error:
        raise ValueError(f"{experiment.folder}: the {name['dataset']} or {name['dynamics']} "
                         f"job record lacks {error}; the report needs it") from error
    return CommonDataset(seed, jobs, dataset, dataset_timing, dynamics_s,
                         float(dynamics_record.get("wall_time_s", 0.0)), steps)


@dataclass(frozen=True)
class CommonDatasetStatistics:
    """What the common-data-set section reports, computed once from the policy jobs.

    Attributes:
        t: the timesteps ``0..T``; start: the first timestep of the window ``T/2..T``;
        n: the executions per method (the same n environments for every method).
        summaries: method -> :func:`~harness.report.statistics.execution_summary`.
        z: other method -> rank-sum z per timestep against Filtered PILCO; z_min: its minimum
            over the window.
        gains: method -> d u / d theta of its policy at the goal (N/rad).
        tests: other method -> the paired signed-rank test of the window means against
            Filtered PILCO; adjusted: its Holm-adjusted p.
    """

    t: np.ndarray
    start: int
    n: int
    summaries: dict[str, dict[str, float]]
    z: dict[str, np.ndarray]
    z_min: dict[str, float]
    gains: dict[str, float]
    tests: dict[str, dict[str, float]]
    adjusted: dict[str, float]

    @property
    def window(self) -> str:
        """The window of the statistics, as the text writes it."""
        return f"t = {self.start}..{len(self.t) - 1}"


def _common_dataset_statistics(data: CommonDataset) -> CommonDatasetStatistics:
    """Every statistic of the section: per-method summaries, the per-timestep rank-sum z and
    the paired tests against Filtered PILCO, and the policy gains."""
    jobs = data.jobs
    filtered = jobs["filtered-pilco"].latent_cost
    others = {m: job for m, job in jobs.items() if m != "filtered-pilco"}
    z = {m: ranksum_z(job.latent_cost, filtered) for m, job in others.items()}
    tests = {m: paired_window_test(job.latent_cost, filtered) for m, job in others.items()}
    adjusted = dict(zip(tests, holm_adjusted([r["pvalue"] for r in tests.values()]),
                        strict=True))
    return CommonDatasetStatistics(
        t=np.arange(data.steps + 1), start=window_start(data.steps),
        n=next(iter(jobs.values())).latent_cost.shape[0],
        summaries={m: execution_summary(job.latent_cost) for m, job in jobs.items()},
        z=z, z_min={m: window_minimum(values) for m, values in z.items()},
        gains={m: policy_gain(job.policy, job.goal) for m, job in jobs.items()},
        tests=tests, adjusted=adjusted)


def render_common_dataset(data: CommonDatasets, out: Path, document: Document,
                          measured: Measured) -> Arrays:
    """The common-data-set section (paper section 6.1): with several data sets, each
    statistic's spread over them first; then the (first) data set's finding, its cost figures
    and per-method table, the rank-sum z, the paired test and the policy gains."""
    stats = {seed: _common_dataset_statistics(one) for seed, one in data.sets.items()}
    first = data.first
    first_stats = stats[first.seed]
    document.add(Heading(1, "Common data set (paper section 6.1)"),
                 Paragraph(_common_dataset_intro(data, first_stats)))
    level = 2
    spread = _spread(stats) if len(data.sets) > 1 else None
    if spread is not None:
        document.add(Paragraph(_spread_finding(spread)), *_spread_blocks(spread),
                     Heading(2, f"The data set of seed {first.seed} in detail"))
        level = 3
    document.add(Paragraph(_common_dataset_finding(first_stats, len(data.sets) > 1)),
                 *_common_dataset_cost_figures(first, first_stats, out),
                 _common_dataset_method_table(first, first_stats),
                 *_wilcoxon_blocks(first_stats, out, level),
                 *_paired_test_blocks(first_stats, level),
                 *_policy_gain_blocks(first, first_stats, level))
    _record_common_dataset(data, stats, measured)
    arrays = _common_dataset_arrays(first, first_stats)
    for seed, one in list(data.sets.items())[1:]:
        arrays.update({f"seed{seed}/{key}": value
                       for key, value in _common_dataset_arrays(one, stats[seed]).items()})
    if spread is not None:
        arrays.update(_spread_arrays(spread))
    return arrays


def _common_dataset_intro(data: CommonDatasets, stats: CommonDatasetStatistics) -> str:
    """How the data sets were collected and the policies optimised and executed."""
    dataset, count = data.first.dataset, len(data.sets)
    each = ("One PILCO learning run" if count == 1 else
            f"{count} data sets (seeds {', '.join(map(str, data.sets))}), each made alike: "
            "one PILCO learning run")
    return (
        f"{each} of 1 random + {data.experiment.sizes.dataset_episodes} "
        f"episodes collected the data ({dataset['episodes']:g} episodes, N = "
        f"{dataset['N']:g} transitions, {dataset['seconds']:.3g} s of interaction); "
        "one dynamics model was learnt from all of it (Direct method, M = "
        f"{dataset['M']:g} pseudo-inputs); each method optimised its policy (P = "
        f"{dataset['P']:g} RBF centres) from the same random start with its own "
        f"prediction and was executed n = {stats.n} times in the same n environments (paired). "
        f"Horizon T = {data.first.steps}; the window of the statistics is {stats.window}.")


def _common_dataset_cost_figures(data: CommonDataset, stats: CommonDatasetStatistics,
                                 out: Path) -> list[Image]:
    """Paper Fig. 5 (each method's predicted cost) and Fig. 6 (the empirical cost)."""
    jobs, t, start = data.jobs, stats.t, stats.start
    path, fig5 = _figure_path(out, "common-dataset_fig5_predicted_cost")
    fig.band_figure(path, [_method_band(m, i, t, job.predicted_cost_mean,
                                        np.sqrt(np.maximum(job.predicted_cost_var, 0.0)))
                           for i, (m, job) in enumerate(jobs.items())],
                    fig.Labels("Predicted cost per timestep (paper Fig. 5)", "timestep t",
                               "cost"), start)
    path, fig6 = _figure_path(out, "common-dataset_fig6_empirical_cost")
    fig.band_figure(path, [_method_band(m, i, t, *mean_sd(job.latent_cost))
                           for i, (m, job) in enumerate(jobs.items())],
                    fig.Labels("Empirical cost per timestep (paper Fig. 6)", "timestep t",
                               "cost"), start)
    return [Image(fig5, "paper Fig. 5: predicted cost per timestep, mean ± 1 sd of "
                        "each method's own prediction (Dallaire's MAP prediction has "
                        "no variance; PILCO and Deisenroth & Peters make the same "
                        "prediction, so their curves coincide: solid and dotted)"),
            Image(fig6, f"paper Fig. 6: empirical cost per timestep, mean ± 1 sd "
                        f"over the n = {stats.n} executions")]


def _common_dataset_method_table(data: CommonDataset, stats: CommonDatasetStatistics) -> Table:
    """Per method: predicted and empirical total cost, window cost, balanced fraction, time."""
    summaries = stats.summaries
    return Table(
        ["method", "predicted total cost", "empirical total cost (mean ± sd)",
         f"mean empirical cost {stats.window}", f"fraction balanced (< {BALANCED_COST:g})",
         "policy optimisation (s)", "iterations"],
        [[fig.method_label(m), fmt(job.predicted_total),
          pm(summaries[m]["total_mean"], summaries[m]["total_sd"]),
          fmt(summaries[m]["window_mean"], 3), fmt(summaries[m]["balanced_fraction"]),
          seconds(job.policy_s), str(job.iterations)] for m, job in data.jobs.items()],
        "Per method (total cost: the sum of the costs over t = 0..T; balanced: an execution "
        "whose mean cost over the window is below 0.2; the optimisation time includes JAX "
        "compilation where the persistent cache did not hold it):")


def _wilcoxon_blocks(stats: CommonDatasetStatistics, out: Path, level: int) -> list[Any]:
    """The paper's statistic: the per-timestep rank-sum z, its table and figure."""
    start, T = stats.start, len(stats.t) - 1
    path, relative = _figure_path(out, "common-dataset_wilcoxon_z")
    fig.z_figure(path, stats.t, stats.z, start)
    return [
        Heading(level, "Wilcoxon rank-sum test"), Paragraph(
            "At every timestep t, `scipy.stats.ranksums(other_costs[:, t], "
            "filtered_costs[:, t]).statistic` over the n executions of each method (positive: "
            "Filtered PILCO's costs are lower; |z| > 1.96 is significant at 5 %). The table "
            f"gives its minimum over {stats.window}."),
        Table(["Filtered PILCO vs", f"min z, {stats.window}", "at t", f"z at t = {T}",
               "paper min z"],
              [[fig.method_label(m), fmt(stats.z_min[m]),
                str(start + int(np.argmin(values[start:]))), fmt(float(values[-1])),
                fmt(PAPER_Z_MIN.get(m))] for m, values in stats.z.items()]),
        Image(relative, "Wilcoxon rank-sum z of each method's costs against "
                        "Filtered PILCO's, per timestep")]


def _paired_test_blocks(stats: CommonDatasetStatistics, level: int) -> list[Any]:
    """The test fixed in advance: signed-rank of the paired window means, Holm-corrected."""
    tests, adjusted = stats.tests, stats.adjusted
    return [
        Heading(level, "Pre-specified paired test"), Paragraph(
            "The per-timestep z above is the paper's statistic; its minimum over a window is "
            "not a test with a known error rate. The test fixed in advance for each "
            "comparison: the Wilcoxon signed-rank test (`scipy.stats.wilcoxon`, two-sided) of "
            f"each execution's mean cost over {stats.window}, paired by execution (the "
            f"methods ran in the same n = {stats.n} environments), with Holm's correction "
            f"over the {len(tests)} comparisons (`statsmodels.stats.multitest.multipletests`)."),
        Table(["Filtered PILCO vs", "median paired difference (other − Filtered PILCO)",
               "signed-rank statistic", "p", "Holm-adjusted p", "significant at 5 %"],
              [[fig.method_label(m), fmt(r["median_difference"], 3), fmt(r["statistic"], 1),
                f"{r['pvalue']:.2g}", f"{adjusted[m]:.2g}",
                "yes" if adjusted[m] < 0.05 else "no"] for m, r in tests.items()])]


def _policy_gain_blocks(data: CommonDataset, stats: CommonDatasetStatistics,
                        level: int) -> list[Any]:
    """Each policy's linearised gain at the goal against the paper's."""
    jobs = data.jobs
    same = _same_policy(jobs["pilco"].policy, jobs["deisenroth-peters"].policy)
    return [
        Heading(level, "Linearised policy gain at the goal"), Paragraph(
            "d u / d theta (N/rad) of the deterministic policy `policy_action(policy, x)` at "
            "the upright goal x = [0, 0, 0, 0], by `jax.grad` (theta = 0 upright; a negative "
            "gain pushes the cart under a falling pole). PILCO and Deisenroth & Peters "
            "optimise the same prediction from the same start: their optimised policies are "
            f"{'identical' if same else 'different (they should be identical)'} here."),
        Table(["method", "d u / d theta (N/rad)", "paper"],
              [[fig.method_label(m), fmt(stats.gains[m], 1), fmt(PAPER_GAIN.get(m), 1)]
               for m in jobs])]


def _record_common_dataset(data: CommonDatasets, stats: dict[int, CommonDatasetStatistics],
                           measured: Measured) -> None:
    """What the paper-vs-measured table compares: the z minima and gains (the median over the
    data sets, with their range where there are several), the data set's sizes, the hours."""
    def median_and_range(values: dict[str, list[float]]) -> tuple[dict, dict]:
        return ({m: float(np.median(v)) for m, v in values.items()},
                {m: (float(np.min(v)), float(np.max(v))) for m, v in values.items()})

    first = stats[data.first.seed]
    measured.z_min, z_range = median_and_range(
        {m: [one.z_min[m] for one in stats.values()] for m in first.z_min})
    measured.gains, gain_range = median_and_range(
        {m: [one.gains[m] for one in stats.values()] for m in first.gains})
    measured.datasets = len(stats)
    if len(stats) > 1:
        measured.z_range, measured.gain_range = z_range, gain_range
    measured.dataset = dict(data.first.dataset)
    sets = data.sets.values()
    measured.hours = {
        "dataset": float(np.mean([one.dataset_timing["wall_s"] for one in sets])) / 3600.0,
        "policy": float(np.mean([job.policy_s for one in sets
                                 for job in one.jobs.values()])) / 3600.0}


def _common_dataset_arrays(data: CommonDataset, stats: CommonDatasetStatistics) -> Arrays:
    """The raw arrays of ``data/common-dataset.npz``: each method's costs and gain, and the
    z and paired test of each comparison."""
    arrays: Arrays = {"methods": np.array(list(data.jobs)), "t": stats.t,
                      "window_start": np.array(stats.start)}
    for m, job in data.jobs.items():
        arrays[f"{m}/latent_cost"] = job.latent_cost
        arrays[f"{m}/predicted_cost_mean"] = job.predicted_cost_mean
        arrays[f"{m}/predicted_cost_var"] = job.predicted_cost_var
        arrays[f"{m}/predicted_total"] = np.array(job.predicted_total)
        arrays[f"{m}/policy_gain"] = np.array(stats.gains[m])
        if m in stats.z:
            test = stats.tests[m]
            arrays[f"z/{m}"] = stats.z[m]
            arrays[f"paired_test/{m}"] = np.array([test["median_difference"],
                                                   test["statistic"], test["pvalue"],
                                                   stats.adjusted[m]])
    return arrays


def _common_dataset_finding(stats: CommonDatasetStatistics, one_of_several: bool) -> str:
    """A data set's finding in numbers, against the paper's claim."""
    windows = {m: summary["window_mean"] for m, summary in stats.summaries.items()}
    best = min(windows, key=windows.get)
    costs = ", ".join(f"{fig.method_label(m)} {value:.3f}" for m, value in windows.items())
    verdicts = []
    for m, result in stats.tests.items():
        lower = "lower" if result["median_difference"] > 0 else "not lower"
        verdicts.append(f"{fig.method_label(m)} p = {stats.adjusted[m]:.2g} "
                        f"(Filtered PILCO {lower})")
    zs = ", ".join(f"{stats.z_min[m]:.2f}" for m in PAPER_Z_MIN if m in stats.z_min)
    title = "This data set" if one_of_several else "Finding"
    return (f"**{title}.** Mean cost over {stats.window} (lower is better): {costs}; lowest: "
            f"{fig.method_label(best)}. Filtered PILCO against each other method (paired "
            f"signed-rank test, Holm-adjusted): {'; '.join(verdicts)}. The paper: Filtered "
            f"PILCO significantly best, min rank-sum z 4.99, 8.08, 3.51 against PILCO, "
            f"Dallaire, Deisenroth & Peters; here {zs}.")


def _same_policy(first: Any, second: Any) -> bool:
    return all(np.array_equal(np.asarray(getattr(first, name)), np.asarray(getattr(second, name)))
               for name in ("centers", "weights", "lengthscales"))




# -- the spread over data sets -----------------------------------------------------------------

@dataclass(frozen=True)
class SpreadRow:
    """One statistic on every data set: ``key`` names its array (``spread/<key>``), ``values``
    ``(D,)`` in the data sets' order, ``paper`` the paper's value (None: not stated), and
    ``pvalue`` whether it is a p-value (counted, not averaged)."""

    key: str
    label: str
    values: np.ndarray
    paper: float | None = None
    pvalue: bool = False


@dataclass(frozen=True)
class DatasetSpread:
    """Every statistic of the section over the data sets.

    Attributes:
        seeds: the data sets' seeds; window: the statistics' window, as the text writes it.
        rows: the statistics (:class:`SpreadRow`).
        lowest: method -> data sets on which its window cost was the lowest.
        significant: other method -> data sets on which Filtered PILCO's window costs were
            significantly lower (paired signed-rank test, Holm-adjusted p < 0.05).
    """

    seeds: tuple[int, ...]
    window: str
    rows: tuple[SpreadRow, ...]
    lowest: dict[str, int]
    significant: dict[str, int]


def _spread(stats: dict[int, CommonDatasetStatistics]) -> DatasetSpread:
    """Each statistic of :class:`CommonDatasetStatistics` on every data set."""
    sets = list(stats.values())
    others = list(sets[0].tests)

    def column(value) -> np.ndarray:
        return np.array([value(one) for one in sets], dtype=float)

    label = fig.method_label
    rows = [SpreadRow(f"window_mean/{m}", f"mean cost {sets[0].window}, {label(m)}",
                      column(lambda one, m=m: one.summaries[m]["window_mean"]))
            for m in PAPER_METHODS]
    rows += [SpreadRow(f"balanced_fraction/{m}", f"fraction balanced, {label(m)}",
                       column(lambda one, m=m: one.summaries[m]["balanced_fraction"]))
             for m in PAPER_METHODS]
    rows += [SpreadRow(f"z_min/{m}", f"min rank-sum z, Filtered PILCO vs {label(m)}",
                       column(lambda one, m=m: one.z_min[m]), PAPER_Z_MIN.get(m))
             for m in others]
    rows += [SpreadRow(f"holm_p/{m}", f"Holm-adjusted p, Filtered PILCO vs {label(m)}",
                       column(lambda one, m=m: one.adjusted[m]), pvalue=True) for m in others]
    rows += [SpreadRow(f"policy_gain/{m}", f"policy gain at the goal (N/rad), {label(m)}",
                       column(lambda one, m=m: one.gains[m]), PAPER_GAIN.get(m))
             for m in PAPER_METHODS]
    best = [min(one.summaries, key=lambda m, one=one: one.summaries[m]["window_mean"])
            for one in sets]
    significant = {m: sum(1 for one in sets if one.adjusted[m] < 0.05
                          and one.tests[m]["median_difference"] > 0) for m in others}
    return DatasetSpread(tuple(stats), sets[0].window, tuple(rows),
                         {m: best.count(m) for m in PAPER_METHODS}, significant)


def _spread_finding(spread: DatasetSpread) -> str:
    """The finding over the data sets: window costs with intervals, wins, significant tests."""
    count, label = len(spread.seeds), fig.method_label
    rows = {row.key: row for row in spread.rows}
    costs = "; ".join(
        f"{label(m)} {_mean_text(rows[f'window_mean/{m}'].values, 3)}" for m in PAPER_METHODS)
    lowest = ", ".join(f"{label(m)} {n}" for m, n in spread.lowest.items() if n)
    tests = ", ".join(f"{label(m)} {n} of {count}" for m, n in spread.significant.items())
    zs = "; ".join(f"{label(m)} median {np.median(rows[f'z_min/{m}'].values):.2f} (range "
                   f"{_range_text(rows[f'z_min/{m}'].values)}; paper {paper:.2f})"
                   for m, paper in PAPER_Z_MIN.items() if f"z_min/{m}" in rows)
    return (f"**Finding over the {count} data sets.** Mean cost over {spread.window}, mean "
            f"over the data sets (95 % t-interval): {costs}. Lowest cost on a data set: "
            f"{lowest}. Filtered PILCO's costs significantly lower (paired signed-rank test, "
            f"Holm-adjusted within each data set, p < 0.05): against {tests}. Min rank-sum z: "
            f"{zs}.")


def _spread_blocks(spread: DatasetSpread) -> list[Any]:
    """The table of every statistic on every data set, with its mean, interval and range."""
    count = len(spread.seeds)
    body = []
    for row in spread.rows:
        values = [f"{v:.2g}" if row.pvalue else fmt(v, 3) for v in row.values]
        summary = (f"{int(np.sum(row.values < 0.05))} of {count} below 0.05" if row.pvalue
                   else _mean_text(row.values, 3))
        body.append([row.label, *values, summary,
                     "—" if row.pvalue else _range_text(row.values, 3), fmt(row.paper)])
    return [Heading(2, f"Spread over the {count} data sets"),
            Table(["statistic", *[f"seed {seed}" for seed in spread.seeds],
                   "mean (95 % t-interval)", "range", "paper"], body,
                  "Each statistic of the section on each data set (the paper's numbers come "
                  "from its one data set); intervals: `scipy.stats.ttest_1samp` over the "
                  "data sets:")]


def _spread_arrays(spread: DatasetSpread) -> Arrays:
    """``spread/seeds`` and ``spread/<statistic>/<method>`` (D,) of ``data/common-dataset.npz``."""
    arrays: Arrays = {"spread/seeds": np.array(spread.seeds)}
    arrays.update({f"spread/{row.key}": row.values for row in spread.rows})
    return arrays


def _mean_text(values: np.ndarray, digits: int) -> str:
    low, high = mean_interval(values)
    return f"{fmt(float(np.mean(values)), digits)} ({fmt(low, digits)} to {fmt(high, digits)})"


def _range_text(values: np.ndarray, digits: int = 2) -> str:
    return f"{fmt(float(np.min(values)), digits)} to {fmt(float(np.max(values)), digits)}"


# -- wall times ---------------------------------------------------------------------------------

def wall_time_blocks(data: CommonDatasets) -> list[Any]:
    """The wall times of the experiment's jobs (with several data sets: the mean over them)
    against the paper's "four hours to train PILCO plus one hour to re-optimise each
    policy"."""
    sets = list(data.sets.values())

    def mean(value) -> str:
        return seconds(float(np.mean([value(one) for one in sets])))

    rows = [["dataset (PILCO learning run)", mean(lambda one: one.dataset_timing["wall_s"]),
             mean(lambda one: one.dataset_timing["dynamics_s"]),
             mean(lambda one: one.dataset_timing["policy_s"])],
            ["dynamics (shared Direct fit)", mean(lambda one: one.dynamics_job_s),
             mean(lambda one: one.dynamics_s), "—"]]
    rows += [[f"policy-{m}", mean(lambda one, m=m: one.jobs[m].wall_time_s), "—",
              mean(lambda one, m=m: one.jobs[m].policy_s)] for m in PAPER_METHODS]
    dataset_h = float(np.mean([one.dataset_timing["wall_s"] for one in sets])) / 3600
    policy_h = float(np.mean([job.policy_s for one in sets for job in one.jobs.values()])) / 3600
    which = "" if len(sets) == 1 else f", mean over the {len(sets)} data sets"
    return [Table(["common-dataset job" + which, "wall time (s)", "dynamics learning (s)",
                   "policy optimisation (s)"], rows),
            Paragraph("Paper: \"four hours to train PILCO plus one hour to re-optimise each "
                      f"policy\". Here: {dataset_h:.3g} h for the PILCO data-set run and "
                      f"{policy_h:.3g} h per policy optimisation on average.")]
