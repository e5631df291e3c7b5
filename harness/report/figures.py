"""The report's figures (PNG, matplotlib's Agg canvas): per-method bands against time or
episode, z-scores, the noise sweep and the timing growth."""

from __future__ import annotations

import io
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.ticker import FormatStrFormatter, MaxNLocator, NullFormatter

from harness.records.files import write_bytes_atomically

METHOD_COLORS = {"pilco": "#1f77b4", "dallaire": "#2ca02c", "deisenroth-peters": "#ff7f0e",
                 "filtered-pilco": "#d62728"}
METHOD_LABELS = {"pilco": "PILCO (Deisenroth 2011)", "dallaire": "Dallaire 2009",
                 "deisenroth-peters": "Deisenroth & Peters 2012",
                 "filtered-pilco": "Filtered PILCO"}
OTHER_COLORS = ("#9467bd", "#8c564b", "#e377c2", "#7f7f7f", "#bcbd22", "#17becf")
# Line style and marker per method, so that coinciding curves (PILCO and Deisenroth & Peters
# share one prediction) stay distinguishable, in grey print too.
METHOD_STYLES = {"pilco": ("-", "o"), "dallaire": ("--", "s"),
                 "deisenroth-peters": (":", "^"), "filtered-pilco": ("-.", "D")}
OTHER_STYLES = (("-", "v"), ("--", "P"), (":", "X"), ("-.", "*"))


def method_style(method: str, index: int = 0) -> tuple[str, str]:
    """``(line style, marker)`` of a method."""
    return METHOD_STYLES.get(method, OTHER_STYLES[index % len(OTHER_STYLES)])


def _legend(ax, fontsize: int = 8) -> None:
    """The legend outside the axes, right of the data (never over a curve)."""
    ax.legend(fontsize=fontsize, loc="upper left", bbox_to_anchor=(1.02, 1.0),
              borderaxespad=0.0, frameon=False)


def method_color(method: str, index: int = 0) -> str:
    return METHOD_COLORS.get(method, OTHER_COLORS[index % len(OTHER_COLORS)])


def method_label(method: str) -> str:
    return METHOD_LABELS.get(method, method)


@dataclass(frozen=True)
class Band:
    """A line with a shaded band of half-width ``sd``: ``x (L,)``, ``mean (L,)``, ``sd (L,)``
    (the caller says what the band is: 1 sd, or 1 standard error); ``members (S, L)``, if
    given, are drawn as thin lines under it (e.g. one per seed)."""

    label: str
    x: np.ndarray
    mean: np.ndarray
    sd: np.ndarray
    color: str
    style: str = "-"
    marker: str | None = None
    members: np.ndarray | None = None


@dataclass(frozen=True)
class Labels:
    """The texts of a figure: ``title`` (of the figure), ``xlabel`` and ``ylabel`` (of its
    axes, every panel's)."""

    title: str
    xlabel: str
    ylabel: str


def _new(width: float = 7.0, height: float = 4.2, rows: int = 1, columns: int = 1,
         sharey: bool = False):
    figure = Figure(figsize=(width, height), layout="constrained")
    FigureCanvasAgg(figure)
    axes = figure.subplots(rows, columns, squeeze=False, sharey=sharey)
    return figure, axes


def _save(figure: Figure, path: Path) -> Path:
    buffer = io.BytesIO()
    figure.savefig(buffer, format="png", dpi=110)
    return write_bytes_atomically(path, buffer.getvalue())


