"""The ``fpilco`` command line. Each sub-command is a thin wrapper over a harness function."""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
from collections.abc import Sequence
from pathlib import Path


def _non_negative_float(text: str) -> float:
    value = float(text)
    if not value >= 0.0 or value == float("inf"):
        raise argparse.ArgumentTypeError(f"must be a finite number >= 0, got {text}")
    return value


def _seed_list(text: str) -> tuple[int, ...]:
    seeds: list[int] = []
    for part in text.split(","):
        first, _, last = part.strip().partition("-")
        try:
            seeds.extend(range(int(first), int(last or first) + 1))
        except ValueError:
            raise argparse.ArgumentTypeError(f"seeds look like 0-9 or 0,3,5; got {text}") from None
    if not seeds or min(seeds) < 0:
        raise argparse.ArgumentTypeError(f"seeds must be integers >= 0, got {text}")
    return tuple(seeds)


def _non_negative_int(text: str) -> int:
    value = int(text)
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be >= 0, got {text}")
    return value


def _positive_int(text: str) -> int:
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {text}")
    return value


def _positive_float(text: str) -> float:
    value = float(text)
    if not math.isfinite(value) or value <= 0:
        raise argparse.ArgumentTypeError(f"must be a positive number, got {text}")
    return value


# Options of `fpilco run` that set a configuration field: (group, flag, record path, argparse
# keywords). Their defaults are None: only options given on the command line override the
# preset and the configuration file.
_RUN_OPTIONS: tuple[tuple[str, str, str, dict], ...] = (
    ("task", "--noise", "noise_factor",
     {"type": _non_negative_float, "help": "camera noise factor k (paper: 3)"}),
    ("task", "--episode-steps", "episode_steps",
     {"type": _positive_int, "help": "control steps per episode (paper: 60)"}),
    ("task", "--camera", "camera",
     {"metavar": "SPEC", "help": "observation model: gaussian (the paper's), "
                                 "finite-difference, outliers:P:S, dropout:P (harness/"
                                 "simulation/cameras.py)"}),
    ("run", "--seed", "seed", {"type": _non_negative_int, "help": "the run's seed (0)"}),
    ("run", "--evaluations", "evaluation_executions",
     {"type": _non_negative_int, "help": "executions evaluating each episode's controller "
                                         "(100)"}),
    ("run", "--plugin", "plugins",
     {"action": "append", "metavar": "MODULE_OR_FILE",
      "help": "import a module or .py file that registers methods (repeatable)"}),
    ("dynamics", "--dynamics-method", "dynamics.method",
     {"choices": ("direct", "fitc"),
      "help": "learn the dynamics by the Direct method (default) or FITC on z"}),
    ("dynamics", "--dynamics-inducing", "dynamics.num_inducing",
     {"type": _positive_int, "help": "pseudo-inputs of the dynamics GP (50)"}),
    ("dynamics", "--dynamics-iterations", "dynamics.iterations",
     {"type": _non_negative_int, "help": "L-BFGS iterations of a fresh Direct fit (150)"}),
    ("dynamics", "--dynamics-warm-iterations", "dynamics.warm_iterations",
     {"type": _non_negative_int,
      "help": "L-BFGS iterations of the later, warm-started Direct fits (75)"}),
    ("dynamics", "--dynamics-angle-inputs", "dynamics.angle_inputs",
     {"choices": ("raw", "trig", "periodic"),
      "help": "the dynamics GP's kernel sees the pole angle itself (raw, the paper) or its "
              "sine and cosine (trig, as the authors' code); periodic: trig, and no "
              "linear-mean term in the raw angle"}),
    ("dynamics", "--dynamics-angle-lengthscale", "dynamics.angle_lengthscale",
     {"choices": ("separate", "shared"),
      "help": "with trig or periodic angle inputs: separate length-scales for the angle's "
              "sine and cosine (default) or one shared (the periodic kernel, as the "
              "authors' gpa)"}),
    ("dynamics", "--dynamics-restarts", "dynamics.restarts",
     {"type": _non_negative_int,
      "help": "extra fresh Direct fits per episode; the lowest loss is kept (0)"}),
    ("dynamics", "--dynamics-process-noise", "dynamics.process_noise",
     {"metavar": "learnt|calibrated|floor:F",
      "help": "the process noise of the Direct fit (learnt), with noise added to the "
              "velocities until the model's open-loop predictions of the episodes are "
              "calibrated (calibrated), or each velocity's at least F times its camera "
              "noise (floor:F)"}),
    ("dynamics", "--dynamics-keep", "dynamics.keep",
     {"choices": ("best", "all"),
      "help": "with --dynamics-restarts: keep the lowest-loss fit (best) or every fit, the "
              "policy search minimising the mean predicted cost over them (all)"}),
    ("dynamics", "--dynamics-obs-noise", "dynamics.obs_noise",
     {"choices": ("learnt", "estimated", "known"),
      "help": "the camera noise: learnt with the dynamics (the paper), estimated from the "
              "observations' kinematics and held, or the task's given and held (known)"}),
    ("dynamics", "--dynamics-snr-limit", "dynamics.snr_limit",
     {"type": _positive_float,
      "help": "the Direct fit's soft cap on signal-to-noise ratios (2000, as the authors' "
              "code); lower keeps the model's kernel better conditioned"}),
    ("dynamics", "--dynamics-warm-start", "dynamics.warm_start",
     {"choices": ("continue", "refresh", "none"),
      "help": "after the fresh fits, start each Direct fit from the previous one at its "
              "pseudo-inputs (continue), at new ones covering all data (refresh), or never "
              "(none)"}),
    ("dynamics", "--dynamics-fresh-fits", "dynamics.fresh_fits",
     {"type": _non_negative_int,
      "help": "learning episodes whose Direct fit starts afresh before the warm starts (7, "
              "the authors')"}),
    ("dynamics", "--dynamics-workers", "dynamics.workers",
     {"type": _positive_int, "help": "processes for the Direct fit, one core each (1)"}),
    ("policy", "--policy-basis", "policy.num_basis",
     {"type": _positive_int, "help": "policy RBF centres (100)"}),
    ("policy", "--policy-iterations", "search.max_iterations",
     {"type": _non_negative_int, "help": "L-BFGS iterations of each policy optimisation (300)"}),
    ("policy", "--policy-restarts", "search.restarts",
     {"type": _non_negative_int, "help": "extra random starts of each policy optimisation (0)"}),
    ("policy", "--policy-restart-above", "search.restart_above",
     {"type": float, "metavar": "COST",
      "help": "run the --policy-restarts one by one only while the best predicted cost per "
              "step is above COST (default: every restart runs)"}),
    ("policy", "--policy-exploration", "search.exploration",
     {"type": float, "help": "weight b of the predicted cost's standard deviation in the "
                             "policy objective sum_t E[c_t] + b sd[c_t] (0; < 0 explores)"}),
    ("policy", "--policy-horizon", "policy_horizon",
     {"type": _positive_int,
      "help": "control steps the policy search predicts, at least --episode-steps "
              "(default: --episode-steps)"}),
    ("learner cost", "--policy-cost-width", "policy_cost_width",
     {"type": _positive_float, "nargs": "+", "metavar": "S",
      "help": "sigma_c (m) of the cost the policy search minimises (paper: the task's 0.25); "
              "several widths: their scale mixture; executions are always scored with the "
              "task's cost"}),
    ("learner cost", "--policy-cost-pole-length", "policy_cost_pole_length",
     {"type": _positive_float,
      "help": "pole length l (m) in the cost the policy search minimises (paper: 0.2)"}),
)


