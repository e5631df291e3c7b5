"""The numbers McAllister & Rasmussen (NIPS 2017) state that these experiments can measure, and
the rules (tolerances in :data:`TOLERANCES`) by which the report says whether ours agree."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

PAPER_Z_MIN = {"pilco": 4.99, "dallaire": 8.08, "deisenroth-peters": 3.51}
PAPER_GAIN = {"filtered-pilco": -81.7, "pilco": -39.1, "deisenroth-peters": -39.1}
PAPER_DATASET = {"episodes": 11, "seconds": 22.0, "N": 660, "M": 50, "P": 100, "T": 60}
PAPER_LEARNT_EPISODE = 7  # filtered-pilco, full-rl at k = 3
PAPER_NOISE_FACTOR = 3.0
PAPER_HOURS = {"dataset": 4.0, "policy": 1.0}
# stated complexities: O(D N M^2) for the dynamics; O(M^2 .. T + P^2 .. T) for the policy
# optimisation of every method but dallaire, O(M .. T + P .. T) for dallaire's
PAPER_EXPONENTS = {"dynamics": {"N": 1.0, "M": 2.0}, "policy": {"M": 2.0, "P": 2.0, "T": 1.0},
                   "dallaire": {"M": 1.0, "P": 1.0, "T": 1.0}}

Z_TOLERANCE = 1.0
Z_SIGNIFICANT = 1.96
GAIN_RELATIVE = 0.25
GAIN_FACTOR = 2.0
EPISODE_TOLERANCE = 2
TIME_FACTOR = 2.0
EXPONENT_TOLERANCE = 0.5

TOLERANCES = (
    f"**yes**: a rank-sum z within {Z_TOLERANCE:g} of the paper's (a z-score's sampling "
    f"standard deviation is about 1); a policy gain within {GAIN_RELATIVE:.0%} of the paper's "
    "(same sign); a size equal to the paper's; the learning episode within "
    f"{EPISODE_TOLERANCE} episodes of the paper's; a training time within a factor "
    f"{TIME_FACTOR:g} of the paper's; a growth exponent within {EXPONENT_TOLERANCE:g} of the "
    "stated complexity. **qualitatively**: the z-score is significant in the paper's direction "
    f"(z >= {Z_SIGNIFICANT} at every t of the window: Filtered PILCO's costs lower at p < 0.05, "
    "two-sided); the gain has the paper's sign and is within a factor "
    f"{GAIN_FACTOR:g} of it; the method learnt, but at another episode. "
    "**no**: otherwise. **n/a**: not measured here, or measured at the smoke preset (sizes far "
    "below the paper's, so the numbers are reported but not compared)."
)


@dataclass(frozen=True)
class Comparison:
    """One row of the paper-vs-measured table."""

    quantity: str
    paper: str
    measured: str
    agrees: str
    note: str


@dataclass
class Measured:
    """What the given experiment folders measured (None: that experiment was not given).

    Attributes:
        presets: experiment name -> preset, for every experiment given.
        z_min: other method -> min over t = T/2 .. T of the rank-sum z (common-dataset).
        gains: method -> d u / d theta at the goal (N/rad) (common-dataset).
        datasets: the number of common data sets; with several, ``z_min`` and ``gains`` are
            the medians over them and ``z_range``, ``gain_range`` their (min, max).
        dataset: episodes, seconds, N, M, P, T of the common data set.
        learnt: (first episode the seed-mean window cost of filtered-pilco fell below 0.2 or
            None, noise factor, seeds, learning episodes run) (full-rl).
        hours: {"dataset": hours of the data-set job, "policy": mean hours of a policy job}.
        exponents: (group, variable) -> fitted exponent or None (timing); group ``dynamics``
            or a method name.
        sweep: noise factor k -> (PILCO's, Filtered PILCO's final-episode empirical loss)
            (noise-sweep).
    """

    presets: dict[str, str] = field(default_factory=dict)
    z_min: dict[str, float] | None = None
    gains: dict[str, float] | None = None
    datasets: int = 1
    z_range: dict[str, tuple[float, float]] | None = None
    gain_range: dict[str, tuple[float, float]] | None = None
    dataset: dict[str, float] | None = None
    learnt: tuple[int | None, float, int, int] | None = None
    hours: dict[str, float] | None = None
    exponents: dict[tuple[str, str], float | None] | None = None
    sweep: dict[float, tuple[float, float]] | None = None


def judge_z(ours: float, paper: float) -> tuple[str, str]:
    difference = ours - paper
    if abs(difference) <= Z_TOLERANCE:
        return "yes", f"differs by {difference:+.2f}"
    if ours >= Z_SIGNIFICANT:
        return "qualitatively", (f"differs by {difference:+.2f}, but Filtered PILCO is still "
                                 "significantly better over the whole window")
    return "no", (f"differs by {difference:+.2f}; Filtered PILCO is not significantly better "
                  "at every t of the window")


def judge_gain(ours: float, paper: float) -> tuple[str, str]:
    if not math.isfinite(ours):
        return "no", "not finite"
    ratio = ours / paper
    if abs(ratio - 1) <= GAIN_RELATIVE:
        return "yes", f"differs by {ratio - 1:+.0%}"
    if 1 / GAIN_FACTOR <= ratio <= GAIN_FACTOR:
        return "qualitatively", f"same sign, {ratio:.0%} of the paper's"
    if ratio > 0:
        return "no", f"same sign but {ratio:.1%} of the paper's"
    return "no", "opposite sign (or zero)"


def judge_exact(ours: float, paper: float) -> tuple[str, str]:
    if math.isclose(ours, paper, rel_tol=1e-6, abs_tol=1e-6):
        return "yes", ""
    return "no", f"{ours / paper:.2g} of the paper's" if paper else ""


def judge_episode(ours: int | None, paper: int, episodes: int) -> tuple[str, str]:
    if ours is None:
        return "no", f"never fell below 0.2 in the {episodes} learning episodes run"
    if abs(ours - paper) <= EPISODE_TOLERANCE:
        return "yes", f"{ours - paper:+d} episodes"
    return "qualitatively", f"learnt, {ours - paper:+d} episodes from the paper's"


def judge_time(ours: float, paper: float) -> tuple[str, str]:
    ratio = ours / paper
    speed = (f"{1 / ratio:.3g}x faster" if ratio < 1 else f"{ratio:.3g}x slower")
    if 1 / TIME_FACTOR <= ratio <= TIME_FACTOR:
        return "yes", f"{speed} (another machine and implementation)"
    return "no", f"{speed} (another machine and implementation: JAX on one CPU core)"


def judge_exponent(ours: float | None, paper: float) -> tuple[str, str]:
    if ours is None:
        return "n/a", "one size only: no exponent"
    difference = ours - paper
    if abs(difference) <= EXPONENT_TOLERANCE:
        return "yes", f"differs by {difference:+.2f}"
    note = f"differs by {difference:+.2f}"
    if ours < paper:
        note += "; at small sizes fixed per-call costs hide the growth"
    return "no", note


SWEEP_ALIKE = 0.2  # relative difference of the two losses that still counts as "alike"


def judge_sweep(sweep: dict[float, tuple[float, float]]) -> tuple[str, str]:
    """The paper's section 6.3 claim: PILCO and Filtered PILCO alike at the lowest noise,
    Filtered PILCO ahead (lower loss) at the highest."""
    levels = sorted(sweep)
    low, high = sweep[levels[0]], sweep[levels[-1]]
    alike = abs(low[0] - low[1]) <= SWEEP_ALIKE * max(low)
    ahead = high[1] < high[0]
    note = (f"k = {levels[0]:g}: {low[0]:.1f} vs {low[1]:.1f}; k = {levels[-1]:g}: "
            f"{high[0]:.1f} vs {high[1]:.1f} (PILCO vs Filtered PILCO)")
    if alike and ahead:
        return "yes", note
    if ahead:
        return "qualitatively", note + f"; not within {SWEEP_ALIKE:.0%} at the lowest noise"
    return "no", note + "; Filtered PILCO not ahead at the highest noise"


def _row(quantity: str, paper: str, measured: str | None, judged: tuple[str, str] | None,
         preset: str | None, missing: str) -> Comparison:
    if measured is None or judged is None:
        return Comparison(quantity, paper, "—", "n/a", f"not measured: {missing}")
    agrees, note = judged
    if preset == "smoke":  # sizes far below the paper's: reported, not compared
        return Comparison(quantity, paper, measured, f"n/a ({preset} preset)", note)
    if preset != "paper":  # the paper's sizes with another learner: compared, and said so
        note = f"{note} (learner: the {preset} preset)"
    return Comparison(quantity, paper, measured, agrees, note)


NEED_COMMON_DATASET = "needs a common-dataset folder"


def comparison_rows(measured: Measured) -> list[Comparison]:
    """The paper-vs-measured table, one row per stated number (module docstring)."""
    return [*_z_rows(measured), *_gain_rows(measured), *_dataset_rows(measured),
            _learnt_row(measured), _sweep_row(measured), *_time_rows(measured),
            *_exponent_rows(measured)]


def _z_rows(measured: Measured) -> list[Comparison]:
    """The minimum rank-sum z of Filtered PILCO against each other method (common-dataset)."""
    from harness.report.figures import method_label

    rows = []
    for method, paper in PAPER_Z_MIN.items():
        ours = None if measured.z_min is None else measured.z_min.get(method)
        rows.append(_row(f"min rank-sum z over t = T/2..T, Filtered PILCO vs "
                         f"{method_label(method)}", f"{paper:.2f}",
                         None if ours is None else _over_datasets(ours, measured.z_range,
                                                                  method, measured.datasets, 2),
                         None if ours is None else judge_z(ours, paper),
                         measured.presets.get("common-dataset"), NEED_COMMON_DATASET))
    return rows


def _gain_rows(measured: Measured) -> list[Comparison]:
    """Each policy's linearised gain at the goal (common-dataset)."""
    from harness.report.figures import method_label

    rows = []
    for method, paper in PAPER_GAIN.items():
        ours = None if measured.gains is None else measured.gains.get(method)
        rows.append(_row(f"policy gain d u / d theta at the goal, {method_label(method)} "
                         "(N/rad)", f"{paper:.1f}",
                         None if ours is None else _over_datasets(ours, measured.gain_range,
                                                                  method, measured.datasets, 1),
                         None if ours is None else judge_gain(ours, paper),
                         measured.presets.get("common-dataset"), NEED_COMMON_DATASET))
    return rows


