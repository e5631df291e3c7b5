"""``fpilco experiment``: the smoke presets run, a second invocation recomputes nothing, an
interrupted experiment resumes to the same results, and Ray gives the local executor's numbers."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from harness.cli import main
from harness.runs.experiments import experiment_spec, jobs_of
from harness.runs.runner import run_experiment

ROOT = Path(__file__).resolve().parents[1]


def _job_records(folder: Path) -> dict[str, dict]:
    records = {}
    for path in sorted((folder / "jobs").glob("*/job.json")):
        record = json.loads(path.read_text())
        record.pop("wall_time_s")
        records[record["job_id"]] = _without_timings(record)
    return records


def _without_timings(value):
    if isinstance(value, dict):
        return {key: _without_timings(item) for key, item in value.items()
                if not key.endswith("_s") and key not in ("timing", "policy_s")}
    if isinstance(value, list):
        return [_without_timings(item) for item in value]
    return value


def _arrays(folder: Path) -> dict[str, np.ndarray]:
    arrays = {}
    for path in sorted((folder / "jobs").rglob("*.npz")):
        with np.load(path) as data:
            arrays.update({f"{path.relative_to(folder)}/{k}": data[k] for k in data.files})
    return arrays


def test_common_dataset_smoke_runs_every_job_and_a_second_run_recomputes_nothing(
        smoke_experiment, capsys):
    folder = smoke_experiment("common-dataset")
    jobs = jobs_of(experiment_spec("common-dataset", "smoke"))
    assert {job.job_id for job in jobs} == set(_job_records(folder))
    records = _job_records(folder)
    for method in ("pilco", "dallaire", "deisenroth-peters", "filtered-pilco"):
        result = records[f"policy-{method}"]["result"]
        assert result["predicted_total_cost"] <= result["initial_total_cost"]
        evaluation = np.load(folder / "jobs" / f"policy-{method}" / "evaluation.npz")
        assert evaluation["latent_cost"].shape == (10, 21)
    assert records["dynamics"]["result"]["trajectories"] == 3
    before = {p: p.stat().st_mtime_ns for p in folder.rglob("*") if p.is_file()}
    start = time.perf_counter()
    assert main(["experiment", "common-dataset", "--preset", "smoke", "--out", str(folder),
                 "--no-progress"]) == 0
    assert time.perf_counter() - start < 30
    assert "all 6 jobs already done" in capsys.readouterr().err
    assert {p: p.stat().st_mtime_ns for p in folder.rglob("*") if p.is_file()} == before


def _start_smoke_full_rl(out: Path) -> tuple[list[str], subprocess.Popen]:
    """``fpilco experiment full-rl --preset smoke`` on one worker, in its own session."""
    command = [sys.executable, "-m", "harness", "experiment", "full-rl", "--preset", "smoke",
               "--out", str(out), "--workers", "1", "--no-progress"]
    return command, subprocess.Popen(command, cwd=ROOT, start_new_session=True,
                                     stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)


def test_an_interrupted_experiment_resumes_to_the_same_results(tmp_path, smoke_experiment):
    reference = smoke_experiment("full-rl")
    out = tmp_path / "interrupted"
    command, process = _start_smoke_full_rl(out)
    deadline = time.monotonic() + 400
    while time.monotonic() < deadline and process.poll() is None:
        if len(list(out.glob("jobs/*/job.json"))) >= 1:
            break
        time.sleep(0.1)
    assert process.poll() is None, process.stderr.read().decode()[-2000:]
    time.sleep(2.0)  # into the next job
    os.killpg(process.pid, signal.SIGKILL)  # the controller and its worker
    process.wait(timeout=60)
    finished = len(list(out.glob("jobs/*/job.json")))
    assert 1 <= finished < 4
    resumed = subprocess.run(command, cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert resumed.returncode == 0, resumed.stderr[-2000:]
    assert _job_records(out) == _job_records(reference)
    ours, theirs = _arrays(out), _arrays(reference)
    assert ours.keys() == theirs.keys()
    for name, value in theirs.items():
        np.testing.assert_array_equal(ours[name], value, err_msg=name)


def test_sigterm_to_the_controller_stops_its_workers_and_keeps_finished_jobs(tmp_path):
    """SIGTERM to the controlling process alone (as ``kill PID`` or a scheduler sends it)
    ends its pool workers too, instead of leaving them to run their jobs to the end."""
    out = tmp_path / "terminated"
    _, process = _start_smoke_full_rl(out)
    deadline = time.monotonic() + 300
    while time.monotonic() < deadline and not list(out.glob("jobs/*/config.json")):
        time.sleep(0.1)  # a worker has started its first job
    assert process.poll() is None, process.stderr.read().decode()[-2000:]
    process.send_signal(signal.SIGTERM)
    assert process.wait(timeout=120) != 0
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline:
        try:
            os.killpg(process.pid, 0)  # is any process of the experiment's group left?
        except ProcessLookupError:
            break
        time.sleep(0.2)
    else:
        os.killpg(process.pid, signal.SIGKILL)
        raise AssertionError("a worker process outlived the SIGTERM of its controller")
    assert not list(out.glob("jobs/*/job.json"))  # the running job was not finished


def test_the_ray_executor_gives_the_local_executors_numbers(tmp_path, smoke_experiment):
    pytest.importorskip("ray")
    # the common-data-set experiment: a chain of dependent jobs (data set, shared dynamics,
    # four policies) in 6 jobs, where the noise sweep's 10 independent runs took 4 minutes
    reference = smoke_experiment("common-dataset")
    out = tmp_path / "ray"
    run_experiment("common-dataset", out, preset="smoke", workers=2, executor="ray",
                   progress=False, log=lambda _: None)
    assert _job_records(out) == _job_records(reference)
    ours, theirs = _arrays(out), _arrays(reference)
    assert ours.keys() == theirs.keys()
    for name, value in theirs.items():
        np.testing.assert_array_equal(ours[name], value, err_msg=name)


def test_bad_experiment_arguments_are_refused(tmp_path, smoke_experiment, capsys):
    with pytest.raises(ValueError, match="unknown experiment 'full'"):
        run_experiment("full", tmp_path / "a", preset="smoke")
    with pytest.raises(ValueError, match="unknown executor"):
        run_experiment("full-rl", tmp_path / "a", preset="smoke", executor="slurm")
    with pytest.raises(ValueError, match="seeds must be distinct"):
        run_experiment("full-rl", tmp_path / "a", preset="smoke", seeds=(1, 1))
    assert not (tmp_path / "a").exists()
    folder = smoke_experiment("common-dataset")
    with pytest.raises(ValueError, match="another configuration"):
        run_experiment("common-dataset", folder, preset="paper")
    assert main(["experiment", "full-rl", "--preset", "smoke", "--out", str(folder),
                 "--no-progress"]) == 2
    assert "another configuration" in capsys.readouterr().err
    (tmp_path / "run").mkdir()
    (tmp_path / "run" / "experiment.json").write_text("{broken")
    with pytest.raises(ValueError, match="not a readable"):
        run_experiment("full-rl", tmp_path / "run", preset="smoke")


def test_jobs_finished_before_newer_options_still_count_as_done(tmp_path, smoke_experiment):
    """A ``job.json`` written before options were added (its parameters lack them) is the same
    job at their defaults, so an older experiment folder resumes without recomputing; a job
    with a changed option is still refused."""
    import shutil

    from harness.runs.experiments import is_done

    copy = tmp_path / "old"
    shutil.copytree(smoke_experiment("common-dataset"), copy)
    spec_path = copy / "experiment.json"
    spec = json.loads(spec_path.read_text())
    # the experiment.json of format 1: one flat table of sizes, without the later options
    del spec["format"], spec["learner"]
    spec["sizes"] = {"episode_steps": 20, "num_basis": 10, "num_inducing": 12,
                     "policy_iterations": 10, "dynamics_iterations": 10,
                     "warm_dynamics_iterations": 5, "ar_iterations": 20, "fresh_fits": 1,
                     "evaluation_executions": 10, "dataset_episodes": 2, "rl_episodes": 2,
                     "sweep_episodes": 1, "noise_factor": 3.0, "noise_levels": [1.0, 16.0],
                     "dataset_dynamics_workers": 1}
    spec_path.write_text(json.dumps(spec))
    jobs = {job.job_id: job for job in jobs_of(experiment_spec("common-dataset", "smoke"))}
    dropped = {"learning-run": lambda p: p["run"]["dynamics"].pop("obs_noise"),
               "shared-dynamics": lambda p: p["dynamics"].pop("snr_limit"),
               "policy": lambda p: p.pop("policy_cost_pole_length")}
    for job in jobs.values():
        path = copy / "jobs" / job.job_id / "job.json"
        record = json.loads(path.read_text())
        dropped[job.kind](record["params"])
        path.write_text(json.dumps(record))
        assert is_done(copy, job)
    _assert_resumes_as_done(copy)
    _assert_edited_job_is_another(copy, jobs["dynamics"],
                                  lambda params: params["dynamics"].update(angle_inputs="periodic"))


def _assert_resumes_as_done(folder) -> None:
    """The smoke common-dataset experiment in ``folder`` resumes with nothing left to run."""
    messages = []
    run_experiment("common-dataset", folder, preset="smoke", progress=False, log=messages.append)
    assert messages == [f"common-dataset: all 6 jobs already done in {folder}"]


def _assert_edited_job_is_another(folder, job, edit) -> None:
    """With ``edit(params)`` applied to its stored parameters, ``job`` is not done in
    ``folder``: they belong to another job."""
    from harness.runs.experiments import is_done

    path = folder / "jobs" / job.job_id / "job.json"
    record = json.loads(path.read_text())
    edit(record["params"])
    path.write_text(json.dumps(record))
    with pytest.raises(ValueError, match="belongs to another job"):
        is_done(folder, job)


def test_an_experiment_folder_of_run_format_one_resumes_as_done(tmp_path, smoke_experiment):
    """An experiment folder written before run format 2 removed ``dynamics.prior_mean`` and
    ``search.start_from``: its learner, its learning runs' ``config.json`` and its jobs'
    parameters hold them at their one value (``"euler"``, ``"best-previous"``); it is the
    same experiment, every job done. A job that held the other value is another job."""
    import shutil

    from harness.runs.config import RunConfig
    from harness.runs.experiments import is_done
    from harness.runs.learn import LearningRun

    copy = tmp_path / "old"
    shutil.copytree(smoke_experiment("common-dataset"), copy)

    def with_removed_options(record: dict) -> dict:
        return {**record, "dynamics": {**record["dynamics"], "prior_mean": "euler"},
                "search": {**record["search"], "start_from": "best-previous"}}

    spec_path = copy / "experiment.json"
    spec = json.loads(spec_path.read_text())
    spec["learner"] = with_removed_options(spec["learner"])
    spec_path.write_text(json.dumps(spec))
    config_path = copy / "jobs" / "dataset" / "config.json"
    config = json.loads(config_path.read_text())
    config_path.write_text(json.dumps({**with_removed_options(config), "format": 1}))
    jobs = {job.job_id: job for job in jobs_of(experiment_spec("common-dataset", "smoke"))}
    for job in jobs.values():
        path = copy / "jobs" / job.job_id / "job.json"
        record = json.loads(path.read_text())
        params = record["params"]
        if job.kind == "learning-run":
            params["run"] = with_removed_options(params["run"])
        elif job.kind == "shared-dynamics":
            params["dynamics"]["prior_mean"] = "euler"
        else:
            params["search"]["start_from"] = "best-previous"
        path.write_text(json.dumps(record))
        assert is_done(copy, job)
    _assert_resumes_as_done(copy)
    dataset = jobs["dataset"].params
    run = LearningRun(RunConfig.from_record(dataset["run"], dataset["episodes"]),
                      copy / "jobs" / "dataset", resume=True, progress=False)
    assert len(run.summaries) == jobs["dataset"].episodes  # the same run: it resumes
    _assert_edited_job_is_another(copy, jobs["policy-pilco"],
                                  lambda params: params["search"].update(start_from="previous"))


def test_the_tuned_preset_runs_the_learner_options_and_holds_the_known_camera_noise(tmp_path):
    """``--preset tuned`` is the paper's sizes with the learning benchmark's learner options;
    at smoke sizes with the same options the common-dataset jobs run, and the shared model
    holds the task's camera noise."""
    from algorithms.checkpoint import load_checkpoint
    from harness.runs.experiment_config import ExperimentConfig
    from harness.runs.experiments import ExperimentSpec, run_job
    from harness.runs.presets import build_run_config
    from harness.simulation.env import observation_noise_std

    tuned = experiment_spec("full-rl", "tuned").config
    assert tuned.sizes == experiment_spec("full-rl", "paper").sizes
    options = {"policy_cost_width": 0.25, "policy_cost_pole_length": 0.5,
               "dynamics": {"restarts": 1, "snr_limit": 100.0, "angle_inputs": "periodic",
                            "obs_noise": "known"}}
    job = jobs_of(experiment_spec("full-rl", "tuned", seeds=(1,)))[3]
    run = job.params["run"]
    assert (run["algorithm"], run["seed"], run["policy_cost_pole_length"]) == (
        "filtered-pilco", 1, 0.5)
    assert {k: run["dynamics"][k] for k in ("restarts", "snr_limit", "angle_inputs",
                                            "obs_noise")} == options["dynamics"]
    smoke = experiment_spec("common-dataset", "smoke").config
    learner = build_run_config("filtered-pilco", preset="smoke", overrides=options)
    jobs = jobs_of(ExperimentSpec("common-dataset", "smoke", (0,),
                                  ExperimentConfig(learner, smoke.sizes)))
    for one in jobs[:3]:  # the data set, the shared model and one policy
        run_job(one, str(tmp_path))
    shared = load_checkpoint(tmp_path / "jobs" / "dynamics" / "dynamics.npz")
    np.testing.assert_allclose(np.sqrt(np.diag(np.asarray(shared.dynamics.obs_noise_cov))),
                               observation_noise_std(3.0), rtol=1e-12)
    record = json.loads((tmp_path / "jobs" / jobs[2].job_id / "job.json").read_text())
    assert np.isfinite(record["result"]["predicted_total_cost"])