# Earlier spellings of options, still accepted (not shown in --help).
_RENAMED_OPTIONS = {
    "--dynamics": "--dynamics-method", "--inducing": "--dynamics-inducing",
    "--warm-dynamics-iterations": "--dynamics-warm-iterations",
    "--angle-inputs": "--dynamics-angle-inputs", "--workers": "--dynamics-workers",
    "--rbf": "--policy-basis", "--restarts": "--policy-restarts",
    "--exploration": "--policy-exploration", "--steps": "--episode-steps",
}


def _dest(flag: str) -> str:
    return flag.lstrip("-").replace("-", "_")


def _add_run_arguments(run: argparse.ArgumentParser) -> None:
    from harness.runs.presets import DEFAULT_PRESET, PRESETS

    what = run.add_argument_group("what to run")
    what.add_argument("--algorithm", default=None,
                      help="pilco, dallaire, deisenroth-peters, filtered-pilco (or a plugin's); "
                           "may come from --config")
    what.add_argument("--preset", choices=tuple(PRESETS), default=DEFAULT_PRESET,
                      help=f"the learner configuration to start from ({DEFAULT_PRESET}); "
                           "harness/runs/presets.py says what each holds")
    what.add_argument("--config", type=Path, default=None, metavar="FILE",
                      help="a .toml or .json configuration (a run folder's config.json loads "
                           "back to its run's configuration)")
    what.add_argument("--episodes", type=_positive_int, default=10,
                      help="learning episodes after the random one")
    groups = {}
    for group, flag, _, keywords in _RUN_OPTIONS:
        if group not in groups:
            groups[group] = run.add_argument_group(f"{group} options")
        groups[group].add_argument(flag, default=None, **keywords)
    keywords_of = {flag: keywords for _, flag, _, keywords in _RUN_OPTIONS}
    for old, new in _RENAMED_OPTIONS.items():
        keywords = {k: v for k, v in keywords_of[new].items() if k != "help"}
        run.add_argument(old, dest=_dest(new), default=None, help=argparse.SUPPRESS, **keywords)
    output = run.add_argument_group("output options")
    output.add_argument("--out", type=Path, required=True, help="the run folder")
    output.add_argument("--resume", action="store_true",
                        help="continue the run in --out after its last finished episode")
    output.add_argument("--no-figures", action="store_true", help="skip the per-episode figure")
    output.add_argument("--no-progress", action="store_true", help="hide the progress bar")


