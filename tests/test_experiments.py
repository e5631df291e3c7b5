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


def test_an_interrupted_experiment_resumes_to_the_same_results(tmp_path, smoke_experiment):
    reference = smoke_experiment("full-rl")
    out = tmp_path / "interrupted"
    command = [sys.executable, "-m", "harness", "experiment", "full-rl", "--preset", "smoke",
               "--out", str(out), "--workers", "1", "--no-progress"]
    process = subprocess.Popen(command, cwd=ROOT, start_new_session=True,
                               stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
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


def test_the_ray_executor_gives_the_local_executors_numbers(tmp_path, smoke_experiment):
    pytest.importorskip("ray")
    reference = smoke_experiment("noise-sweep")
    out = tmp_path / "ray"
    run_experiment("noise-sweep", out, preset="smoke", workers=2, executor="ray",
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
    dynamics = copy / "jobs" / "dynamics" / "job.json"
    record = json.loads(dynamics.read_text())
    record["params"]["dynamics"]["angle_inputs"] = "periodic"
    dynamics.write_text(json.dumps(record))
    with pytest.raises(ValueError, match="belongs to another job"):
        is_done(copy, jobs["dynamics"])