def _draw_bands(axes, bands: Sequence[Band], markers: bool = False) -> None:
    for band in bands:
        if len(band.x) == 1:  # a band of one point: an error bar
            axes.errorbar(band.x, band.mean, yerr=band.sd, fmt="o", color=band.color,
                          label=band.label, capsize=3)
            continue
        if band.members is not None:
            for member in np.atleast_2d(band.members):
                axes.plot(band.x, member, band.style, color=band.color, linewidth=0.6,
                          alpha=0.35)
        axes.plot(band.x, band.mean, band.style, color=band.color, label=band.label,
                  marker=(band.marker or "o") if markers else band.marker, markersize=3,
                  markevery=None if markers or len(band.x) <= 20 else len(band.x) // 12)
        if np.any(band.sd > 0):
            axes.fill_between(band.x, band.mean - band.sd, band.mean + band.sd,
                              color=band.color, alpha=0.15, linewidth=0)


def _figure_legend(figure: Figure, axes, columns: int) -> None:
    """One legend below all panels, each label once."""
    entries: dict[str, object] = {}
    for ax in axes:
        for handle, label in zip(*ax.get_legend_handles_labels(), strict=True):
            entries.setdefault(label, handle)
    figure.legend(list(entries.values()), list(entries), fontsize=7,
                  loc="outside lower center", ncols=min(columns, max(1, len(entries))),
                  frameon=False)


def band_figure(path: Path, bands: Sequence[Band], labels: Labels,
                window_from: int | None = None, markers: bool = False) -> Path:
    """One panel of bands; ``window_from`` shades ``t >= T/2``, ``markers`` marks every point
    (for curves of few points, e.g. per episode)."""
    figure, axes = _new(8.4, 4.2)
    ax = axes[0, 0]
    if window_from is not None:
        ax.axvspan(window_from, max(float(np.max(b.x)) for b in bands), color="0.9",
                   label="t = T/2 .. T")
    _draw_bands(ax, bands, markers)
    ax.set(title=labels.title, xlabel=labels.xlabel, ylabel=labels.ylabel)
    ax.xaxis.set_major_locator(MaxNLocator(integer=True))
    ax.grid(alpha=0.3)
    _legend(ax)
    return _save(figure, path)


def z_figure(path: Path, t: np.ndarray, z: dict[str, np.ndarray], window_from: int) -> Path:
    """Rank-sum z of filtered-pilco against each other method per timestep, with both
    two-sided 5 % lines."""
    figure, axes = _new(8.4, 4.2)
    ax = axes[0, 0]
    ax.axvspan(window_from, float(t[-1]), color="0.9", label="t = T/2 .. T")
    for index, (method, values) in enumerate(z.items()):
        style, marker = method_style(method, index)
        ax.plot(t, values, style, color=method_color(method, index), marker=marker,
                markersize=3, markevery=max(1, len(t) // 12),
                label=f"vs {method_label(method)}")
    ax.axhline(1.96, color="k", linestyle=":", linewidth=1,
               label="z = ±1.96 (two-sided p = 0.05)")
    ax.axhline(-1.96, color="k", linestyle=":", linewidth=1)
    ax.axhline(0.0, color="k", linewidth=0.5)
    ax.set(title="Wilcoxon rank-sum z (positive: Filtered PILCO's costs lower)",
           xlabel="timestep t", ylabel="z")
    ax.xaxis.set_major_locator(MaxNLocator(integer=True))
    ax.grid(alpha=0.3)
    _legend(ax)
    return _save(figure, path)


def panels_figure(path: Path, panels: dict[str, Sequence[Band]], labels: Labels) -> Path:
    """One panel per key (e.g. per noise factor k, the key its title), sharing the y axis;
    ``labels.title`` is the figure's."""
    count = len(panels)
    columns = min(count, 3)
    rows = -(-count // columns)
    figure, axes = _new(4.0 * columns, 3.2 * rows + 0.6, rows, columns, sharey=True)
    flat = axes.ravel()
    for ax, (name, bands) in zip(flat, panels.items(), strict=False):
        _draw_bands(ax, bands, markers=True)
        ax.xaxis.set_major_locator(MaxNLocator(integer=True))
        ax.set(title=name, xlabel=labels.xlabel, ylabel=labels.ylabel)
        ax.grid(alpha=0.3)
    for ax in flat[count:]:
        ax.set_visible(False)
    _figure_legend(figure, flat[:count], columns=4)
    figure.suptitle(labels.title)
    return _save(figure, path)


def sweep_figure(path: Path, bands: Sequence[Band], title: str) -> Path:
    """Final-episode losses against the noise factor k (log axis), with error bars."""
    figure, axes = _new()
    ax = axes[0, 0]
    for band in bands:
        ax.errorbar(band.x, band.mean, yerr=band.sd, fmt=band.style, color=band.color,
                    label=band.label, marker=band.marker or "o", capsize=3)
    ax.set_xscale("log", base=2)
    ax.set(title=title, xlabel="noise factor k", ylabel="loss (sum of costs)")
    ax.grid(alpha=0.3)
    _legend(ax)
    return _save(figure, path)


def timing_figure(path: Path, panels: dict[str, dict[str, tuple[np.ndarray, np.ndarray]]]
                  ) -> Path:
    """Seconds per evaluation against size, log-log; ``panels[variable][series] = (size,
    seconds)``."""
    count = len(panels)
    figure, axes = _new(4.0 * count, 3.8, 1, count)
    for ax, (variable, series) in zip(axes.ravel(), panels.items(), strict=True):
        for number, (name, (size, seconds)) in enumerate(series.items()):
            color = "k" if name == "dynamics" else method_color(name, number)
            style, marker = ("-", "o") if name == "dynamics" else method_style(name, number)
            ax.plot(size, seconds, style, marker=marker, color=color,
                    label="dynamics (Direct)" if name == "dynamics" else method_label(name))
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xticks(np.unique(np.concatenate([np.asarray(s) for s, _ in series.values()])))
        ax.xaxis.set_major_formatter(FormatStrFormatter("%g"))
        ax.xaxis.set_minor_formatter(NullFormatter())
        ax.tick_params(axis="x", labelrotation=45, labelsize=7)
        ax.set(title=f"vs {variable}", xlabel=variable, ylabel="seconds per evaluation")
        ax.grid(alpha=0.3, which="both")
    _figure_legend(figure, axes.ravel(), columns=5)
    return _save(figure, path)


def learnt_by_episode_figure(path: Path, curves: dict[str, tuple[np.ndarray, np.ndarray]],
                             title: str) -> Path:
    """Fraction of seeds learnt by each episode, one step line per configuration:
    ``curves[name] = (episodes (E,), fraction (E,))``."""
    figure, axes = _new(8.4, 4.2)
    ax = axes[0, 0]
    for index, (name, (episodes, fraction)) in enumerate(curves.items()):
        style, marker = OTHER_STYLES[index % len(OTHER_STYLES)]
        ax.step(episodes, fraction, style, where="post", marker=marker, markersize=4,
                color=OTHER_COLORS[index % len(OTHER_COLORS)], label=name)
    ax.set(title=title, xlabel="learning episode", ylabel="fraction of seeds learnt",
           ylim=(-0.03, 1.03))
    ax.xaxis.set_major_locator(MaxNLocator(integer=True))
    ax.grid(alpha=0.3)
    _legend(ax)
    return _save(figure, path)