def run_overrides(args: argparse.Namespace) -> dict:
    """The partial run record of the options given on the command line."""
    overrides: dict = {}
    for _, flag, path, _ in _RUN_OPTIONS:
        value = getattr(args, _dest(flag))
        if value is None:
            continue
        *tables, key = path.split(".")
        target = overrides
        for table in tables:
            target = target.setdefault(table, {})
        target[key] = value
    return overrides



def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="fpilco",
        description="Filtered PILCO benchmark harness: the noisy MuJoCo cartpole, four learning "
        "methods on one JAX GP/belief core, the paper's experiments and their report, MCAP "
        "episode logs and replay.",
    )
    commands = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    _add_simulate_arguments(commands.add_parser(
        "simulate", help="run a random (uniform, held) policy and write MCAP episode logs"))
    _add_run_arguments(commands.add_parser(
        "run", help="one method learning the noisy cartpole: MCAP logs, checkpoints, evaluations",
        description="One method learning the noisy cartpole. The configuration is the preset, "
                    "then --config FILE, then the options given here (harness.runs.presets)."))
    _add_experiment_arguments(commands.add_parser(
        "experiment", help="one of the paper's experiments, its jobs in parallel (resumable)"))
    _add_viewing_arguments(commands)
    return parser


def _add_simulate_arguments(simulate: argparse.ArgumentParser) -> None:
    simulate.add_argument("--episodes", type=_positive_int, default=10)
    simulate.add_argument("--noise", type=_non_negative_float, default=3.0,
                          help="camera noise factor k (paper: 3)")
    simulate.add_argument("--seed", type=int, default=0)
    simulate.add_argument("--out", type=Path, required=True, help="output folder")
    simulate.add_argument("--episode-steps", "--steps", dest="episode_steps",
                          type=_positive_int, default=60,
                          help="control steps per episode (paper: 60; --steps: its earlier "
                               "spelling)")
    simulate.add_argument("--camera", default="gaussian", metavar="SPEC",
                          help="observation model: gaussian (the paper's), finite-difference, "
                               "outliers:P:S, dropout:P (harness/simulation/cameras.py)")
    simulate.add_argument("--no-progress", action="store_true", help="hide the progress bar")


