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


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="fpilco",
        description="Filtered PILCO benchmark harness: the noisy MuJoCo cartpole, four learning "
        "methods on one JAX GP/belief core, the paper's experiments and their report, MCAP "
        "episode logs and replay.",
    )
    commands = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    simulate = commands.add_parser(
        "simulate", help="run a random (uniform, held) policy and write MCAP episode logs"
    )
    simulate.add_argument("--episodes", type=_positive_int, default=10)
    simulate.add_argument("--noise", type=_non_negative_float, default=3.0,
                          help="camera noise factor k (paper: 3)")
    simulate.add_argument("--seed", type=int, default=0)
    simulate.add_argument("--out", type=Path, required=True, help="output folder")
    simulate.add_argument("--steps", type=_positive_int, default=60,
                          help="control steps per episode (paper: 60)")
    simulate.add_argument("--no-progress", action="store_true", help="hide the progress bar")

    run = commands.add_parser(
        "run", help="one method learning the noisy cartpole: MCAP logs, checkpoints, evaluations")
    run.add_argument("--algorithm", required=True,
                     help="pilco, dallaire, deisenroth-peters, filtered-pilco (or a plugin's)")
    run.add_argument("--noise", type=_non_negative_float, default=3.0,
                     help="camera noise factor k (paper: 3)")
    run.add_argument("--episodes", type=_positive_int, default=10,
                     help="learning episodes after the random one")
    run.add_argument("--seed", type=_non_negative_int, default=0)
    run.add_argument("--out", type=Path, required=True, help="the run folder")
    run.add_argument("--resume", action="store_true",
                     help="continue the run in --out after its last finished episode")
    run.add_argument("--rbf", type=_positive_int, default=100, help="policy RBF centres (100)")
    run.add_argument("--inducing", type=_positive_int, default=50,
                     help="pseudo-inputs of the dynamics GP (50)")
    run.add_argument("--policy-iterations", type=_non_negative_int, default=300,
                     help="L-BFGS iterations of each policy optimisation (300)")
    run.add_argument("--dynamics-iterations", type=_non_negative_int, default=150,
                     help="L-BFGS iterations of the first Direct fit (150)")
    run.add_argument("--warm-dynamics-iterations", type=_non_negative_int, default=75,
                     help="L-BFGS iterations of the later, warm-started Direct fits (75)")
    run.add_argument("--dynamics", choices=("direct", "fitc"), default="direct",
                     help="learn the dynamics by the Direct method (default) or FITC on z")
    run.add_argument("--angle-inputs", choices=("raw", "trig", "periodic"), default="raw",
                     help="the dynamics GP's kernel sees the pole angle itself (raw, default) "
                          "or its sine and cosine (trig, as the authors' code); periodic: "
                          "trig, and no linear-mean term in the raw angle")
    run.add_argument("--dynamics-restarts", type=_non_negative_int, default=0,
                     help="extra fresh Direct fits per episode; the lowest loss is kept (0)")
    run.add_argument("--dynamics-obs-noise", choices=("learnt", "known"), default="learnt",
                     help="the Direct method learns the camera noise (learnt, default, the "
                          "paper) or is given the task's and holds it (known)")
    run.add_argument("--dynamics-snr-limit", type=_positive_float, default=2000.0,
                     help="the Direct fit's soft cap on signal-to-noise ratios (2000, as the "
                          "authors' code); lower keeps the model's kernel better conditioned")
    run.add_argument("--evaluations", type=_non_negative_int, default=100,
                     help="executions evaluating each episode's controller (100)")
    run.add_argument("--exploration", type=float, default=0.0,
                     help="weight b of the predicted cost's standard deviation in the policy "
                          "objective sum_t E[c_t] + b sd[c_t] (0: the paper's; < 0 explores)")
    run.add_argument("--policy-cost-width", type=_positive_float, nargs="+", default=None,
                     metavar="S",
                     help="sigma_c (m) of the cost the policy search minimises (default: the "
                          "task's 0.25); several widths: their scale mixture; executions are "
                          "always scored with the task's cost")
    run.add_argument("--policy-cost-pole-length", type=_positive_float, default=None,
                     help="pole length l (m) in the cost the policy search minimises (default: "
                          "the task's 0.2)")
    run.add_argument("--policy-horizon", type=_positive_int, default=None,
                     help="control steps the policy search predicts, at least --steps "
                          "(default: --steps)")
    run.add_argument("--restarts", type=_non_negative_int, default=0,
                     help="extra random starts of each policy optimisation (0)")
    run.add_argument("--steps", type=_positive_int, default=60,
                     help="control steps per episode (paper: 60)")
    run.add_argument("--workers", type=_positive_int, default=1,
                     help="processes for the Direct fit, one core each (1)")
    run.add_argument("--plugin", action="append", default=[], metavar="MODULE_OR_FILE",
                     help="import a module or .py file that registers methods (repeatable)")
    run.add_argument("--no-figures", action="store_true", help="skip the per-episode figure")
    run.add_argument("--no-progress", action="store_true", help="hide the progress bar")

    experiment = commands.add_parser(
        "experiment", help="one of the paper's experiments, its jobs in parallel (resumable)")
    experiment.add_argument("name", choices=("common-dataset", "full-rl", "noise-sweep",
                                             "timing"))
    experiment.add_argument("--out", type=Path, required=True, help="the experiment folder")
    experiment.add_argument("--preset", choices=("paper", "tuned", "smoke"), default="paper",
                            help="paper scale (default); tuned: paper scale with the learner "
                                 "options under which filtered-pilco learns at k = 3 "
                                 "(docs/methods.md); smoke: a test of about a minute")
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

    report = commands.add_parser("report", help="Markdown and HTML report of experiment folders")
    report.add_argument("folders", type=Path, nargs="+",
                        help="experiment folders (fpilco experiment --out ...)")
    report.add_argument("--out", type=Path, default=None,
                        help="the report folder (default: <first folder>/report)")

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
    return parser