def _over_datasets(value: float, ranges: dict[str, tuple[float, float]] | None, method: str,
                   datasets: int, digits: int) -> str:
    """A common-data-set statistic as the table writes it: with several data sets, their
    median and range."""
    if ranges is None or method not in ranges:
        return f"{value:.{digits}f}"
    low, high = ranges[method]
    return (f"{value:.{digits}f} (median of {datasets} data sets; {low:.{digits}f} to "
            f"{high:.{digits}f})")


DATASET_LABELS = {"episodes": "data set: episodes (1 random + 10 PILCO)",
                  "seconds": "data set: seconds of interaction", "N": "data set: transitions N",
                  "M": "dynamics pseudo-inputs M", "P": "policy RBF centres P",
                  "T": "horizon T (timesteps per episode)"}


def _dataset_rows(measured: Measured) -> list[Comparison]:
    """The sizes of the common data set, its model and policy against the paper's."""
    rows = []
    for key, paper in PAPER_DATASET.items():
        ours = None if measured.dataset is None else measured.dataset.get(key)
        rows.append(_row(DATASET_LABELS[key], f"{paper:g}", None if ours is None else f"{ours:g}",
                         None if ours is None else judge_exact(ours, paper),
                         measured.presets.get("common-dataset"), NEED_COMMON_DATASET))
    return rows