def _add_experiment_arguments(experiment: argparse.ArgumentParser) -> None:
    from harness.runs.experiments import EXPERIMENTS
    from harness.runs.presets import DEFAULT_PRESET, PRESETS

    experiment.add_argument("name", choices=EXPERIMENTS)
    experiment.add_argument("--out", type=Path, required=True, help="the experiment folder")
    experiment.add_argument("--preset", choices=tuple(PRESETS), default=None,
                            help=f"the learner of every run, as fpilco run --preset, at the "
                                 f"paper's sizes (smoke: a test of about a minute); default: "
                                 f"{DEFAULT_PRESET} (learning-benchmark: paper, its rows add "
                                 f"their options to it)")
    experiment.add_argument("--config", type=Path, default=None, metavar="FILE",
                            help="a .toml or .json learner configuration as for fpilco run, "
                                 "with an [experiment] table of sizes; an experiment folder's "
                                 "experiment.json loads back (harness/runs/experiment_config.py)")
    experiment.add_argument("--seeds", type=_seed_list, default=None,
                            help="seeds, e.g. 0-9 or 0,3,5 (default: full-rl 0-9, others 0)")
    experiment.add_argument("--workers", type=_positive_int, default=None,
                            help="parallel jobs, one core each (default: the usable cores)")
    experiment.add_argument("--executor", choices=("local", "ray"), default="local")
    experiment.add_argument("--address", default=None,
                            help="with --executor ray: the cluster to join (default: a new "
                                 "local instance)")
    experiment.add_argument("--plugin", action="append", default=[], metavar="MODULE_OR_FILE",
                            help="import a module or .py file that registers methods")
    experiment.add_argument("--no-progress", action="store_true", help="hide the progress bars")


def _add_viewing_arguments(commands) -> None:
    """``report``, ``bench``, ``replay`` and ``render``."""
    report = commands.add_parser("report", help="Markdown and HTML report of experiment folders")
    report.add_argument("folders", type=Path, nargs="+",
                        help="experiment folders (fpilco experiment --out ...)")
    report.add_argument("--out", type=Path, default=None,
                        help="the report folder (default: <first folder>/report)")
    report.add_argument("--partial", action="store_true",
                        help="an interim report of an unfinished full-rl folder: its seeds "
                             "whose jobs are all finished")

    prune = commands.add_parser(
        "prune", help="shrink finished learning runs of experiments to what the report reads",
        description="For every finished learning run of the experiment folders: keep its "
                    "configuration, summaries, job record and an evaluation digest (what the "
                    "report reads); remove its MCAP logs, checkpoints, evaluations and figures, "
                    "which a rerun of the job recreates bit for bit (harness/runs/prune.py).")
    prune.add_argument("folders", type=Path, nargs="+", help="experiment folders")

    bench = commands.add_parser("bench", help="performance figures as JSON")
    bench.add_argument("targets", nargs="*", metavar="TARGET",
                       help="env, core and/or belief (default: everything)")
    bench.add_argument("--out", type=Path, help="also write the JSON to this file")

    replay = commands.add_parser("replay", help="convert MCAP episode logs into a rerun recording")
    replay.add_argument("logs", type=Path, nargs="+", help="MCAP files or folders of them")
    replay.add_argument("--out", type=Path, help="the .rrd file to write")
    replay.add_argument("--serve", action="store_true",
                        help="serve the web viewer on 127.0.0.1 instead of only writing a file")

    render = commands.add_parser("render", help="render a logged episode to .mp4 or .gif")
    render.add_argument("log", type=Path, help="an MCAP episode log")
    render.add_argument("--out", type=Path, required=True, help="FILE.mp4 or FILE.gif")
    render.add_argument("--episode", type=int, default=None,
                        help="which episode of a multi-episode log (default: the first)")
    render.add_argument("--width", type=_positive_int, default=480)
    render.add_argument("--height", type=_positive_int, default=360)