def test_growing_an_experiment_by_seeds_recomputes_no_finished_job(tmp_path, smoke_experiment):
    """``--seeds 0,1`` on a folder of seed 0 keeps every seed-0 job untouched and adds the
    seed-1 jobs, equal to those of a fresh experiment of seed 1; a folder of another
    configuration is still refused."""
    import shutil

    folder = tmp_path / "grown"
    shutil.copytree(smoke_experiment("full-rl"), folder)
    before = {p: p.stat().st_mtime_ns for p in folder.rglob("*") if p.is_file()
              and p.name != "experiment.json"}
    run_experiment("full-rl", folder, preset="smoke", seeds=(0, 1), workers=2, progress=False,
                   log=lambda _: None)
    assert json.loads((folder / "experiment.json").read_text())["seeds"] == [0, 1]
    assert {p: p.stat().st_mtime_ns for p in before} == before  # seed 0: nothing redone
    fresh = tmp_path / "fresh"
    run_experiment("full-rl", fresh, preset="smoke", seeds=(1,), workers=2, progress=False,
                   log=lambda _: None)
    grown = _job_records(folder)
    assert {k: v for k, v in grown.items() if k.endswith("seed1")} == _job_records(fresh)
    assert {k: v for k, v in grown.items() if k.endswith("seed0")} == \
        _job_records(smoke_experiment("full-rl"))
    with pytest.raises(ValueError, match="another configuration"):  # not a subset: refused
        run_experiment("full-rl", fresh, preset="smoke", seeds=(2,), progress=False)


