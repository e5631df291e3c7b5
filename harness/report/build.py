"""``fpilco report``: a Markdown and a self-contained HTML report of experiment folders, with the
figures as PNG files and the raw arrays behind every statistic, to compare with the paper."""

from __future__ import annotations

import json
import platform
from collections.abc import Callable, Sequence
from contextlib import suppress
from datetime import UTC, datetime
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from typing import Any

import numpy as np

from harness.records.files import write_bytes_atomically, write_npz_atomically
from harness.report import cameras, common_dataset, sections
from harness.report.document import Code, Document, Heading, Paragraph, Table, to_html, to_markdown
from harness.report.figures import method_label
from harness.report.load import Experiment, load_experiment
from harness.report.paper import PAPER_HOURS, TOLERANCES, Measured, comparison_rows
from harness.runs.experiments import EXPERIMENTS, PAPER_METHODS

TITLE = "Filtered PILCO reproduction report"
SECTIONS: dict[str, tuple[Callable[[Experiment], Any], Callable[..., dict[str, np.ndarray]]]] = {
    "common-dataset": (common_dataset.collect_common_dataset,
                       common_dataset.render_common_dataset),
    "full-rl": (sections.collect_full_rl, sections.render_full_rl),
    "noise-sweep": (sections.collect_noise_sweep, sections.render_noise_sweep),
    "timing": (sections.collect_timing, sections.render_timing),
    "learning-benchmark": (sections.collect_learning_benchmark,
                           sections.render_learning_benchmark),
    "cameras": (cameras.collect_cameras, cameras.render_cameras),
}


def build_report(folders: Sequence[Path | str], out: Path | str | None = None,
                 partial: bool = False) -> Path:
    """Write the report of the experiment ``folders`` into ``out`` (default
    ``<first folder>/report``); returns ``out``. The report folder::

        report.md                 the report (figures referenced by relative paths)
        report.html               the same content, images embedded, no external resources
        figures/<name>.png        every figure
        data/<experiment>.npz     the raw arrays each statistic is computed from

    With ``partial``, an unfinished full-RL folder gives an interim report of its seeds whose
    jobs are all finished (``load_experiment``), and the report says so.

    Raises:
        ValueError: no folder; a folder that is not a finished fpilco experiment, or lacks a
            file the report needs (the message names it); two folders of one experiment.
    """
    folders = [Path(folder) for folder in folders]
    if not folders:
        raise ValueError("give at least one experiment folder")
    experiments: dict[str, Experiment] = {}
    for folder in folders:
        experiment = load_experiment(folder, partial)
        if experiment.name in experiments:
            raise ValueError(f"{experiments[experiment.name].folder} and {folder} both hold a "
                             f"{experiment.name} experiment; give one folder per experiment")
        experiments[experiment.name] = experiment
    ordered = {name: experiments[name] for name in EXPERIMENTS if name in experiments}
    collected = {name: SECTIONS[name][0](experiment) for name, experiment in ordered.items()}
    out = Path(out) if out is not None else folders[0] / "report"
    if out.exists() and not out.is_dir():
        raise ValueError(f"{out} exists and is not a folder")
    (out / "figures").mkdir(parents=True, exist_ok=True)
    (out / "data").mkdir(parents=True, exist_ok=True)

    document = Document(TITLE)
    measured = Measured(presets={name: e.preset for name, e in ordered.items()})
    _header(document, list(ordered.values()))
    comparison_at = len(document.blocks)
    for name, data in collected.items():
        if name == "timing":
            document.add(Heading(1, "Timing (paper section 6.4)"))
        render = SECTIONS[name][1]
        arrays = render(data, out, document, measured)
        write_npz_atomically(out / "data" / f"{name}.npz", **arrays)
    _wall_times(document, ordered, collected, "timing" in collected)

    rows = comparison_rows(measured)
    document.blocks[comparison_at:comparison_at] = [
        Heading(1, "Paper vs measured"),
        Table(["quantity", "paper", "measured", "agrees", "note"],
              [[r.quantity, r.paper, r.measured, r.agrees, r.note] for r in rows]),
        Paragraph("Tolerances: " + TOLERANCES)]
    write_bytes_atomically(out / "report.md", to_markdown(document).encode())
    write_bytes_atomically(out / "report.html", to_html(document, out).encode())
    return out


# -- header -----------------------------------------------------------------------------------

def _seeds_text(experiment: Experiment) -> str:
    """The seeds of the header's table; an interim report's also names those left out."""
    seeds = ", ".join(map(str, experiment.seeds))
    if not experiment.unfinished:
        return seeds
    return (f"{seeds} (interim: {len(experiment.seeds)} of {len(experiment.spec.seeds)} "
            f"seeds finished)")


