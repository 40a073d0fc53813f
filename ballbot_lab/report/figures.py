"""Figures A.1-A.8 (thesis Appendix A): per-body contact force F_z over time during the fall.

Pure functions: traces in, `matplotlib.figure.Figure` out. Figures are built on `Figure` with an
Agg canvas attached, never through pyplot, so importing this module leaves the user's backend alone.
"""

from __future__ import annotations

import math
import textwrap
from pathlib import Path

import matplotlib
import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from ballbot_lab.core import thesis
from ballbot_lab.core.errors import UserError, closest
from ballbot_lab.report.ch3 import EXTRA_METHODS, FREE_FALL, METHODS

FIGURE_IDS = tuple(thesis.APPENDIX_A_CAPTIONS)
"""("A.1", ..., "A.8")."""

_FIGURE_TABLES = dict(zip(FIGURE_IDS, thesis.CH3_TABLES))
"""Figure A.n shows the worst episode behind the rows of Table 3.(n + 4)."""

MIN_FORCE = 100.0
"""Bodies whose F_z never reaches this many newtons are left out (thesis Appendix A)."""

Trace = tuple[np.ndarray, tuple[str, ...], float]
"""(F_z in newtons, shape (T, nbody); body names; time step in seconds)."""


def figure_train_test(figure_id: str) -> tuple[str, str]:
    """The (train, test) arm configurations of a figure: ("along", "along") for "A.1",
    ("mixed", "both_bent") for "A.8"."""
    if figure_id not in _FIGURE_TABLES:
        raise UserError(
            f"unknown figure {figure_id!r}; choose one of {', '.join(FIGURE_IDS)}{closest(figure_id, FIGURE_IDS)}"
        )
    table = thesis.CH3_TABLES[_FIGURE_TABLES[figure_id]]
    return table["train"], table["test"]