def _learnt_row(measured: Measured) -> Comparison:
    """The episode by which Filtered PILCO learnt in the full-RL experiment (compared only
    at the paper's noise factor k = 3)."""
    rl = measured.presets.get("full-rl")
    if measured.learnt is None:
        return _row("full RL: Filtered PILCO learnt by episode", "7", None, None, rl,
                    "needs a full-rl folder")
    episode, noise, seeds, episodes = measured.learnt
    agrees, note = judge_episode(episode, PAPER_LEARNT_EPISODE, episodes)
    note = (f"first episode whose seed-mean (over {seeds} seed(s)) mean cost over "
            f"t = T/2..T is below 0.2; {note}")
    if not math.isclose(noise, PAPER_NOISE_FACTOR):
        agrees, note = "n/a", f"{note}; run at k = {noise:g}, not the paper's k = 3"
    return _row("full RL (k = 3): Filtered PILCO learnt by episode", str(PAPER_LEARNT_EPISODE),
                "never" if episode is None else str(episode), (agrees, note), rl, "")


def _sweep_row(measured: Measured) -> Comparison:
    """The noise sweep's claim: alike at low noise, Filtered PILCO ahead as k grows."""
    sweep = measured.sweep
    return _row("noise sweep: alike at low noise, Filtered PILCO ahead as k grows "
                "(final empirical loss)", "Filtered PILCO ahead at high k",
                None if not sweep else ", ".join(
                    f"k = {k:g}: {p:.1f} / {f:.1f}" for k, (p, f) in sorted(sweep.items())),
                None if not sweep else judge_sweep(sweep),
                measured.presets.get("noise-sweep"), "needs a noise-sweep folder")


def _time_rows(measured: Measured) -> list[Comparison]:
    """The training times of the data set and of one policy (common-dataset)."""
    rows = []
    for key, quantity in (("dataset", "training time: PILCO on the data set (hours)"),
                          ("policy", "training time: re-optimising one policy (hours)")):
        ours = None if measured.hours is None else measured.hours.get(key)
        rows.append(_row(quantity, f"{PAPER_HOURS[key]:g}",
                         None if ours is None else f"{ours:.3g}",
                         None if ours is None else judge_time(ours, PAPER_HOURS[key]),
                         measured.presets.get("common-dataset"), NEED_COMMON_DATASET))
    return rows


def _exponent_rows(measured: Measured) -> list[Comparison]:
    """The fitted growth exponents of the timing experiment against the stated complexities."""
    from harness.report.figures import method_label

    tm = measured.presets.get("timing")
    if measured.exponents is None:
        return [_row("growth exponents (timing)", "see the timing section", None, None, tm,
                     "needs a timing folder")]
    rows = []
    for (group, variable), ours in measured.exponents.items():
        paper = (PAPER_EXPONENTS["dynamics"] if group == "dynamics" else
                 PAPER_EXPONENTS["dallaire"] if group == "dallaire" else
                 PAPER_EXPONENTS["policy"])[variable]
        what = ("dynamics learning" if group == "dynamics"
                else f"policy optimisation, {method_label(group)}")
        rows.append(_row(f"growth exponent of {what} in {variable}", f"{paper:g}",
                         "—" if ours is None else f"{ours:.2f}",
                         judge_exponent(ours, paper), tm, ""))
    return rows
