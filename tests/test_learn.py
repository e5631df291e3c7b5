"""``fpilco run`` end to end at reduced sizes: every method learns for two episodes and writes
valid records; a run killed mid-episode and resumed equals an uninterrupted one; bad input is
refused and changes nothing; a method registered from outside the package runs."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

import algorithms
from algorithms.checkpoint import load_checkpoint
from algorithms.dynamics import DynamicsConfig
from algorithms.policy import PolicyConfig
from algorithms.policy_search import PolicySearchConfig
from harness.cli import main
from harness.records.logs import read_episode
from harness.runs.learn import RunConfig, run_learning

ROOT = Path(__file__).resolve().parents[1]
STEPS = 15
SMALL = RunConfig(
    algorithm="filtered-pilco", noise_factor=3.0, episodes=2, seed=3,
    evaluation_executions=4, episode_steps=STEPS,
    policy=PolicyConfig(num_basis=8),
    search=PolicySearchConfig(max_iterations=4),
    dynamics=DynamicsConfig(num_inducing=10, iterations=4, warm_iterations=3, ar_iterations=10,
                            fresh_fits=1),
)
SMALL_FLAGS = ["--noise", "3", "--episodes", "2", "--seed", "3", "--evaluations", "4",
               "--episode-steps", str(STEPS), "--policy-basis", "8", "--dynamics-inducing", "10",
               "--policy-iterations", "4", "--dynamics-iterations", "4",
               "--dynamics-warm-iterations", "3", "--no-progress", "--no-figures"]


def _quiet_run(config: RunConfig, out: Path, resume: bool = False):
    return run_learning(config, out, resume=resume, progress=False, log=lambda line: None)


@pytest.fixture(scope="module")
def filtered_run(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("runs") / "filtered"
    _quiet_run(SMALL, out)
    return out


@pytest.mark.parametrize("algorithm", ["pilco", "dallaire", "deisenroth-peters",
                                       "filtered-pilco-belief"])
def test_each_method_finishes_a_small_learning_run(tmp_path, algorithm):
    summaries = _quiet_run(replace(SMALL, algorithm=algorithm, figures=False), tmp_path / "run")
    assert [s["kind"] for s in summaries] == ["random", "learning", "learning"]
    _check_records(tmp_path / "run", algorithm, summaries)


def test_the_filtered_run_writes_valid_records(filtered_run):
    summaries = [json.loads(line) for line in (filtered_run / "summary.jsonl").read_text()
                 .splitlines()]
    _check_records(filtered_run, "filtered-pilco", summaries)
    assert (filtered_run / "figures" / "episode_0002.png").read_bytes()[:4] == b"\x89PNG"
    config = json.loads((filtered_run / "config.json").read_text())
    assert config["kind"] == "fpilco.run" and config["algorithm"] == "filtered-pilco"
    assert config["problem"]["horizon"] == STEPS


def _check_records(run: Path, algorithm: str, summaries: list[dict]) -> None:
    filtered = algorithm != "pilco"
    for summary in summaries:
        index = summary["episode"]
        episode = read_episode(run / "episodes" / f"episode_{index:04d}.mcap")
        assert episode.num_steps == STEPS and episode.num_states == STEPS + 1
        np.testing.assert_allclose(summary["episode_cost"]["total"], episode.cost.sum())
        if summary["kind"] == "random":
            assert not episode.has_belief
            continue
        assert episode.has_belief == filtered
        assert summary["policy"]["predicted_total_cost"] <= summary["policy"][
            "initial_total_cost"]
        evaluation = np.load(run / "evaluations" / f"episode_{index:04d}.npz")
        assert evaluation["latent_cost"].shape == (4, STEPS + 1)
        assert evaluation["predicted_cost_mean"].shape == (STEPS + 1,)
        assert evaluation["predicted_state_cov"].shape == (STEPS + 1, 4, 4)
        assert np.all((evaluation["latent_cost"] >= 0) & (evaluation["latent_cost"] <= 1))
        assert summary["evaluation"]["executions"] == 4
        # the checkpoint's controller, run on the logged observations, gives the logged actions
        checkpoint = load_checkpoint(run / "checkpoints" / f"episode_{index:04d}.npz")
        assert checkpoint.method == algorithm
        controller = algorithms.load_controller(run, index)
        state = controller.init()
        for t in range(STEPS):
            state, u = controller.step(state, episode.observation[t])
            assert u.shape == (1,) and abs(u[0]) <= 10.0
            np.testing.assert_allclose(u, episode.action[t], rtol=1e-9, atol=1e-9)
            if filtered:
                np.testing.assert_allclose(controller.belief(state)[0], episode.belief_mean[t],
                                           rtol=1e-9, atol=1e-9)


def test_the_policy_objective_is_compiled_once_per_run(filtered_run):
    lines = [json.loads(line) for line in (filtered_run / "summary.jsonl").read_text()
             .splitlines()]
    counts = [s["timing"]["policy_objective_compilations"] for s in lines[1:]]
    assert counts[0] == counts[-1] >= 1  # nothing new compiled after the first episode
    assert {s["dynamics"]["padded_trajectories"] for s in lines[1:]} == {4}


# A process running SMALL into argv[1] (resuming with a second argument), as `fpilco run` does.
RUN_SMALL = """
import sys
from algorithms import runtime
runtime.configure()
from harness.runs.learn import run_learning
from tests.test_learn import SMALL
run_learning(SMALL, sys.argv[1], resume=len(sys.argv) > 2, progress=False)
"""


def _comparable(run: Path) -> dict:
    """Everything a run wrote, but timings and creation dates."""
    summaries = [json.loads(line) for line in (run / "summary.jsonl").read_text().splitlines()]
    for summary in summaries:
        summary.pop("timing")
    arrays = {}
    for path in sorted((run / "checkpoints").glob("*.npz")) + sorted(
            (run / "evaluations").glob("*.npz")):
        with np.load(path) as data:
            arrays.update({f"{path.parent.name}/{path.name}/{k}": data[k] for k in data.files})
    for path in sorted((run / "episodes").glob("*.mcap")):
        episode = read_episode(path)
        for name in ("latent_state", "observation", "action", "cost", "belief_mean"):
            arrays[f"{path.name}/{name}"] = getattr(episode, name)
    return {"summaries": summaries, "arrays": arrays}


def test_a_run_killed_mid_episode_and_resumed_equals_an_uninterrupted_one(tmp_path, filtered_run):
    out = tmp_path / "killed"
    command = [sys.executable, "-c", RUN_SMALL, str(out)]
    process = subprocess.Popen(command, cwd=ROOT, stdout=subprocess.DEVNULL,
                               stderr=subprocess.PIPE)
    summary = out / "summary.jsonl"
    deadline = time.monotonic() + 400
    while time.monotonic() < deadline and process.poll() is None:
        if summary.exists() and len(summary.read_text().splitlines()) >= 2:
            break  # episodes 0 and 1 are finished: episode 2 is being computed
        time.sleep(0.05)
    assert process.poll() is None, process.stderr.read().decode()[-2000:]
    time.sleep(1.0)
    process.send_signal(signal.SIGKILL)
    process.wait(timeout=60)
    assert len(summary.read_text().splitlines()) == 2
    resumed = subprocess.run([*command, "resume"], cwd=ROOT, capture_output=True, text=True,
                             timeout=600)
    assert resumed.returncode == 0, resumed.stderr[-2000:]
    assert not list(out.rglob(".*.tmp")) and not list(out.rglob(".*.partial"))
    killed, reference = _comparable(out), _comparable(filtered_run)
    assert killed["summaries"] == reference["summaries"]
    assert killed["arrays"].keys() == reference["arrays"].keys()
    for name, value in reference["arrays"].items():
        np.testing.assert_array_equal(killed["arrays"][name], value, err_msg=name)


def test_bad_input_is_refused_clearly_and_changes_nothing(tmp_path, filtered_run, capsys):
    with pytest.raises(ValueError, match=r"known algorithms: .*filtered-pilco.*pilco"):
        _quiet_run(replace(SMALL, algorithm="pilko"), tmp_path / "a")
    assert not (tmp_path / "a").exists()
    with pytest.raises(SystemExit):
        main(["run", "--algorithm", "pilco", "--out", str(tmp_path / "b"), "--episodes", "0"])
    with pytest.raises(SystemExit):
        main(["run", "--algorithm", "pilco", "--out", str(tmp_path / "b"), "--noise", "-1"])
    with pytest.raises(ValueError, match="noise_factor"):
        RunConfig(algorithm="pilco", noise_factor=-1.0)
    with pytest.raises(ValueError, match="episodes"):
        RunConfig(algorithm="pilco", episodes=0)
    assert not (tmp_path / "b").exists()
    before = {p: p.read_bytes() for p in filtered_run.rglob("*") if p.is_file()}
    with pytest.raises(ValueError, match=r"another configuration.*noise_factor"):
        _quiet_run(replace(SMALL, noise_factor=1.0), filtered_run, resume=True)
    with pytest.raises(ValueError, match=r"already holds a run.*resume"):
        _quiet_run(SMALL, filtered_run)
    assert main(["run", "--algorithm", "filtered-pilco", "--out", str(filtered_run),
                 *SMALL_FLAGS]) == 2
    assert "already holds a run" in capsys.readouterr().err
    assert {p: p.read_bytes() for p in filtered_run.rglob("*") if p.is_file()} == before


def test_a_corrupt_run_folder_is_refused(tmp_path, filtered_run):
    import shutil

    copy = tmp_path / "copy"
    shutil.copytree(filtered_run, copy)
    (copy / "checkpoints" / "episode_0001.npz").unlink()
    with pytest.raises(ValueError, match=r"episode 1 is marked finished.*missing"):
        _quiet_run(SMALL, copy, resume=True)
    (copy / "summary.jsonl").write_text('{"episode": 0}\n{not json\n')
    with pytest.raises(ValueError, match="line 2 is not JSON"):
        _quiet_run(SMALL, copy, resume=True)


PLUGIN = '''
"""A fifth method: Filtered PILCO's prediction, executed on the raw observation."""
from algorithms.controllers import OBSERVATION_FEEDBACK
from algorithms.methods import Method, register_method
from algorithms.methods.predictions import filtered