def _run_simulate(args: argparse.Namespace) -> None:
    from harness.runs.simulate import simulate_random

    paths = simulate_random(
        episodes=args.episodes,
        noise_factor=args.noise,
        seed=args.seed,
        out_dir=args.out,
        steps=args.steps,
        progress=not args.no_progress,
    )
    print(f"wrote {len(paths)} episode log(s) to {args.out}")


def _run_run(args: argparse.Namespace) -> None:
    from algorithms.dynamics import DynamicsConfig
    from algorithms.policy import PolicyConfig
    from algorithms.policy_search import PolicySearchConfig
    from harness.runs.learn import RunConfig, run_learning

    config = RunConfig(
        algorithm=args.algorithm, noise_factor=args.noise, episodes=args.episodes,
        seed=args.seed, evaluation_executions=args.evaluations, episode_steps=args.steps,
        policy=PolicyConfig(num_basis=args.rbf),
        search=PolicySearchConfig(max_iterations=args.policy_iterations, restarts=args.restarts,
                                  exploration=args.exploration),
        dynamics=DynamicsConfig(method=args.dynamics, num_inducing=args.inducing,
                                iterations=args.dynamics_iterations,
                                warm_iterations=args.warm_dynamics_iterations,
                                workers=args.workers, angle_inputs=args.angle_inputs,
                                restarts=args.dynamics_restarts,
                                snr_limit=args.dynamics_snr_limit,
                                obs_noise=args.dynamics_obs_noise),
        plugins=tuple(args.plugin), figures=not args.no_figures,
        policy_cost_width=(None if args.policy_cost_width is None
                           else tuple(args.policy_cost_width)),
        policy_cost_pole_length=args.policy_cost_pole_length,
        policy_horizon=args.policy_horizon,
    )
    summaries = run_learning(config, args.out, resume=args.resume,
                             progress=not args.no_progress)
    print(f"wrote {len(summaries)} episode(s) to {args.out}")


def _run_experiment(args: argparse.Namespace) -> None:
    from harness.runs.runner import run_experiment

    records = run_experiment(args.name, args.out, preset=args.preset, seeds=args.seeds,
                             workers=args.workers, executor=args.executor, address=args.address,
                             plugins=tuple(args.plugin), progress=not args.no_progress)
    print(f"{args.name}: {len(records)} job(s) done in {args.out}; report: "
          f"fpilco report {args.out}")


def _run_report(args: argparse.Namespace) -> None:
    from harness.report.build import build_report

    out = build_report(args.folders, args.out)
    print(f"wrote {out / 'report.md'} and {out / 'report.html'}")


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
    "bench": _run_bench,
    "replay": _run_replay,
    "render": _run_render,
}


INTERRUPTED = 130  # exit code after Ctrl-C (128 + SIGINT)


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    from algorithms import runtime

    # Before numpy or JAX start: one core, one BLAS thread, the compilation cache (see
    # algorithms.runtime for why).
    runtime.configure()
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
