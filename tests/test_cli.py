"""The ``fpilco`` command line: help, bench output and clear errors."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np
import pytest

from algorithms import runtime
from harness.cli import main


def test_help_lists_every_command():
    out = subprocess.run([sys.executable, "-m", "harness", "--help"], capture_output=True,
                         text=True, check=True).stdout
    for command in ("simulate", "bench", "replay", "render"):
        assert command in out


def test_bench_env_writes_json_with_the_machine(tmp_path, capsys):
    out = tmp_path / "bench.json"
    assert main(["bench", "env", "--out", str(out)]) == 0
    figures = json.loads(out.read_text())
    assert json.loads(capsys.readouterr().out) == figures
    assert figures["machine"]["cores_visible"] >= 1
    # The cores the command was allowed, and those of its (pinned) process: see algorithms.
    assert figures["machine"]["cores_usable"] == len(runtime.allowed_cpus())
    assert figures["machine"]["cores_per_process"] == len(os.sched_getaffinity(0))
    assert figures["env"]["mujoco_control_steps_per_s"] > 0
    assert figures["env"]["dm_control_env_steps_per_s"] > 0
    for key in ("host_speed_before", "host_speed_after"):  # the host's state, for comparisons
        assert set(figures[key]) == {"exp_sum_ns_per_element", "small_ops_scan_step_us",
                                    "memory_sum_gb_per_s"}
        assert all(np.isfinite(value) and value > 0 for value in figures[key].values())
    steal = figures["host_cpu_steal_percent"]
    assert set(steal) == {"env", "whole_run"}
    assert all(value is None or 0.0 <= value <= 100.0 for value in steal.values())


def test_steal_percent_of_two_readings():
    from harness.bench.run import cpu_times, steal_percent

    assert steal_percent((10.0, 1000.0), (30.0, 1400.0)) == pytest.approx(5.0)
    assert steal_percent(None, (1.0, 2.0)) is None
    assert steal_percent((1.0, 2.0), (1.0, 2.0)) is None  # no time passed
    reading = cpu_times()
    if reading is not None:  # Linux
        steal, total = reading
        assert 0.0 <= steal <= total


def test_unknown_bench_target_is_a_clear_error(capsys):
    assert main(["bench", "gpu"]) == 2
    assert "unknown benchmark" in capsys.readouterr().err


def test_negative_noise_is_refused_by_the_parser(capsys):
    with pytest.raises(SystemExit) as exit_:
        main(["simulate", "--noise", "-1", "--out", "x"])
    assert exit_.value.code == 2
    assert "must be a finite number >= 0" in capsys.readouterr().err


def test_interrupt_exits_130_with_the_streams_flushed():
    # The command leaves by os._exit after Ctrl-C (interpreter teardown crashed after an
    # interrupted XLA compilation); what it printed before must still come out.
    script = (
        "import harness.cli as cli\n"
        "def interrupted(args):\n"
        "    print('partial output before the interrupt')\n"
        "    raise KeyboardInterrupt\n"
        "cli._COMMANDS['render'] = interrupted\n"
        "import sys; sys.argv = ['fpilco', 'render', 'missing.mcap', '--out', 'x.gif']\n"
        "cli.console_main()\n"
    )
    environment = {key: value for key, value in os.environ.items() if key != "PYTHONUNBUFFERED"}
    run = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                         env=environment)  # stdout block-buffered, as in a pipe
    assert run.returncode == 130
    assert "partial output before the interrupt" in run.stdout
    assert "fpilco render: interrupted; finished work is kept" in run.stderr


def test_console_exit_code_of_a_clear_error(tmp_path):
    run = subprocess.run([sys.executable, "-m", "harness", "render", str(tmp_path / "none.mcap"),
                          "--out", str(tmp_path / "x.gif")],
                         capture_output=True, text=True)
    assert run.returncode == 2
    assert "fpilco render: error:" in run.stderr


def test_replay_writes_a_recording_beside_the_log(tmp_path, capsys):
    from harness.runs.simulate import SimulationConfig, simulate_random

    [log] = simulate_random(SimulationConfig(episodes=1, noise_factor=3.0, seed=0, steps=5),
                            tmp_path, progress=False)
    assert main(["replay", str(log)]) == 0
    out = tmp_path / "episode_0000.rrd"
    assert f"wrote {out}" in capsys.readouterr().out
    assert out.stat().st_size > 0


def test_replay_of_a_truncated_log_is_a_clear_error(tmp_path, capsys):
    from harness.runs.simulate import SimulationConfig, simulate_random

    [log] = simulate_random(SimulationConfig(episodes=1, noise_factor=3.0, seed=0, steps=5),
                            tmp_path, progress=False)
    log.write_bytes(log.read_bytes()[:100])
    assert main(["replay", str(log), "--out", str(tmp_path / "never.rrd")]) == 2
    error = capsys.readouterr().err
    assert "fpilco replay: error:" in error and "truncated" in error
    assert not (tmp_path / "never.rrd").exists()


def test_every_experiment_is_a_choice_of_the_experiment_command():
    """The command's choices are the experiments' registry (a new experiment is reachable)."""
    from harness.cli import build_parser
    from harness.runs.experiments import EXPERIMENTS

    for name in EXPERIMENTS:
        assert build_parser().parse_args(["experiment", name, "--out", "x"]).name == name
