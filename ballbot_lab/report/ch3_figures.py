"""Figure "3.summary": per arm configuration, each method's reduction of the mean F_z against the
free fall with its 95 % bootstrap interval, beside the thesis' value (Tables 3.5-3.8).

Pure function: the results frame of `ch3_data.ch3_results_of_tables(..., SUMMARY_TABLES)` in,
`matplotlib.figure.Figure` out, built on an Agg canvas as in `figures` (pyplot is never touched).
"""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Patch

from ballbot_lab.core import thesis
from ballbot_lab.humanoid.metrics import METRICS
from ballbot_lab.report.ch3 import EXTRA_METHODS, INTERVAL, METHODS, one_physics, table_train_test

SUMMARY_FIGURE = "3.summary"
SUMMARY_TABLES = ("3.5", "3.6", "3.7", "3.8")
"""One panel each: the policies trained and tested on along, left_bent, right_bent, both_bent."""
SUMMARY_METRIC = "mean_max_fz"
"""The metric shown: the mean over falls of each fall's max F_z (the tables' fourth column)."""

_OURS, _THESIS = "tab:blue", "black"


def ch3_summary_figure(results: pd.DataFrame) -> Figure:
    """Figure "3.summary" from `results` (columns `ch3.RESULT_COLUMNS`, all of one physics).

    One panel per table of `SUMMARY_TABLES`: a horizontal bar per method (the thesis' methods in
    their order, then our extras that have rows) at its reduction P of the mean F_z, with its 95 %
    interval as an error bar, and the thesis' printed P as a black diamond; a panel without rows
    says "no runs stored" and still shows the thesis' values."""
    physics = one_physics(results)
    fig = Figure(figsize=(12.0, 8.0), layout="constrained")
    FigureCanvasAgg(fig)
    fig.suptitle(
        f"Reduction P of the mean F_z over falls against the free fall: ours with its {INTERVAL}, "
        "and the thesis'" + (f" (physics {physics})" if physics else ""),
        fontsize=10,
    )
    axes = fig.subplots(2, 2, sharex=True).ravel()
    for ax, table_id in zip(axes, SUMMARY_TABLES):
        _panel(ax, table_id, results)
    for ax in axes[2:]:  # the x axis is shared: label the bottom row only
        ax.set_xlabel("P of the mean F_z [%] (positive: less force than the free fall)", fontsize=8)
    fig.legend(
        handles=[
            Patch(color=_OURS, label="ours: mean over training seeds, 95 % bootstrap interval"),
            Line2D([], [], color=_THESIS, marker="D", linestyle="none", label="thesis (as printed)"),
        ],
        loc="outside lower center",
        ncols=2,
        fontsize=9,
    )
    return fig


def _panel(ax, table_id: str, results: pd.DataFrame) -> None:
    train, test = table_train_test(table_id)
    rows = (
        {}
        if results.empty
        else {
            str(r["method"]): r for _, r in results[(results["train"] == train) & (results["test"] == test)].iterrows()
        }
    )
    others = [m for m in rows if m not in (*METHODS, *EXTRA_METHODS)]
    methods = [*METHODS, *(m for m in EXTRA_METHODS if m in rows), *others]
    y = np.arange(len(methods))
    column = METRICS.index(SUMMARY_METRIC)
    published = thesis.CH3_TABLES[table_id]["rows"]
    for yi, method in enumerate(methods):
        if method in rows:
            _bar(ax, yi, rows[method])
        if method in published:
            ax.plot(
                published[method]["reductions"][column],
                yi,
                marker="D",
                color=_THESIS,
                linestyle="none",
                markersize=5,
                zorder=3,
            )
    ax.axvline(0.0, color="0.5", linewidth=0.8)
    ax.set_yticks(y, [_label(m, rows.get(m)) for m in methods], fontsize=8)
    ax.invert_yaxis()  # the tables' row order, top to bottom
    ax.set_title(f"Table {table_id}: trained and tested {train}" + ("" if train == test else f" -> {test}"), fontsize=9)
    ax.grid(axis="x", color="0.9")
    if not rows:
        ax.text(
            0.5,
            0.5,
            "no runs stored",
            ha="center",
            va="center",
            transform=ax.transAxes,
            color="0.4",
            bbox={"facecolor": "white", "edgecolor": "0.8"},
        )


def _bar(ax, y: float, row: pd.Series) -> None:
    """Our reduction as a bar, and its interval where it has one (two falls or more)."""
    red, lo, hi = (float(row[f"red_{SUMMARY_METRIC}{s}"]) for s in ("", "_lo", "_hi"))
    if math.isnan(red):
        return
    ax.barh(y, red, height=0.6, color=_OURS, alpha=0.8)
    if not (math.isnan(lo) or math.isnan(hi)):
        # drawn about the interval's centre: a percentile interval need not contain the estimate
        ax.errorbar((lo + hi) / 2, y, xerr=(hi - lo) / 2, fmt="none", ecolor="0.15", capsize=3, linewidth=1.0)


def _label(method: str, row: pd.Series | None) -> str:
    """The method, its falls x seeds where measured, and "(extra)" for ours."""
    extra = "" if method in METHODS else " (extra)"
    measured = "" if row is None else f"\n{int(row['falls'])} falls x {int(row['seeds'])} seeds"
    return f"{method}{extra}{measured}"