def _header(document: Document, experiments: list[Experiment]) -> None:
    presets = {e.preset for e in experiments}
    if "smoke" in presets:
        which = "" if presets == {"smoke"} else (" (" + ", ".join(
            e.name for e in experiments if e.preset == "smoke") + ")")
        document.add(Paragraph(f"**smoke preset{which}: sizes far below the paper's; numbers "
                               "are not comparable.**"))
    else:
        document.add(Paragraph(f"Preset: **{', '.join(sorted(presets))}**."))
    document.add(Table(
        ["experiment", "folder", "preset", "seeds", "jobs", "created"],
        [[e.name, f"`{e.folder}`", e.preset, _seeds_text(e), str(len(e.jobs)),
          str(e.record.get("created", "—"))] for e in experiments]))
    document.add(Paragraph("Commands:"), Code("\n".join(e.command() for e in experiments)))
    machine = _machine()
    ran = sorted({v for e in experiments for v in _run_versions(e)})
    document.add(Table(["item", "value"], [
        ["fpilco (this report)", _fpilco_version()],
        ["fpilco (the runs, from their config.json)", ", ".join(ran) or "not recorded"],
        ["git commit (of the source tree of this fpilco)", _git_commit() or "unknown"],
        ["machine (this report)", machine["platform"]],
        ["CPU", machine["cpu"]],
        ["python", platform.python_version()],
        ["date", datetime.now(UTC).isoformat(timespec="seconds")],
    ]))


def _fpilco_version() -> str:
    try:
        return version("fpilco")
    except PackageNotFoundError:
        return "unknown (not installed)"


def _run_versions(experiment: Experiment) -> set[str]:
    found = set()
    for job_id, job in experiment.jobs.items():
        if job.get("kind") != "learning-run":
            continue
        with suppress(OSError, ValueError, AttributeError):
            config = json.loads((experiment.job_dir(job_id) / "config.json").read_text())
            found.add(str(config["versions"]["fpilco"]))
    return found


def _machine() -> dict[str, str]:
    from harness.bench.run import machine_info

    info = machine_info()
    return {"platform": info["platform"], "cpu": info["cpu"]}


def _git_commit(root: Path | None = None) -> str | None:
    """HEAD of the git checkout holding this source tree, read from ``.git`` (no git run)."""
    root = root or Path(__file__).resolve().parents[2]
    with suppress(OSError, ValueError, IndexError):
        git = root / ".git"
        if git.is_file():  # a worktree: "gitdir: <path>"
            git = (root / git.read_text().split(":", 1)[1].strip()).resolve()
        if not git.is_dir():
            return None
        head = (git / "HEAD").read_text().strip()
        if not head.startswith("ref:"):
            return head
        ref = head.split(":", 1)[1].strip()
        common = git
        if (git / "commondir").is_file():
            common = (git / (git / "commondir").read_text().strip()).resolve()
        for base in (git, common):
            if (base / ref).is_file():
                return (base / ref).read_text().strip()
        for base in (git, common):
            packed = base / "packed-refs"
            if packed.is_file():
                for line in packed.read_text().splitlines():
                    if line.endswith(" " + ref):
                        return line.split()[0]
    return None


# -- wall times -------------------------------------------------------------------------------

def _wall_times(document: Document, experiments: dict[str, Experiment],
                collected: dict[str, Any], in_timing: bool) -> None:
    learning = [name for name in ("common-dataset", "full-rl", "noise-sweep")
                if name in experiments]
    if not learning:
        return
    if not in_timing:
        document.add(Heading(1, "Wall times"))
    document.add(Heading(2, "Measured wall times"))
    if "common-dataset" in collected:
        document.add(*common_dataset.wall_time_blocks(collected["common-dataset"]))
    for name in ("full-rl", "noise-sweep"):
        if name not in collected:
            continue
        runs = collected[name].runs
        groups: dict[str, list] = {}
        for key, group in runs.items():
            groups.setdefault(key if isinstance(key, str) else key[0], []).extend(group)
        document.add(Table(
            [f"{name} method", "runs", "dynamics learning per episode (s)",
             "policy optimisation per episode (s)", "run wall time (s, mean)"],
            [[method_label(m), str(len(group)),
              sections.seconds(float(np.mean(np.concatenate([r.dynamics_s for r in group])))),
              sections.seconds(float(np.mean(np.concatenate([r.policy_s for r in group])))),
              sections.seconds(float(np.mean([r.wall_time_s for r in group])))]
             for m, group in sorted(groups.items(), key=lambda item: _rank(item[0]))]))
    paper_total = PAPER_HOURS["dataset"] + len(PAPER_METHODS) * PAPER_HOURS["policy"]
    document.add(Table(
        ["experiment", "preset", "jobs", "sum of job wall times (h)", "paper"],
        [[name, e.preset, str(len(e.jobs)), f"{e.wall_time_s() / 3600:.3g}",
          f"{paper_total:g} h (4 h PILCO + 1 h per policy)" if name == "common-dataset"
          else "not stated"] for name, e in experiments.items() if name in learning],
        "Total wall time of each experiment (the sum of its jobs' wall times: its cost on one "
        "core; jobs run in parallel finish sooner):"))


def _rank(method: str) -> int:
    return PAPER_METHODS.index(method) if method in PAPER_METHODS else len(PAPER_METHODS)