def _run_simulate(args: argparse.Namespace) -> None:
    from harness.runs.simulate import SimulationConfig, simulate_random

    config = SimulationConfig(episodes=args.episodes, noise_factor=args.noise, seed=args.seed,
                              steps=args.episode_steps, camera=args.camera)
    paths = simulate_random(config, args.out, progress=not args.no_progress)
    print(f"wrote {len(paths)} episode log(s) to {args.out}")


def _run_run(args: argparse.Namespace) -> None:
    from harness.runs.learn import run_learning
    from harness.runs.presets import build_run_config

    config = build_run_config(args.algorithm, preset=args.preset, config_file=args.config,
                              overrides=run_overrides(args), episodes=args.episodes,
                              figures=not args.no_figures)
    summaries = run_learning(config, args.out, resume=args.resume,
                             progress=not args.no_progress)
    print(f"wrote {len(summaries)} episode(s) to {args.out}")


def _run_experiment(args: argparse.Namespace) -> None:
    from harness.runs.runner import run_experiment

    records = run_experiment(args.name, args.out, preset=args.preset, seeds=args.seeds,
                             config_file=args.config,
                             workers=args.workers, executor=args.executor, address=args.address,
                             plugins=tuple(args.plugin), progress=not args.no_progress)
    print(f"{args.name}: {len(records)} job(s) done in {args.out}; report: "
          f"fpilco report {args.out}")


def _run_report(args: argparse.Namespace) -> None:
    from harness.report.build import build_report

    out = build_report(args.folders, args.out, args.partial)
    print(f"wrote {out / 'report.md'} and {out / 'report.html'}")


def _run_prune(args: argparse.Namespace) -> None:
    from harness.runs.prune import prune_experiment

    for folder in args.folders:
        pruned = prune_experiment(folder)
        print(f"{folder}: pruned {len(pruned)} finished learning run(s)"
              + (f": {', '.join(pruned)}" if pruned else ""))


def _run_bench(args: argparse.Namespace) -> None:
    from harness.bench.run import run_benchmarks

    figures = run_benchmarks(args.targets or None)
    text = json.dumps(figures, indent=2)
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(text + "\n")
    print(text)


def _run_replay(args: argparse.Namespace) -> None:
    from harness.viewing.replay import replay

    out = replay(args.logs, out=args.out, serve=args.serve)
    if out is not None:
        print(f"wrote {out}")


def _run_render(args: argparse.Namespace) -> None:
    from harness.viewing.render import render_log

    out = render_log(args.log, args.out, episode=args.episode,
                     width=args.width, height=args.height)
    print(f"wrote {out}")


_COMMANDS = {
    "simulate": _run_simulate,
    "run": _run_run,
    "experiment": _run_experiment,
    "report": _run_report,
    "prune": _run_prune,
    "bench": _run_bench,
    "replay": _run_replay,
    "render": _run_render,
}


INTERRUPTED = 130  # exit code after Ctrl-C (128 + SIGINT)


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    from algorithms import runtime

    # Before numpy or JAX start: one core, one BLAS thread, the compilation cache (see
    # algorithms.runtime for why). An experiment's controller mostly waits for its workers,
    # which claim the cores: it claims none, so that it never holds one a worker needs.
    runtime.configure(cpu=None if args.command == "experiment" else "auto")
    try:
        _COMMANDS[args.command](args)
    except (ValueError, FileNotFoundError) as error:
        print(f"fpilco {args.command}: error: {error}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"fpilco {args.command}: interrupted; finished work is kept", file=sys.stderr)
        return INTERRUPTED
    return 0


def console_main() -> None:
    """The ``fpilco`` command: :func:`main`, leaving at once after an interrupt.

    After Ctrl-C the command ends without the interpreter's teardown (``os._exit``), once the
    streams are flushed: finished work is already written by then (results are written
    atomically and the interrupted step's context managers have run). With jax 0.10.2 an
    interrupt during an XLA compilation otherwise crashed the teardown (SIGSEGV) after the
    message.
    """
    code = main()
    if code == INTERRUPTED:
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(code)
    sys.exit(code)


if __name__ == "__main__":
    console_main()