def test_the_learning_benchmark_runs_its_deciding_rows_seed_by_seed_first():
    """Every row's seeds appear once; the rows of ``BENCHMARK_FIRST`` come first, seed-major
    (all of them for a seed before the next seed), then the other rows in order."""
    from harness.runs.experiments import BENCHMARK_FIRST, BENCHMARK_ROWS

    seeds = tuple(range(1, 11))
    ids = [job.job_id for job in jobs_of(experiment_spec("learning-benchmark", "paper", seeds))]
    rows = {row.name: row for row in BENCHMARK_ROWS}
    expected = {f"{row.name}-seed{seed}" for row in BENCHMARK_ROWS
                for seed in row.seeds_of(seeds)}
    assert len(ids) == len(set(ids)) and set(ids) == expected
    first = [i for i in ids if i.rsplit("-seed", 1)[0] in BENCHMARK_FIRST]
    assert ids[:len(first)] == first
    # Seed-major: the k-th seed of every deciding row before the (k+1)-th of any (a row with
    # an explicit seed list runs its seeds in that list's order).
    order = []
    for job_id in first:
        name, seed = job_id.rsplit("-seed", 1)
        order.append((rows[name].seeds_of(seeds).index(int(seed)), BENCHMARK_FIRST.index(name)))
    assert order == sorted(order)
    assert rows["learning-policy-restarts"].seeds_of(seeds) == (4, 8, 5, 3, 9)
    assert rows["learning-policy-restarts"].seeds_of((1, 2, 3)) == (3,)