def appendix_a_figure(figure_id: str, traces: dict[str, Trace], falls: dict[str, int] | None = None) -> Figure:
    """Figure `figure_id` from `traces`, keyed by panel label: a method of `ch3.METHODS` or
    `ch3.EXTRA_METHODS`, or "Free Fall"; `falls[label]`: how many test falls that trace is the worst
    of (by peak F_z), said in the panel's title and, where every panel has the same count, the figure's.

    One panel per thesis method, in the thesis' order (empty, saying "no run stored", where a method
    has no trace), preceded by a Free Fall panel and followed by extra methods (`ch3.EXTRA_METHODS`,
    then any other label in the order given) when those have traces. Each panel plots F_z over time
    of every body that reaches `MIN_FORCE`, one colour per body and one F_z axis across the figure,
    so that panels compare at a glance."""
    falls = falls or {}
    train, test = figure_train_test(figure_id)
    others = [m for m in traces if m not in (FREE_FALL, *METHODS, *EXTRA_METHODS)]
    panels = (
        ([FREE_FALL] if FREE_FALL in traces else [])
        + list(METHODS)
        + [m for m in EXTRA_METHODS if m in traces]
        + others
    )

    ncols = 2
    nrows = math.ceil(len(panels) / ncols)
    fig = Figure(figsize=(12.0, 3.4 * nrows + 0.8), layout="constrained")
    FigureCanvasAgg(fig)
    counts = {falls[label] for label in panels if label in traces and label in falls}
    worst = (
        f"each panel the worst of {counts.pop()} test falls"
        if len(counts) == 1
        else "each panel the worst of its test falls"
        if counts
        else "each panel its worst test fall"
    )
    caption = (
        f"Figure {figure_id} (train: {train}, test: {test}; {worst} by peak F_z): "
        f"{thesis.APPENDIX_A_CAPTIONS[figure_id]}"
    )
    fig.suptitle(textwrap.fill(caption, 130), fontsize=10)
    axes = fig.subplots(nrows, ncols, squeeze=False, sharey=True).ravel()
    kept = {label: _kept(label, traces[label]) for label in panels if label in traces}
    # One colour per body across all panels, so panels compare at a glance.
    names = list(dict.fromkeys(traces[label][1][j] for label, js in kept.items() for j in js))
    palette = matplotlib.colormaps["tab10" if len(names) <= 10 else "tab20"]
    styles = {
        name: (palette(i % palette.N), ("-", "--", ":", "-.")[i // palette.N % 4]) for i, name in enumerate(names)
    }
    for ax, label in zip(axes, panels):
        n = falls.get(label) if label in traces else None
        title = _panel_title(label) + ("" if n is None else f"\nworst of {n} test {'fall' if n == 1 else 'falls'}")
        ax.set_title(title, fontsize=9)
        ax.set_xlabel("time [s]")
        ax.set_ylabel("F_z [N]")
        if label in traces:
            _plot(ax, traces[label], kept[label], styles)
            # sharey labels only the left column; a panel beside an empty one would have no scale
            ax.tick_params(labelleft=True)
        else:
            ax.text(0.5, 0.5, "no run stored", ha="center", va="center", transform=ax.transAxes, color="0.4")
            # tick_params, not set_yticks([]): the y axis is shared, its ticks are every panel's
            ax.tick_params(left=False, labelleft=False, bottom=False, labelbottom=False)
    for ax in axes[len(panels) :]:
        fig.delaxes(ax)
    return fig


def save_figure(fig: Figure, path_without_suffix: str | Path) -> list[Path]:
    """Write `fig` as <path>.png (200 dpi) and <path>.pdf, creating the folder; returns both paths."""
    base = Path(path_without_suffix)
    base.parent.mkdir(parents=True, exist_ok=True)
    # with_name, not with_suffix: "figure_A.1" has no suffix to replace.
    paths = [base.with_name(f"{base.name}.png"), base.with_name(f"{base.name}.pdf")]
    fig.savefig(paths[0], dpi=200)
    fig.savefig(paths[1])
    return paths


def _panel_title(label: str) -> str:
    if label in METHODS:
        letter = "abcdef"[METHODS.index(label)]
        return f"({letter}) {label}: {thesis.APPENDIX_A_PANELS[label]}"
    if label == FREE_FALL:
        return f"{label} (no policy)"
    return f"{label} (extra, not in the thesis)"


def _kept(label: str, trace: Trace) -> list[int]:
    """Indices of the bodies whose F_z reaches `MIN_FORCE`, largest peak first."""
    fz, bodies, dt = trace
    fz = np.asarray(fz, dtype=float)
    if fz.ndim != 2 or fz.shape[1] != len(bodies):
        raise ValueError(f"{label}: F_z trace of shape {fz.shape} does not match {len(bodies)} body names")
    if not dt > 0:
        raise ValueError(f"{label}: time step {dt!r} must be positive")
    peaks = np.max(np.where(np.isnan(fz), -np.inf, fz), axis=0, initial=-np.inf)
    return [int(j) for j in np.argsort(-peaks, kind="stable") if peaks[j] >= MIN_FORCE]


def _plot(ax, trace: Trace, kept: list[int], styles: dict[str, tuple]) -> None:
    fz, bodies, dt = trace
    fz = np.asarray(fz, dtype=float)
    time = np.arange(fz.shape[0]) * dt
    for j in kept:
        color, style = styles[bodies[j]]
        ax.plot(time, fz[:, j], linewidth=1.0, color=color, linestyle=style, label=bodies[j])
    omitted = len(bodies) - len(kept)
    if kept:
        title = f"{omitted} {'body' if omitted == 1 else 'bodies'} < {MIN_FORCE:g} N omitted" if omitted else None
        ax.legend(
            fontsize=7,
            ncols=2 if len(kept) > 12 else 1,
            loc="upper left",
            bbox_to_anchor=(1.01, 1.0),
            borderaxespad=0.0,
            title=title,
            title_fontsize=7,
        )
    else:
        ax.text(
            0.5, 0.5, f"no body reached {MIN_FORCE:g} N", ha="center", va="center", transform=ax.transAxes, color="0.4"
        )
    if time.size > 1:
        ax.set_xlim(time[0], time[-1])
