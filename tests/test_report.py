"""``fpilco report`` on real smoke experiments: a complete Markdown and HTML report whose
statistics equal those recomputed from the raw arrays, and clear refusals of bad folders."""

from __future__ import annotations

import json
import re
import shutil
from pathlib import Path

import numpy as np
import pytest
from scipy import stats

from harness.cli import main
from harness.report.build import build_report
from harness.report.document import Document, Image, Paragraph, Table, to_html, to_markdown
from harness.report.paper import (
    Measured,
    comparison_rows,
    judge_episode,
    judge_gain,
    judge_sweep,
    judge_time,
    judge_z,
)
from harness.report.statistics import first_below, mean_sd, policy_gain, window_start
from harness.runs.experiments import PAPER_METHODS

EXPERIMENT_NAMES = ("common-dataset", "full-rl", "noise-sweep", "timing")
PNG = b"\x89PNG\r\n\x1a\n"


def fig_label(method: str) -> str:
    from harness.report.figures import method_label

    return method_label(method)


@pytest.fixture(scope="module")
def experiments(smoke_experiment) -> dict[str, Path]:
    """The four experiments at the smoke preset, run once for the test session (shared with
    other test modules: the tests copy a folder before changing it)."""
    return {name: smoke_experiment(name) for name in EXPERIMENT_NAMES}


