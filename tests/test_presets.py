"""Presets, configuration files and command-line options of ``fpilco run``
(``harness.runs.presets``): every option reaches its field, presets differ from ``paper``
only where they say, files load strictly, bad input is refused and writes nothing."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from harness.cli import _RUN_OPTIONS, build_parser, main, run_overrides
from harness.runs.config import RUN_FORMAT
from harness.runs.learn import RunConfig
from harness.runs.presets import PRESETS, build_run_config, merge

# A value off every default for each option, as typed on the command line, and the field
# value it must give.
OFF_DEFAULT = {
    "--noise": ("1.5", 1.5), "--episode-steps": ("33", 33), "--seed": ("7", 7),
    "--camera": ("outliers:0.1:5", "outliers:0.1:5"),
    "--evaluations": ("9", 9), "--plugin": ("my_method.py", ("my_method.py",)),
    # FITC learns no camera noise to hold: with the default's estimated noise, it is refused
    "--dynamics-method": (["fitc", "--dynamics-obs-noise", "learnt"], "fitc"),
    "--dynamics-inducing": ("13", 13),
    "--dynamics-iterations": ("11", 11), "--dynamics-warm-iterations": ("6", 6),
    "--dynamics-angle-inputs": ("trig", "trig"),
    "--dynamics-angle-lengthscale": ("shared", "shared"), "--dynamics-restarts": ("2", 2),
    # an ensemble of the restarts' fits needs restarts
    "--dynamics-keep": (["all", "--dynamics-restarts", "1"], "all"),
    "--dynamics-process-noise": ("calibrated", "calibrated"),
    "--dynamics-obs-noise": ("known", "known"), "--dynamics-snr-limit": ("77", 77.0),
    "--dynamics-warm-start": ("none", "none"), "--dynamics-fresh-fits": ("3", 3),
    "--dynamics-workers": ("2", 2), "--policy-basis": ("12", 12),
    "--policy-iterations": ("21", 21), "--policy-restarts": ("3", 3),
    "--policy-restart-above": ("0.6", 0.6),
    "--policy-exploration": ("-0.5", -0.5), "--policy-horizon": ("90", 90),
    "--policy-cost-width": (["0.3", "0.1"], (0.3, 0.1)),
    "--policy-cost-pole-length": ("0.4", 0.4),
}


def _field(config: RunConfig, path: str):
    value = config
    for name in path.split("."):
        value = getattr(value, name)
    return value


def _parse(*flags: str):
    return build_parser().parse_args(["run", "--algorithm", "pilco", "--out", "x", *flags])


@pytest.mark.parametrize("flag, path", [(flag, path) for _, flag, path, _ in _RUN_OPTIONS])
def test_every_run_option_reaches_its_configuration_field(flag, path):
    typed, expected = OFF_DEFAULT[flag]
    typed = typed if isinstance(typed, list) else [typed]
    args = _parse(flag, *typed)
    default = _field(build_run_config("pilco"), path)
    config = build_run_config("pilco", overrides=run_overrides(args))
    assert _field(config, path) == expected != default
    # Nothing else moved.
    changed = {key for key, value in config.to_record().items()
               if build_run_config("pilco").to_record()[key] != value}
    assert changed == {path.split(".")[0]}


def test_the_earlier_spellings_of_renamed_options_still_work():
    from harness.cli import _RENAMED_OPTIONS

    for old, new in _RENAMED_OPTIONS.items():
        typed, _ = OFF_DEFAULT[new]
        typed = typed if isinstance(typed, list) else [typed]
        assert run_overrides(_parse(old, *typed)) == run_overrides(_parse(new, *typed))
    assert "--inducing" not in build_parser()._subparsers._group_actions[0].choices[
        "run"].format_help()


def test_the_default_preset_is_the_learning_one():
    assert build_run_config("pilco") == build_run_config("pilco", preset="learning")
    assert _parse().preset == "learning"
    assert build_parser().parse_args(["experiment", "full-rl", "--out", "x"]).preset is None


def test_options_not_given_leave_the_preset_alone():
    assert run_overrides(_parse()) == {}
    learning = build_run_config("pilco", preset="learning",
                                overrides=run_overrides(_parse("--seed", "4")))
    assert learning.dynamics.obs_noise == "estimated" and learning.seed == 4


@pytest.mark.parametrize("preset", sorted(PRESETS))
def test_presets_differ_from_paper_only_where_they_say(preset):
    paper = build_run_config("pilco", preset="paper").to_record()
    assert paper == RunConfig("pilco").to_record()  # the dataclass defaults
    record = build_run_config("pilco", preset=preset).to_record()
    assert record == merge(paper, PRESETS[preset])
    for key, value in PRESETS[preset].items():
        if isinstance(value, dict):
            for name, inner in value.items():
                assert record[key][name] == inner != paper[key][name], (key, name)
        else:
            assert record[key] == value != paper[key], key


def test_learning_and_tuned_differ_only_in_the_camera_noise_and_restarts():
    learning = build_run_config("pilco", preset="learning").to_record()
    tuned = build_run_config("pilco", preset="tuned").to_record()
    assert {k for k in learning if learning[k] != tuned[k]} == {"dynamics"}
    assert {k for k in learning["dynamics"] if learning["dynamics"][k] != tuned["dynamics"][k]} \
        == {"obs_noise", "restarts"}


def test_a_toml_file_configures_a_run_and_options_override_it(tmp_path):
    path = tmp_path / "run.toml"
    path.write_text('algorithm = "filtered-pilco"\nnoise_factor = 2.0\n'
                    '[dynamics]\nobs_noise = "estimated"\nsnr_limit = 100.0\n'
                    '[search]\nmax_iterations = 50\n')
    config = build_run_config(config_file=path, overrides={"search": {"max_iterations": 60}})
    assert config.algorithm == "filtered-pilco" and config.noise_factor == 2.0
    assert config.dynamics.obs_noise == "estimated" and config.dynamics.snr_limit == 100.0
    assert config.search.max_iterations == 60
    assert build_run_config("pilco", config_file=path).algorithm == "pilco"


@pytest.mark.parametrize("content, match", [
    ('algorithm = "pilco"\nepisode_step = 60\n', r"unknown configuration key 'episode_step'"),
    ('algorithm = "pilco"\n[dynamics]\nsnr_limt = 3.0\n',
     r"unknown configuration key 'dynamics.snr_limt'; valid keys of dynamics: .*snr_limit"),
    ('algorithm = "pilco"\nepisode_steps = "60"\n', "episode_steps must be an integer"),
    ('algorithm = "pilco"\ndynamics = 3\n', "'dynamics' is a table"),
    ('algorithm = "pilco"\n[policy]\nnum_basis = -4\n', "num_basis"),
    ('noise_factor = 1.0\n', "no algorithm"),
    ('algorithm = "pilco"\nnoise_factor = \n', "run.toml"),
])
def test_a_bad_configuration_file_is_refused_and_writes_nothing(tmp_path, capsys, content,
                                                                 match):
    path = tmp_path / "run.toml"
    path.write_text(content)
    with pytest.raises(ValueError, match=match):
        build_run_config(config_file=path)
    out = tmp_path / "out"
    assert main(["run", "--config", str(path), "--out", str(out), "--no-progress"]) == 2
    assert "error" in capsys.readouterr().err
    assert not out.exists()


def test_unknown_preset_and_missing_file_are_clear_errors(tmp_path, capsys):
    with pytest.raises(ValueError, match="unknown preset 'fast'; presets: paper"):
        build_run_config("pilco", preset="fast")
    with pytest.raises(SystemExit):
        main(["run", "--algorithm", "pilco", "--preset", "fast", "--out", str(tmp_path / "a")])
    assert main(["run", "--algorithm", "pilco", "--config", str(tmp_path / "none.toml"),
                 "--out", str(tmp_path / "a")]) == 2
    assert "no configuration file" in capsys.readouterr().err
    (tmp_path / "c.yaml").write_text("a: 1\n")
    with pytest.raises(ValueError, match=r"\.toml or \.json"):
        build_run_config("pilco", config_file=tmp_path / "c.yaml")
    assert not (tmp_path / "a").exists()


def test_a_config_json_record_loads_back_to_the_same_configuration(tmp_path):
    """The record a run folder writes (the run's fields and its bookkeeping keys) loads back
    with ``--config`` to an identical configuration, for every preset."""
    for preset in PRESETS:
        config = build_run_config("filtered-pilco", preset=preset,
                                  overrides={"seed": 5, "policy_cost_width": [0.25, 0.1]})
        record = {**config.to_record(), "format": RUN_FORMAT, "kind": "fpilco.run",
                  "created": "now", "problem": {}, "versions": {}}
        path = Path(tmp_path, f"{preset}.json")
        path.write_text(json.dumps(record))
        assert build_run_config(config_file=path) == config


@pytest.mark.parametrize("preset", ["paper", "learning", "tuned", "smoke"])
def test_experiment_and_run_presets_give_one_learner_configuration(preset):
    """``fpilco experiment --preset P`` runs each learning job with the configuration of
    ``fpilco run --preset P`` (same noise, seed and episodes)."""
    from harness.runs.experiment_config import build_experiment_config

    job = build_experiment_config(preset).run_config("filtered-pilco", 3.0, 15, seed=4)
    run = build_run_config("filtered-pilco", preset=preset, overrides={"seed": 4}, episodes=15)
    assert job == run


def test_the_values_format_one_records_lack_are_todays_dataclass_defaults():
    """A run record lacking every optional key means the paper's formulation; written out in
    ``FORMAT_1_VALUES``, which must equal today's defaults once format 2's step has dropped
    the options it removed (a default that changes needs a new run format and a migration
    step, so that old records keep their meaning)."""
    from harness.runs.config import (
        FORMAT_1_VALUES,
        FORMAT_2_REMOVED,
        migrate_run_record,
        without_removed_options,
    )

    default = RunConfig("pilco").to_record()
    in_format_2 = without_removed_options(FORMAT_1_VALUES)
    for key in FORMAT_1_VALUES:
        assert default[key] == in_format_2[key], key
    for (table, key), value in FORMAT_2_REMOVED.items():
        assert FORMAT_1_VALUES[table][key] == value and key not in default[table]
    bare = {"algorithm": "pilco", "noise_factor": 3.0, "seed": 0}
    assert RunConfig.from_record(bare, episodes=10) == RunConfig("pilco")
    partial = {**bare, "dynamics": {"obs_noise": "estimated"}}
    assert RunConfig.from_record(partial, episodes=10).dynamics.obs_noise == "estimated"
    assert migrate_run_record(partial)["dynamics"]["snr_limit"] == 2000.0
    with pytest.raises(ValueError, match="format 7"):
        RunConfig.from_record({**bare, "format": 7}, episodes=10)


def _format_one_record(config: RunConfig, prior_mean: str = "euler",
                       start_from: str = "best-previous") -> dict:
    """``config`` as a run folder of format 1 wrote it: with ``dynamics.prior_mean`` and
    ``search.start_from``, which format 2 removed."""
    record = {**config.to_record(), "format": 1, "kind": "fpilco.run", "created": "then",
              "problem": {}, "versions": {}}
    record["dynamics"] = {**record["dynamics"], "prior_mean": prior_mean}
    record["search"] = {**record["search"], "start_from": start_from}
    return record


def test_a_format_one_record_of_the_removed_options_loads_to_the_same_configuration(tmp_path):
    """Run format 2 removed ``dynamics.prior_mean`` and ``search.start_from`` (no preset,
    experiment or ablation set them off ``"euler"`` and ``"best-previous"``): a format-1
    record holding those values is the same run, read as a record, as a configuration file
    (``--config``) and as the folder a resumed run compares itself with."""
    from harness.runs.config import run_record_with_defaults

    for preset in PRESETS:
        config = build_run_config("filtered-pilco", preset=preset, overrides={"seed": 5})
        old = _format_one_record(config)
        assert RunConfig.from_record(old, episodes=config.episodes) == config
        path = tmp_path / f"{preset}.json"
        path.write_text(json.dumps(old))
        assert build_run_config(config_file=path) == config
        fresh = {**config.to_record(), "format": RUN_FORMAT}
        resumed = run_record_with_defaults(old, config.episodes)
        assert {key: resumed[key] for key in fresh} == fresh
    toml = tmp_path / "old.toml"
    toml.write_text('[dynamics]\nprior_mean = "euler"\n[search]\nstart_from = "best-previous"\n')
    assert build_run_config("pilco", preset="paper", config_file=toml) == RunConfig("pilco")


@pytest.mark.parametrize("table, key, value", [("dynamics", "prior_mean", "identity"),
                                               ("search", "start_from", "previous")])
def test_a_record_of_a_removed_option_off_its_one_value_is_a_clear_error(tmp_path, table, key,
                                                                         value):
    """A record or file that set a removed option to its other value describes a run this
    version cannot do: refused with a ``ValueError`` that names the option, never read as
    another run."""
    from harness.runs.config import run_record_with_defaults

    old = _format_one_record(RunConfig("pilco"))
    old[table] = {**old[table], key: value}
    match = rf"{table}\.{key} = '{value}' is no longer an option"
    with pytest.raises(ValueError, match=match):
        RunConfig.from_record(old, episodes=10)
    with pytest.raises(ValueError, match=match):
        run_record_with_defaults(old, 10)
    path = tmp_path / "old.json"
    path.write_text(json.dumps(old))
    with pytest.raises(ValueError, match=match):
        build_run_config(config_file=path)
    with pytest.raises(ValueError, match="unknown configuration key"):  # not a format-2 key
        build_run_config("pilco", overrides={table: {key: value}})