register_method(Method("test-plugin-method", predict=filtered, controller=OBSERVATION_FEEDBACK,
                       summary="filtered prediction, unfiltered execution"), replace=True)
'''


def test_a_method_registered_from_outside_the_package_runs_a_learning_run(tmp_path):
    plugin = tmp_path / "my_method.py"
    plugin.write_text(PLUGIN)
    out = tmp_path / "plugin_run"
    code = main(["run", "--plugin", str(plugin), "--algorithm", "test-plugin-method",
                 "--out", str(out), *SMALL_FLAGS[:2], "--episodes", "1", *SMALL_FLAGS[4:]])
    assert code == 0
    summaries = [json.loads(line) for line in (out / "summary.jsonl").read_text().splitlines()]
    assert [s["algorithm"] for s in summaries] == ["test-plugin-method"] * 2
    assert not read_episode(out / "episodes" / "episode_0001.mcap").has_belief
    assert json.loads((out / "config.json").read_text())["plugins"] == [str(plugin)]


def test_a_run_folder_written_before_the_newer_options_resumes(tmp_path, filtered_run):
    """A ``config.json`` without the options added later (``angle_inputs``, ``exploration``,
    ``policy_cost_width``, ``policy_cost_pole_length``, ``policy_horizon``, the dynamics'
    ``restarts``, ``snr_limit`` and ``obs_noise``) is the same
    configuration at their defaults; a changed option is still refused."""
    import shutil

    copy = tmp_path / "old"
    shutil.copytree(filtered_run, copy)
    config_path = copy / "config.json"
    record = json.loads(config_path.read_text())
    del record["dynamics"]["angle_inputs"], record["search"]["exploration"]
    del record["dynamics"]["restarts"], record["dynamics"]["snr_limit"]
    del record["dynamics"]["obs_noise"]
    del record["policy_cost_width"], record["policy_cost_pole_length"]
    del record["policy_horizon"]
    config_path.write_text(json.dumps(record))
    summaries = _quiet_run(SMALL, copy, resume=True)  # nothing to do: both episodes are done
    assert len(summaries) == 3
    with pytest.raises(ValueError, match=r"another configuration.*dynamics"):
        _quiet_run(replace(SMALL, dynamics=replace(SMALL.dynamics, angle_inputs="trig")), copy,
                   resume=True)


def test_the_policy_cost_width_changes_the_learner_not_the_score(tmp_path):
    """``policy_cost_width`` is the learner's cost: its predictions and checkpoints use it;
    executions and evaluations score the task's (paper) cost."""
    from harness.simulation.env import TaskConfig

    config = replace(SMALL, algorithm="pilco", episodes=1, policy_cost_width=0.1,
                     policy_cost_pole_length=0.5, figures=False)
    summaries = _quiet_run(config, tmp_path / "run")
    checkpoint = load_checkpoint(tmp_path / "run" / "checkpoints" / "episode_0001.npz")
    assert checkpoint.problem.cost_width == 0.1 and checkpoint.problem.pole_length == 0.5
    episode = read_episode(tmp_path / "run" / "episodes" / "episode_0001.mcap")
    task = TaskConfig(noise_factor=3.0, episode_steps=STEPS)
    from algorithms.problem import saturating_cost

    paper_cost = saturating_cost(episode.latent_state, task.pole_length, task.cost_width)
    np.testing.assert_allclose(episode.cost, paper_cost, rtol=1e-12)
    assert summaries[1]["episode_cost"]["total"] == pytest.approx(float(episode.cost.sum()))
    with pytest.raises(ValueError, match="policy_cost_width"):
        RunConfig(algorithm="pilco", policy_cost_width=-0.1)
    with pytest.raises(ValueError, match="policy_cost_pole_length"):
        RunConfig(algorithm="pilco", policy_cost_pole_length=float("inf"))


def test_a_longer_policy_horizon_is_the_learners_and_records_keep_the_episodes_rows(tmp_path):
    """``--policy-horizon``: the policy search predicts that many steps (the checkpoint's
    problem says so and the predicted total covers them), while the recorded prediction is the
    first ``T + 1`` rows of that same prediction, row for row beside the executions, its cost
    rescored to the task's (the default learner's cost geometry is the authors')."""
    from algorithms.methods import get_method
    from algorithms.methods.predictions import scored
    from algorithms.policy_search import predict
    from algorithms.problem import ControlProblem

    horizon = STEPS + 7
    out = tmp_path / "run"
    assert main(["run", "--algorithm", "filtered-pilco", "--out", str(out), *SMALL_FLAGS[:2],
                 "--episodes", "1", *SMALL_FLAGS[4:], "--policy-horizon", str(horizon)]) == 0
    config = json.loads((out / "config.json").read_text())
    assert config["policy_horizon"] == horizon and config["problem"]["horizon"] == horizon
    checkpoint = load_checkpoint(out / "checkpoints" / "episode_0001.npz")
    assert checkpoint.problem.horizon == horizon
    learner = predict(get_method("filtered-pilco"), checkpoint.policy_params,
                      checkpoint.dynamics, checkpoint.problem, checkpoint.pseudo_noise_std)
    assert learner.cost_mean.shape == (horizon + 1,)
    recorded = np.load(out / "evaluations" / "episode_0001.npz")
    assert recorded["predicted_cost_mean"].shape == (STEPS + 1,)
    assert recorded["predicted_state_cov"].shape == (STEPS + 1, 4, 4)
    assert config["policy_cost_pole_length"] == 0.5  # so the rescoring below is a real one
    task_cost = scored(learner, ControlProblem(horizon=horizon)).cost_mean
    np.testing.assert_allclose(recorded["predicted_cost_mean"], task_cost[:STEPS + 1],
                               rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(recorded["predicted_state_mean"],
                               learner.state_mean[:STEPS + 1], rtol=1e-9, atol=1e-12)
    summary = [json.loads(line) for line in (out / "summary.jsonl").read_text().splitlines()][1]
    assert summary["policy"]["predicted_total_cost"] == pytest.approx(
        float(np.sum(learner.cost_mean)), rel=1e-9)
    assert summary["predicted_cost"]["total"] == pytest.approx(
        float(np.sum(recorded["predicted_cost_mean"])), rel=1e-12)
    episode = read_episode(out / "episodes" / "episode_0001.mcap")
    assert episode.num_steps == STEPS  # the execution keeps the episode's length
    for bad in (STEPS - 1, 0, True, 20.5):
        with pytest.raises(ValueError, match="policy_horizon"):
            RunConfig(algorithm="pilco", episode_steps=STEPS, policy_horizon=bad)


def test_a_scale_mixture_of_widths_is_the_learners_cost(tmp_path):
    """``--policy-cost-width 0.25 0.1``: the learner's problem holds the mixture (config,
    checkpoint), its predicted total is the mixture's, and the recorded prediction is rescored
    to the task's cost like any learner cost; a bad mixture is refused."""
    from algorithms.core import cartpole_cost_moments
    from algorithms.methods import get_method
    from algorithms.policy_search import predict
    from algorithms.problem import ControlProblem

    out = tmp_path / "run"
    assert main(["run", "--algorithm", "pilco", "--out", str(out), *SMALL_FLAGS[:2],
                 "--episodes", "1", *SMALL_FLAGS[4:], "--policy-cost-width", "0.25", "0.1"]) == 0
    config = json.loads((out / "config.json").read_text())
    assert config["policy_cost_width"] == [0.25, 0.1]
    assert config["problem"]["cost_width"] == [0.25, 0.1]
    checkpoint = load_checkpoint(out / "checkpoints" / "episode_0001.npz")
    assert checkpoint.problem.cost_width == (0.25, 0.1)
    learner = predict(get_method("pilco"), checkpoint.policy_params, checkpoint.dynamics,
                      checkpoint.problem, checkpoint.pseudo_noise_std)
    pole = config["policy_cost_pole_length"]  # the default learner's: the authors' 0.5
    assert pole == checkpoint.problem.pole_length == 0.5
    mixture = [cartpole_cost_moments(m, S, pole, (0.25, 0.1))[0]
               for m, S in zip(learner.state_mean, learner.state_cov, strict=True)]
    np.testing.assert_allclose(learner.cost_mean, mixture, rtol=1e-10, atol=1e-13)
    summary = [json.loads(line) for line in (out / "summary.jsonl").read_text().splitlines()][1]
    assert summary["policy"]["predicted_total_cost"] == pytest.approx(float(np.sum(mixture)))
    recorded = np.load(out / "evaluations" / "episode_0001.npz")["predicted_cost_mean"]
    paper = [cartpole_cost_moments(m, S, 0.2, 0.25)[0]
             for m, S in zip(learner.state_mean, learner.state_cov, strict=True)]
    np.testing.assert_allclose(recorded, paper, rtol=1e-9, atol=1e-12)
    assert not np.allclose(recorded, mixture)
    resumed = RunConfig.from_record(config, episodes=1)
    assert resumed.policy_cost_width == (0.25, 0.1)
    assert ControlProblem.from_record(config["problem"]) == checkpoint.problem
    for bad in ((), (0.25, -0.1), (0.25, float("nan")), (0.25, True)):
        with pytest.raises(ValueError, match="policy_cost_width"):
            RunConfig(algorithm="pilco", policy_cost_width=bad)
        if bad:
            with pytest.raises(ValueError, match="cost_width"):
                ControlProblem(cost_width=bad)
    assert RunConfig(algorithm="pilco", policy_cost_width=(0.1,)).policy_cost_width == 0.1


def test_dynamics_restarts_from_the_command_line(tmp_path):
    """``--dynamics-restarts 1``: every episode's summary lists both fits' losses and the run
    keeps the lower; the option is part of the run's configuration."""
    from harness.cli import main

    out = tmp_path / "run"
    assert main(["run", "--algorithm", "pilco", "--out", str(out), *SMALL_FLAGS[:2],
                 "--episodes", "1", *SMALL_FLAGS[4:], "--dynamics-restarts", "1"]) == 0
    assert json.loads((out / "config.json").read_text())["dynamics"]["restarts"] == 1
    learning = [json.loads(line) for line in (out / "summary.jsonl").read_text().splitlines()][1]
    losses = learning["dynamics"]["fit_losses"]
    assert len(losses) == 2 and learning["dynamics"]["final_loss"] == min(losses)


def test_a_run_folders_config_json_loads_back_to_its_configuration(tmp_path, filtered_run):
    """``--config run/config.json`` gives the run's configuration again: resuming a copy of
    the finished run with it and nothing else redoes nothing."""
    import shutil

    from harness.runs.presets import build_run_config

    assert build_run_config(config_file=filtered_run / "config.json", episodes=2) == SMALL
    copy = tmp_path / "copy"
    shutil.copytree(filtered_run, copy)
    before = {p: p.read_bytes() for p in copy.rglob("*") if p.is_file()}
    assert main(["run", "--config", str(copy / "config.json"), "--episodes", "2",
                 "--out", str(copy), "--resume", "--no-progress"]) == 0
    assert {p: p.read_bytes() for p in copy.rglob("*") if p.is_file()} == before


def test_a_run_through_a_camera_that_loses_frames_learns_from_the_delivered_ones(tmp_path):
    """``fpilco run --preset smoke --camera dropout:0.2``: two learning episodes after the
    random one; every log (the random episode's too) marks its lost frames, which repeat the
    reading before; config.json records the camera; each fit's summary counts the lost frames
    of the episodes before it; the checkpoint's controller, given the logged observations and
    flags, gives the logged actions and beliefs; a resumed run reads the same flags back.
    The random episode (20 steps) leaves 9 transitions between delivered frames: fewer than
    the smoke preset's 12 inducing inputs, so the first fit has 9 pseudo-inputs, which the
    second, a warm start (the smoke preset's one fresh fit), keeps."""
    from harness.runs.learn import LearningRun
    from harness.runs.presets import build_run_config

    flags = ["run", "--preset", "smoke", "--algorithm", "filtered-pilco", "--camera",
             "dropout:0.2", "--episodes", "2", "--seed", "4", "--no-progress", "--no-figures"]
    out = tmp_path / "lossy"
    assert main([*flags, "--out", str(out)]) == 0
    record = json.loads((out / "config.json").read_text())
    assert record["camera"] == "dropout:0.2"
    summaries = [json.loads(line) for line in (out / "summary.jsonl").read_text().splitlines()]
    assert [s["kind"] for s in summaries] == ["random", "learning", "learning"]
    episodes = [read_episode(out / "episodes" / f"episode_{i:04d}.mcap") for i in range(3)]
    for episode in episodes:
        valid = episode.frame_valid
        assert valid is not None and valid.shape == (episode.num_states,) and valid[0]
        lost = np.flatnonzero(~valid)
        np.testing.assert_array_equal(episode.observation[lost], episode.observation[lost - 1])
    assert 0 < np.mean([~e.frame_valid[1:] for e in episodes]) < 0.4  # 60 frames at P = 0.2
    for index in (1, 2):  # the evaluations keep their flags (10 executions of 21 frames)
        with np.load(out / "evaluations" / f"episode_{index:04d}.npz") as evaluation:
            flags = evaluation["frame_valid"]
            assert flags.dtype == bool and flags.shape == evaluation["latent_cost"].shape
        assert flags.shape == (10, 21) and flags[:, 0].all() and 0 < np.mean(~flags) < 0.4
    for index in (1, 2):
        assert summaries[index]["dynamics"]["lost_frames"] == sum(
            np.count_nonzero(~e.frame_valid) for e in episodes[:index])
        episode = episodes[index]
        controller = algorithms.load_controller(out, index)
        state = controller.init()
        for t in range(episode.num_steps):
            state, u = controller.step(state, episode.observation[t],
                                       valid=bool(episode.frame_valid[t]))
            np.testing.assert_allclose(u, episode.action[t], rtol=1e-9, atol=1e-9)
            np.testing.assert_allclose(controller.belief(state)[0], episode.belief_mean[t],
                                       rtol=1e-9, atol=1e-9)
    pseudo_inputs = [np.load(out / "checkpoints" / f"episode_{i:04d}.npz")
                     ["dynamics/model/inputs"].shape[0] for i in (1, 2)]
    assert pseudo_inputs == [9, 9]
    config = build_run_config(config_file=out / "config.json", episodes=2)
    assert config.camera == "dropout:0.2"
    finished = LearningRun(config, out, resume=True, progress=False)._finished_data()
    valid = finished.trajectories().frame_valid
    np.testing.assert_array_equal(valid, np.stack([e.frame_valid for e in episodes]))