@pytest.fixture(scope="module")
def report(experiments, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("report") / "report"
    # an order other than the report's: the report sorts its sections
    folders = [experiments[name] for name in ("timing", "noise-sweep", "common-dataset",
                                              "full-rl")]
    assert build_report(folders, out) == out
    return out


def _table(markdown: str, first_header: str) -> list[list[str]]:
    """The rows (cells) of the Markdown table whose header starts with the cells
    ``first_header`` (``"a | b"`` for two)."""
    lines = markdown.splitlines()
    for index, line in enumerate(lines):
        if line.startswith(f"| {first_header} |"):
            rows = []
            for row in lines[index + 2:]:
                if not row.startswith("|"):
                    break
                rows.append([cell.strip() for cell in row.strip().strip("|").split(" | ")])
            return rows
    raise AssertionError(f"no table starting with {first_header!r}")


# -- the whole report ---------------------------------------------------------------------------

def test_report_of_every_experiment_is_complete(report):
    markdown = (report / "report.md").read_text()
    page = (report / "report.html").read_text()
    assert "smoke preset: sizes far below the paper's; numbers are not comparable" in markdown
    for heading in ("Paper vs measured", "Common data set", "Full reinforcement learning",
                    "Noise sweep", "Timing", "Wilcoxon rank-sum test",
                    "Linearised policy gain at the goal", "Measured wall times"):
        assert heading in markdown and heading in page
    referenced = re.findall(r"!\[[^\]]*\]\(([^)]+)\)", markdown)
    assert len(referenced) >= 8  # Fig. 5, 6, z, 7, 8, 9, 10, timing
    for relative in referenced:
        assert relative.startswith("figures/") and relative.endswith(".png")
        assert (report / relative).read_bytes().startswith(PNG)
    # self-contained HTML: every image embedded, nothing fetched from elsewhere
    assert page.count('src="data:image/png;base64,') == len(referenced)
    assert not re.search(r'(src|href)="(?!data:)', page)
    assert "<th>quantity</th><th>paper</th><th>measured</th><th>agrees</th>" in page
    for command in ("fpilco experiment common-dataset --preset smoke --seeds 0 --out",
                    "fpilco experiment timing --preset smoke --seeds 0 --out"):
        assert command in markdown and command in page
    for name in EXPERIMENT_NAMES:
        with np.load(report / "data" / f"{name}.npz") as data:
            assert data.files
    # each experiment's section opens with its finding, in numbers
    sections = re.split(r"^## ", markdown, flags=re.MULTILINE)
    for title in ("Common data set", "Full reinforcement learning", "Noise sweep"):
        body = next(section for section in sections if section.startswith(title))
        first_paragraphs = body.split("\n\n")[1:4]
        assert any(p.startswith("**Finding.**") for p in first_paragraphs), title
    rows = {row[0]: row for row in _table(markdown, "quantity")}
    sweep = rows["noise sweep: alike at low noise, Filtered PILCO ahead as k grows (final "
                 "empirical loss)"]
    assert sweep[2].startswith("k = 1: ") and sweep[3] == "n/a (smoke preset)"


def test_paper_vs_measured_table_lists_every_stated_number(report):
    rows = _table((report / "report.md").read_text(), "quantity")
    paper = [row[1] for row in rows]
    for value in ("4.99", "8.08", "3.51", "-81.7", "-39.1", "11", "22", "660", "50", "100",
                  "60", "7", "4", "1"):
        assert value in paper, value
    for row in rows:
        assert len(row) == 5
        assert row[3] == "n/a (smoke preset)"  # every experiment here is a smoke run
        assert row[2] != "—" or "one size only" in row[4]  # all four experiments were given
    dataset = {row[0]: row[2] for row in rows}
    assert dataset["data set: transitions N"] == "60"  # smoke: 3 episodes of 20 steps
    assert dataset["horizon T (timesteps per episode)"] == "20"


def test_wilcoxon_table_equals_ranksums_of_the_raw_arrays(report, experiments):
    markdown = (report / "report.md").read_text()
    rows = {row[0]: row for row in _table(markdown, "Filtered PILCO vs")}
    labels = {"pilco": "PILCO (Deisenroth 2011)", "dallaire": "Dallaire 2009",
              "deisenroth-peters": "Deisenroth & Peters 2012"}
    with np.load(report / "data" / "common-dataset.npz") as data:
        exported = {name: data[name] for name in data.files}
    jobs = experiments["common-dataset"] / "jobs"
    filtered = exported["filtered-pilco/latent_cost"]
    with np.load(jobs / "policy-filtered-pilco" / "evaluation.npz") as evaluation:
        np.testing.assert_array_equal(filtered, evaluation["latent_cost"])
    steps = filtered.shape[1] - 1
    start = window_start(steps)
    assert start == steps // 2 == int(exported["window_start"])
    for method, label in labels.items():
        costs = exported[f"{method}/latent_cost"]
        with np.load(jobs / f"policy-{method}" / "evaluation.npz") as evaluation:
            np.testing.assert_array_equal(costs, evaluation["latent_cost"])
        z = np.array([stats.ranksums(costs[:, t], filtered[:, t]).statistic
                      for t in range(steps + 1)])
        np.testing.assert_allclose(exported[f"z/{method}"], z, rtol=0, atol=1e-12)
        row = rows[label]
        assert float(row[1]) == pytest.approx(z[start:].min(), abs=0.005)
        assert int(row[2]) == start + int(np.argmin(z[start:]))
        assert float(row[3]) == pytest.approx(z[-1], abs=0.005)
    paper_rows = {row[0]: row for row in _table(markdown, "quantity")}
    vs_pilco = paper_rows["min rank-sum z over t = T/2..T, Filtered PILCO vs PILCO "
                          "(Deisenroth 2011)"]
    assert float(vs_pilco[2]) == pytest.approx(float(rows[labels["pilco"]][1]))


def test_paired_test_equals_scipy_and_statsmodels_on_the_raw_arrays(report):
    """The pre-specified test: signed-rank of the paired window means, Holm over the three
    comparisons, recomputed here from the exported arrays with scipy and statsmodels."""
    from statsmodels.stats.multitest import multipletests

    markdown = (report / "report.md").read_text()
    rows = {row[0]: row for row in _table(
        markdown, "Filtered PILCO vs | median paired difference (other − Filtered PILCO)")}
    with np.load(report / "data" / "common-dataset.npz") as data:
        exported = {name: data[name] for name in data.files}
    start = int(exported["window_start"])
    filtered = exported["filtered-pilco/latent_cost"][:, start:].mean(axis=1)
    methods = ("pilco", "dallaire", "deisenroth-peters")
    results = {m: stats.wilcoxon(exported[f"{m}/latent_cost"][:, start:].mean(axis=1),
                                 filtered) for m in methods}
    holm = multipletests([results[m].pvalue for m in methods], method="holm")[1]
    for m, adjusted in zip(methods, holm, strict=True):
        other = exported[f"{m}/latent_cost"][:, start:].mean(axis=1)
        median, statistic, pvalue, exported_holm = exported[f"paired_test/{m}"]
        assert median == pytest.approx(np.median(other - filtered), abs=1e-12)
        assert statistic == results[m].statistic and pvalue == results[m].pvalue
        assert exported_holm == pytest.approx(adjusted, rel=1e-12)
        row = rows[fig_label(m)]
        assert row[3] == f"{results[m].pvalue:.2g}" and row[4] == f"{adjusted:.2g}"
        assert row[5] == ("yes" if adjusted < 0.05 else "no")


def test_common_dataset_over_several_data_sets_reports_each_statistics_spread(
        tmp_path, smoke_experiment, report):
    """``--seeds 0,1`` grows a one-data-set folder without redoing seed 0 (its jobs keep their
    names); the report then gives every statistic on each data set, recomputed here from the
    raw arrays with scipy and statsmodels, its mean with the Student-t interval over the data
    sets, and the paper-vs-measured table the median over them; seed 0's arrays are those of
    the one-data-set report."""
    from statsmodels.stats.multitest import multipletests

    from harness.runs.runner import run_experiment

    folder = tmp_path / "grown"
    shutil.copytree(smoke_experiment("common-dataset"), folder)
    before = {p: p.stat().st_mtime_ns for p in folder.rglob("*") if p.is_file()
              and p.name != "experiment.json"}
    run_experiment("common-dataset", folder, preset="smoke", seeds=(0, 1), workers=2,
                   progress=False, log=lambda _: None)
    assert {p: p.stat().st_mtime_ns for p in before} == before
    assert {p.parent.name for p in (folder / "jobs").glob("*-seed1/job.json")} == {
        "dataset-seed1", "dynamics-seed1", *(f"policy-{m}-seed1" for m in PAPER_METHODS)}
    out = build_report([folder], tmp_path / "report")
    with np.load(out / "data" / "common-dataset.npz") as data:
        exported = {name: data[name] for name in data.files}
    with np.load(report / "data" / "common-dataset.npz") as data:
        for name in data.files:  # seed 0 keeps the keys and values of one data set
            np.testing.assert_array_equal(exported[name], data[name])
    np.testing.assert_array_equal(exported["spread/seeds"], [0, 1])
    start = int(exported["window_start"])
    others = ("pilco", "dallaire", "deisenroth-peters")
    for prefix, index in (("", 0), ("seed1/", 1)):
        with np.load(folder / "jobs" / ("policy-pilco" + ("-seed1" if index else "")) /
                     "evaluation.npz") as evaluation:
            np.testing.assert_array_equal(exported[f"{prefix}pilco/latent_cost"],
                                          evaluation["latent_cost"])
        costs = {m: exported[f"{prefix}{m}/latent_cost"] for m in PAPER_METHODS}
        windows = {m: c[:, start:].mean(axis=1) for m, c in costs.items()}
        for m in PAPER_METHODS:
            assert exported[f"spread/window_mean/{m}"][index] == pytest.approx(
                windows[m].mean(), rel=1e-12)
        pvalues = [stats.wilcoxon(windows[m], windows["filtered-pilco"]).pvalue
                   for m in others]
        for m, holm in zip(others, multipletests(pvalues, method="holm")[1], strict=True):
            z = [stats.ranksums(costs[m][:, t], costs["filtered-pilco"][:, t]).statistic
                 for t in range(start, costs[m].shape[1])]
            assert exported[f"spread/z_min/{m}"][index] == pytest.approx(min(z), abs=1e-12)
            assert exported[f"spread/holm_p/{m}"][index] == pytest.approx(holm, rel=1e-12)
    markdown = (out / "report.md").read_text()
    assert "Spread over the 2 data sets" in markdown and "Finding over the 2 data sets" in markdown
    rows = {row[0]: row for row in _table(markdown, "statistic | seed 0 | seed 1")}
    values = exported["spread/window_mean/filtered-pilco"]
    interval = stats.ttest_1samp(values, 0.0).confidence_interval(0.95)
    row = next(cells for label, cells in rows.items()
               if label.startswith("mean cost") and label.endswith(fig_label("filtered-pilco")))
    assert row[3] == f"{values.mean():.3f} ({interval.low:.3f} to {interval.high:.3f})"
    paper_rows = {row[0]: row for row in _table(markdown, "quantity")}
    z_row = paper_rows["min rank-sum z over t = T/2..T, Filtered PILCO vs PILCO (Deisenroth 2011)"]
    z = exported["spread/z_min/pilco"]
    assert z_row[2] == (f"{np.median(z):.2f} (median of 2 data sets; {z.min():.2f} to "
                        f"{z.max():.2f})")


def test_full_rl_success_table_counts_the_seeds_below_the_threshold(report, experiments):
    from harness.report.statistics import success_interval

    markdown = (report / "report.md").read_text()
    rows = {row[0]: row for row in _table(markdown, "method | seeds below 0.2 at each episode")}
    for method in PAPER_METHODS:
        summaries = [json.loads(line) for line in (
            experiments["full-rl"] / "jobs" / f"{method}-seed0" / "summary.jsonl").open()]
        window = [s["evaluation"]["mean_second_half"] for s in summaries
                  if s["kind"] == "learning"]
        counts = [str(int(w < 0.2)) for w in window]
        row = rows[fig_label(method)]
        assert row[1] == " ".join(counts)
        low, high = success_interval(int(counts[-1]), 1)
        assert row[2] == f"{counts[-1]}/1 ({low:.2f}-{high:.2f})"


def test_method_table_matches_the_job_records(report, experiments):
    rows = {row[0]: row for row in _table((report / "report.md").read_text(),
                                          "method | predicted total cost")}
    for method, label in (("pilco", "PILCO (Deisenroth 2011)"), ("filtered-pilco",
                                                                 "Filtered PILCO")):
        record = json.loads((experiments["common-dataset"] / "jobs" / f"policy-{method}" /
                             "job.json").read_text())["result"]
        row = rows[label]
        assert float(row[1]) == pytest.approx(record["predicted_total_cost"], abs=0.005)
        mean, sd = (float(v) for v in row[2].split(" ± "))
        assert mean == pytest.approx(record["evaluation"]["total_mean"], abs=0.005)
        assert sd == pytest.approx(record["evaluation"]["total_sd"], abs=0.005)
        assert float(row[3]) == pytest.approx(record["evaluation"]["mean_second_half"],
                                              abs=5e-4)
        assert float(row[4]) == pytest.approx(record["evaluation"]["balanced_fraction"],
                                              abs=0.005)


def test_learning_run_arrays_reproduce_the_run_summaries(report, experiments):
    """The per-execution totals and window means exported for full-rl and noise-sweep give
    the evaluation summaries the runs wrote themselves."""
    for name in ("full-rl", "noise-sweep"):
        with np.load(report / "data" / f"{name}.npz") as data:
            exported = {key: data[key] for key in data.files}
        jobs = sorted((experiments[name] / "jobs").iterdir())
        assert jobs
        for job in jobs:
            summaries = [json.loads(line) for line in
                         (job / "summary.jsonl").read_text().splitlines()]
            learning = [s for s in summaries if s["kind"] == "learning"]
            np.testing.assert_array_equal(exported[f"{job.name}/episodes"],
                                          [s["episode"] for s in learning])
            totals = exported[f"{job.name}/total_cost"]
            windows = exported[f"{job.name}/window_mean"]
            for index, summary in enumerate(learning):
                evaluation = summary["evaluation"]
                assert totals[index].mean() == pytest.approx(evaluation["total_mean"])
                assert windows[index].mean() == pytest.approx(evaluation["mean_second_half"])
                assert np.mean(windows[index] < 0.2) == evaluation["balanced_fraction"]
            np.testing.assert_allclose(exported[f"{job.name}/predicted_total"],
                                       [s["policy"]["predicted_total_cost"] for s in learning])


def test_policy_gain_equals_a_finite_difference(report, experiments):
    import jax.numpy as jnp

    from algorithms.checkpoint import load_checkpoint
    from algorithms.core.policy import policy_action

    with np.load(report / "data" / "common-dataset.npz") as data:
        exported = {name: float(data[f"{name}/policy_gain"]) for name in PAPER_METHODS}
    gains = {}
    for method in PAPER_METHODS:
        policy = load_checkpoint(experiments["common-dataset"] / "jobs" / f"policy-{method}" /
                                 "policy.npz").policy
        step = 1e-5
        up = jnp.array([0.0, step, 0.0, 0.0])
        difference = float((policy_action(policy, up)[0] - policy_action(policy, -up)[0])
                           / (2 * step))
        gains[method] = policy_gain(policy, np.zeros(4))
        assert gains[method] == pytest.approx(difference, rel=1e-6, abs=1e-8)
        assert exported[method] == pytest.approx(gains[method], rel=1e-12)
    assert max(abs(g) for g in gains.values()) > 1e-3  # a real slope, not a trivial zero
    # pilco and deisenroth-peters optimise the same prediction from the same start
    assert gains["pilco"] == pytest.approx(gains["deisenroth-peters"])
    rows = {row[0]: row for row in _table((report / "report.md").read_text(),
                                          "method | d u / d theta (N/rad)")}
    assert float(rows["Filtered PILCO"][1]) == pytest.approx(gains["filtered-pilco"], abs=0.05)


# -- refusals ---------------------------------------------------------------------------------

def _copy(source: Path, tmp_path: Path) -> Path:
    target = tmp_path / source.name
    shutil.copytree(source, target)
    return target


def test_a_pruned_experiment_reports_the_same_arrays_and_resumes_as_done(
        tmp_path, experiments, report, capsys):
    """``fpilco prune`` keeps of each finished learning run what the report reads: the
    report's arrays are those of the whole folder, nothing is left to rerun, a second prune
    does nothing, and an unfinished run is left whole."""
    from harness.runs.prune import PRUNED_FOLDERS, prune_experiment
    from harness.runs.runner import run_experiment

    folder = _copy(experiments["full-rl"], tmp_path)
    jobs = sorted(p.name for p in (folder / "jobs").iterdir())
    assert main(["prune", str(folder)]) == 0
    assert f"pruned {len(jobs)} finished learning run(s): {', '.join(jobs)}" in \
        capsys.readouterr().out
    for job in jobs:
        assert not any((folder / "jobs" / job / name).exists() for name in PRUNED_FOLDERS)
        assert (folder / "jobs" / job / "evaluation_digest.npz").is_file()
    out = build_report([folder], tmp_path / "pruned-report")
    with np.load(out / "data" / "full-rl.npz") as pruned, \
            np.load(report / "data" / "full-rl.npz") as whole:
        assert sorted(pruned.files) == sorted(whole.files)
        for name in whole.files:
            np.testing.assert_array_equal(pruned[name], whole[name])
    assert prune_experiment(folder) == []
    messages = []
    run_experiment("full-rl", folder, preset="smoke", progress=False, log=messages.append)
    assert messages == [f"full-rl: all {len(jobs)} jobs already done in {folder}"]
    unfinished = _copy(experiments["full-rl"], tmp_path / "unfinished")
    (unfinished / "jobs" / jobs[0] / "job.json").unlink()
    assert jobs[0] not in prune_experiment(unfinished)
    assert all((unfinished / "jobs" / jobs[0] / name).exists()
               for name in ("episodes", "evaluations", "checkpoints"))
    with pytest.raises(ValueError, match="not an fpilco experiment folder"):
        prune_experiment(folder / "jobs")


def test_an_interim_report_of_full_rl_holds_its_finished_seeds_only(
        tmp_path, experiments, report):
    """A full-RL folder grown to seeds 0 and 1 whose seed-1 jobs are not all done: the report
    refuses it (naming ``--partial``); with ``partial`` it is seed 0's report, arrays equal to
    the one-seed folder's, and says it is interim and which seeds it holds."""
    folder = _copy(experiments["full-rl"], tmp_path)
    record_file = folder / "experiment.json"
    record = json.loads(record_file.read_text())
    record["seeds"] = [0, 1]  # as `--seeds 0,1` grows it, before seed 1's jobs ran
    record_file.write_text(json.dumps(record))
    with pytest.raises(ValueError, match=r"incomplete: 4 of 8 .*--partial"):
        build_report([folder], tmp_path / "refused")
    out = build_report([folder], tmp_path / "interim", partial=True)
    markdown = (out / "report.md").read_text()
    assert "0 (interim: 1 of 2 seeds finished)" in markdown
    assert "**Interim report: 1 of the experiment's 2 seeds**" in markdown
    assert "4 jobs of the other seeds are left out" in markdown
    with np.load(out / "data" / "full-rl.npz") as interim, \
            np.load(report / "data" / "full-rl.npz") as whole:
        assert sorted(interim.files) == sorted(whole.files)
        for name in whole.files:
            np.testing.assert_array_equal(interim[name], whole[name])
    no_seed = _copy(experiments["full-rl"], tmp_path / "none")
    (no_seed / "jobs" / "pilco-seed0" / "job.json").unlink()
    with pytest.raises(ValueError, match="no seed whose jobs are all finished"):
        build_report([no_seed], tmp_path / "none-report", partial=True)
    assert "Interim" not in (report / "report.md").read_text()


def test_bad_folders_are_refused_clearly(tmp_path, experiments):
    out = tmp_path / "out"
    with pytest.raises(ValueError, match="does not exist"):
        build_report([tmp_path / "nowhere"], out)
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(ValueError, match=r"is not an fpilco experiment folder \(no "
                                         r"experiment\.json\)"):
        build_report([empty], out)
    run_folder = experiments["full-rl"] / "jobs" / "pilco-seed0"
    with pytest.raises(ValueError, match=r"not an fpilco experiment folder.*learning run"):
        build_report([run_folder], out)
    foreign = tmp_path / "foreign"
    foreign.mkdir()
    (foreign / "experiment.json").write_text(json.dumps({"kind": "something.else"}))
    with pytest.raises(ValueError, match="is not an fpilco experiment folder"):
        build_report([foreign], out)
    with pytest.raises(ValueError, match="both hold a timing experiment"):
        build_report([experiments["timing"], _copy(experiments["timing"], tmp_path)], out)
    with pytest.raises(ValueError, match="at least one"):
        build_report([], out)
    assert not out.exists()  # nothing written for a refused report


def test_incomplete_experiment_names_the_unfinished_jobs(tmp_path, experiments):
    folder = _copy(experiments["common-dataset"], tmp_path)
    (folder / "jobs" / "policy-dallaire" / "job.json").unlink()
    with pytest.raises(ValueError) as error:
        build_report([folder], tmp_path / "out")
    message = str(error.value)
    assert "incomplete" in message and "policy-dallaire" in message
    assert "policy-pilco" not in message
    assert f"fpilco experiment common-dataset --preset smoke --seeds 0 --out {folder}" in message
    assert "again to finish it" in message


@pytest.mark.parametrize(("name", "file"), [
    ("common-dataset", "jobs/policy-pilco/evaluation.npz"),
    ("common-dataset", "jobs/policy-filtered-pilco/policy.npz"),
    ("full-rl", "jobs/dallaire-seed0/evaluations/episode_0001.npz"),
    ("noise-sweep", "jobs/pilco-k16-seed0/summary.jsonl"),
    ("timing", "jobs/timing/timing.json"),
])
def test_a_missing_file_is_named(tmp_path, experiments, name, file):
    folder = _copy(experiments[name], tmp_path)
    (folder / file).unlink()
    with pytest.raises(ValueError, match=re.escape(Path(file).name)) as error:
        build_report([folder], tmp_path / "out")
    assert str(folder / file) in str(error.value)
    assert not (tmp_path / "out").exists()


# -- the command line ---------------------------------------------------------------------------

def test_cli_writes_the_report_and_refuses_bad_folders(tmp_path, experiments, capsys):
    out = tmp_path / "report"
    assert main(["report", str(experiments["timing"]), "--out", str(out)]) == 0
    assert f"wrote {out / 'report.md'} and {out / 'report.html'}" in capsys.readouterr().out
    assert (out / "report.html").read_text().count("data:image/png;base64,") == 1
    assert main(["report", str(tmp_path / "missing")]) == 2
    err = capsys.readouterr().err
    assert "fpilco report: error:" in err and "does not exist" in err
    empty = tmp_path / "empty"
    empty.mkdir()
    assert main(["report", str(empty)]) == 2
    assert "no experiment.json" in capsys.readouterr().err


def test_default_report_folder_is_inside_the_first_folder(tmp_path, experiments):
    folder = _copy(experiments["timing"], tmp_path)
    assert build_report([folder]) == folder / "report"
    assert (folder / "report" / "report.md").is_file()


# -- the parts --------------------------------------------------------------------------------

def test_statistics_helpers():
    assert window_start(60) == 30 and window_start(20) == 10 and window_start(7) == 3
    assert first_below(np.array([1, 2, 3]), np.array([0.5, 0.1, 0.05])) == 2
    assert first_below(np.array([1, 2]), np.array([0.5, 0.3])) is None
    mean, sd = mean_sd(np.array([[1.0, 2.0], [3.0, 6.0]]))
    np.testing.assert_allclose(mean, [2.0, 4.0])
    np.testing.assert_allclose(sd, [np.sqrt(2.0), np.sqrt(8.0)])
    np.testing.assert_array_equal(mean_sd(np.ones((1, 3)))[1], np.zeros(3))


def test_interval_helpers_against_their_formulas():
    """The interquartile mean is the mean of the middle half (an outlier changes nothing); its
    bootstrap interval holds it and repeats with the seed; the Student-t interval of a mean
    is mean +- t_{0.975, n-1} s / sqrt(n)."""
    from harness.report.statistics import (
        bootstrap_iqm_interval,
        interquartile_mean,
        mean_interval,
    )

    values = np.random.default_rng().normal(size=12)
    middle = np.sort(values)[3:9]
    assert interquartile_mean(values) == pytest.approx(middle.mean(), rel=1e-12)
    outlier = values.copy()
    outlier[np.argmax(values)] = 1e6
    assert interquartile_mean(outlier) == pytest.approx(middle.mean(), rel=1e-12)
    low, high = bootstrap_iqm_interval(values)
    assert low < interquartile_mean(values) < high
    assert bootstrap_iqm_interval(values) == (low, high)
    half = stats.t.ppf(0.975, values.size - 1) * values.std(ddof=1) / np.sqrt(values.size)
    np.testing.assert_allclose(mean_interval(values), (values.mean() - half,
                                                       values.mean() + half), rtol=1e-10)
    assert all(np.isnan(mean_interval(values[:1])))
    assert mean_interval(np.full(3, 0.5)) == (0.5, 0.5)


def test_agreement_rules():
    assert judge_z(5.5, 4.99)[0] == "yes"
    assert judge_z(2.5, 4.99)[0] == "qualitatively"
    assert judge_z(0.5, 4.99)[0] == "no"
    assert judge_gain(-75.0, -81.7)[0] == "yes"
    assert judge_gain(-20.0, -39.1)[0] == "qualitatively"
    assert judge_gain(5.0, -39.1)[0] == "no"
    assert judge_gain(-0.2, -39.1)[0] == "no"  # the paper's sign, but a flat policy
    assert judge_gain(-70.0, -39.1)[0] == "qualitatively"
    assert judge_gain(-100.0, -39.1)[0] == "no"
    assert judge_episode(8, 7, 15)[0] == "yes"
    assert judge_episode(12, 7, 15)[0] == "qualitatively"
    assert judge_episode(None, 7, 15)[0] == "no"
    assert judge_time(3.0, 4.0)[0] == "yes" and judge_time(0.1, 4.0)[0] == "no"
    paper_scale = Measured(presets={"common-dataset": "paper"},
                           z_min={"pilco": 5.2, "dallaire": 2.5, "deisenroth-peters": 0.3})
    rows = {row.quantity: row for row in comparison_rows(paper_scale)}
    verdicts = [row.agrees for name, row in rows.items() if name.startswith("min rank-sum")]
    assert verdicts == ["yes", "qualitatively", "no"]
    learnt = next(row for name, row in rows.items() if "learnt" in name)
    assert learnt.agrees == "n/a" and "needs a full-rl folder" in learnt.note
    assert judge_sweep({1.0: (30.0, 29.0), 16.0: (50.0, 40.0)})[0] == "yes"
    assert judge_sweep({1.0: (30.0, 20.0), 16.0: (50.0, 40.0)})[0] == "qualitatively"
    assert judge_sweep({1.0: (30.0, 29.0), 16.0: (40.0, 50.0)})[0] == "no"


def test_markdown_and_html_hold_the_same_content(tmp_path):
    (tmp_path / "figures").mkdir()
    (tmp_path / "figures" / "a.png").write_bytes(PNG + b"rest")
    document = Document("T", [Paragraph("a `b<c>` **d**"),
                              Table(["x", "y|z"], [["1", "<2>"]]),
                              Image("figures/a.png", "caption & more")])
    markdown = to_markdown(document)
    assert "| x | y\\|z |" in markdown and "](figures/a.png)" in markdown
    page = to_html(document, tmp_path)
    assert "<code>b&lt;c&gt;</code>" in page and "<strong>d</strong>" in page
    assert "<td>&lt;2&gt;</td>" in page and "data:image/png;base64," in page


# -- the learning benchmark -------------------------------------------------------------------

def test_learning_benchmark_report_gives_each_row_its_success_rate_and_unfinished_jobs(
        smoke_experiment, tmp_path):
    """Every row of the benchmark with its success count and Clopper-Pearson interval
    (scipy), its first-learnt episode per seed from the summaries, its time split; a job
    without job.json is listed as unfinished instead of refusing the report."""
    import shutil

    import scipy.stats

    from harness.report.sections import PHASES, _median_first_text
    from harness.runs.experiments import BENCHMARK_ROWS

    folder = tmp_path / "benchmark"
    shutil.copytree(smoke_experiment("learning-benchmark"), folder)
    (folder / "jobs" / "tuned-seed1" / "job.json").unlink()
    out = build_report([folder], tmp_path / "report")
    rows = {row[0]: row for row in _table((out / "report.md").read_text(), "row | method")}
    assert list(rows) == [row.name for row in BENCHMARK_ROWS]
    for row in BENCHMARK_ROWS:
        cells = rows[row.name]
        if row.name == "tuned" or not row.seeds_of((1,)):  # unfinished, or no seed 1
            assert cells[2] == "not run"
            continue
        summaries = [json.loads(line) for line in
                     (folder / "jobs" / f"{row.name}-seed1" / "summary.jsonl").open()]
        learning = [s for s in summaries if s["kind"] == "learning"]
        window = [s["evaluation"]["mean_second_half"] for s in learning]
        learnt = first_below(np.array([s["episode"] for s in learning]), np.array(window))
        assert cells[2] == f"{int(learnt is not None)}/1"
        interval = scipy.stats.binomtest(int(learnt is not None), 1).proportion_ci(
            method="exact")
        assert cells[3] == f"{interval.low:.2f}-{interval.high:.2f}"
        assert cells[5] == f"1: {'never' if learnt is None else learnt}"
        assert cells[4] == ("> 1" if learnt is None else _median_first_text([learnt], 1))
        with np.load(out / "data" / "learning-benchmark.npz") as data:
            np.testing.assert_array_equal(data[f"{row.name}_window_mean"][0], window)
            np.testing.assert_array_equal(
                data[f"{row.name}_phase_s"],
                [[s["timing"][phase] for phase in PHASES] for s in learning])
    assert "Not finished yet (1 jobs" in (out / "report.md").read_text()
    assert "tuned-seed1" in (out / "report.md").read_text()


def test_the_median_first_episode_counts_a_seed_that_never_learnt_as_later_than_all():
    from harness.report.sections import _median_first_text

    assert _median_first_text([7, 8, 8, 9, 9, 10, 10, None, None, None], 10) == "9.5"
    assert _median_first_text([1, 2, 3, 4, None, None, None, None, None, None], 10) == "> 10"
    assert _median_first_text([None, 3, 5], 10) == "5.0"
    assert _median_first_text([], 10) == "—"


def test_a_run_at_the_papers_sizes_is_compared_whatever_its_learner():
    """Only the smoke preset's numbers (sizes far below the paper's) go uncompared; the
    learning preset runs at the paper's sizes, so its numbers are judged, the note naming it."""
    from harness.report.paper import _row

    judged = ("yes", "differs by -0.28")
    paper = _row("z", "4.99", "4.71", judged, "paper", "")
    learning = _row("z", "4.99", "4.71", judged, "learning", "")
    smoke = _row("z", "4.99", "4.71", judged, "smoke", "")
    assert (paper.agrees, learning.agrees, smoke.agrees) == ("yes", "yes", "n/a (smoke preset)")
    assert "learning preset" in learning.note and "preset" not in paper.note


def test_the_cameras_report_gives_each_camera_and_method_its_success_and_loss(
        smoke_experiment, tmp_path):
    """``fpilco experiment cameras --preset smoke`` through the report: one row per camera
    and method with its success count and interval, the loss figure, the arrays equal to the
    runs' evaluations; the dropout runs learnt from and logged their lost frames."""
    import scipy.stats

    from harness.records.logs import read_episodes
    from harness.report.figures import method_label
    from harness.runs.experiments import CAMERA_METHODS, CAMERAS, camera_label

    folder = smoke_experiment("cameras")
    out = build_report([folder], tmp_path / "report")
    markdown = (out / "report.md").read_text()
    rows = _table(markdown, "camera | method")
    assert [(r[0], r[1]) for r in rows] == [(f"`{c}`", method_label(m)) for c in CAMERAS
                                            for m in CAMERA_METHODS]
    assert (out / "figures" / "cameras_loss.png").read_bytes()[:4] == b"\x89PNG"
    with np.load(out / "data" / "cameras.npz") as data:
        for (camera, method), row in zip([(c, m) for c in CAMERAS for m in CAMERA_METHODS],
                                         rows, strict=True):
            job = folder / "jobs" / f"{method}-{camera_label(camera)}-seed0"
            learning = [s for s in map(json.loads, (job / "summary.jsonl").open())
                        if s["kind"] == "learning"]
            np.testing.assert_array_equal(data[f"{camera}|{method}_loss"][0],
                                          [s["evaluation"]["total_mean"] for s in learning])
            window = [s["evaluation"]["mean_second_half"] for s in learning]
            learnt = first_below(np.array([s["episode"] for s in learning]), np.array(window))
            assert row[2] == f"{int(learnt is not None)}/1"
            interval = scipy.stats.binomtest(int(learnt is not None), 1).proportion_ci(
                method="exact")
            assert row[3] == f"{interval.low:.2f}-{interval.high:.2f}"
            assert json.loads((job / "config.json").read_text()).get("camera",
                                                                    "gaussian") == camera
    lost = read_episodes(folder / "jobs" / "filtered-pilco-dropout-0.2-seed0" / "episodes")
    assert all(e.frame_valid is not None for e in lost)
    assert any(not e.frame_valid.all() for e in lost)
    assert "Cameras (beyond the paper)" in markdown and "**Finding.**" in markdown
