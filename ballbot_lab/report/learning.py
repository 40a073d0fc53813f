"""Figure "learning": the validation reduction of chapter 3 trainings against environment steps and
against wall time, one line per (method, training configuration, settings), its seeds as a band.

"Settings" tells apart runs of one method and configuration that were trained differently (a
tuned recipe beside Table 3.1's values, say): the spec fields, other than the seed and the budget,
whose values differ among them, as `field=value` (empty where they agree); the legend writes
their floats to 4 significant digits (`label`), the lines stay apart by the exact values.

Store rows -> DataFrame (`learning_curves`) -> Figure (`learning_figure`). A run's curve is its
`train/validation/reduction` rows (percent, step = 0-based iteration); environment steps after
iteration i are (i + 1) x robots x horizon, wall time the running sum of the iteration's collection,
learning and validation times.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pandas as pd
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.colors import to_hex
from matplotlib.figure import Figure
from sqlalchemy.orm import Session

from ballbot_lab.core.errors import UserError
from ballbot_lab.experiments import stored_spec
from ballbot_lab.report.settings import flat_specs, settings_labels, short_value
from ballbot_lab.store import results as store_results
from ballbot_lab.store import runs as store_runs

LEARNING_FIGURE = "learning"
VALIDATION_KEY = "train/validation/reduction"
_TIME_KEYS = ("train/time/collection_s", "train/time/learning_s", "train/time/validation_s")
COLUMNS = ("run", "method", "arms", "settings", "label", "seed", "iteration", "env_steps", "wall_s", "reduction")
_NOT_SETTINGS = ("seed", "ppo.total_steps", "ppo.save_interval")
"""Fields that do not make a different training: the seed (the band) and the budget (the x axis)."""


def learning_curves(s: Session, sweep: str | None = None) -> pd.DataFrame:
    """One row per validation of every finished policy run (of `sweep`) that has a validation curve."""
    runs = store_runs.list_runs(s, sweep=sweep, status="done", kind="policy")
    stored = store_results.metrics_of_runs(s, [r.id for r in runs], prefix="train/")
    rows = []
    with_curves = [r for r in runs if any(key == VALIDATION_KEY for key, _, _ in stored[r.id])]
    specs = {r.id: stored_spec("policy", r.spec["spec"]) for r in with_curves}
    labels, shown = _settings_labels(specs)
    for r in with_curves:
        metrics = stored[r.id]
        curve = {step: value for key, step, value in metrics if key == VALIDATION_KEY}
        spec = specs[r.id]
        per_it: dict[int, float] = {}
        for key, step, value in metrics:
            if key in _TIME_KEYS:
                per_it[step] = per_it.get(step, 0.0) + value
        its = sorted(per_it)
        wall = dict(zip(its, np.cumsum([per_it[i] for i in its]), strict=True))
        batch = spec.ppo.num_envs * spec.ppo.horizon
        rows += [
            (
                r.id,
                spec.method,
                spec.arms,
                labels[r.id],
                shown[r.id],
                spec.seed,
                it,
                (it + 1) * batch,
                float(wall.get(it, np.nan)),
                value,
            )
            for it, value in sorted(curve.items())
        ]
    return pd.DataFrame(rows, columns=list(COLUMNS))


def _settings_labels(specs: dict[str, Any]) -> tuple[dict[str, str], dict[str, str]]:
    """Per run, the fields (but seed and budget) that differ among the runs of its method and arms:
    written exactly (what groups a curve's seeds) and as the legend shows them (`short_value`)."""
    flat = flat_specs(specs)
    groups: dict[tuple[str, str], list[str]] = {}
    for rid, spec in specs.items():
        groups.setdefault((spec.method, spec.arms), []).append(rid)
    exact: dict[str, str] = {}
    shown: dict[str, str] = {}
    for rids in groups.values():
        among = {rid: flat[rid] for rid in rids}
        exact.update(settings_labels(among, _NOT_SETTINGS))
        shown.update(settings_labels(among, _NOT_SETTINGS, short_value))
    return exact, shown


def refuse_empty(curves: pd.DataFrame, sweep: str | None, message: str) -> None:
    """UserError `message` (its `{where}` filled with the sweep, if any) when there is no curve."""
    if curves.empty:
        raise UserError(message.format(where=f" in sweep {sweep}" if sweep else ""))


def seed_band(group: pd.DataFrame, value: str, **extra: tuple[str, str]) -> pd.DataFrame:
    """Per iteration of a curve's rows (columns `iteration`, `env_steps`, `seed`, `value`): the
    environment steps, `value`'s mean over the seeds and their range (`low`, `high`), and the
    aggregations `extra` (name=(column, function))."""
    return group.groupby("iteration").agg(
        env_steps=("env_steps", "first"),
        **extra,
        mean=(value, "mean"),
        low=(value, "min"),
        high=(value, "max"),
        seeds=("seed", "nunique"),
    )


def seeds_label(group: pd.DataFrame) -> str:
    seeds = group["seed"].nunique()
    return f"{seeds} seed{'s' if seeds != 1 else ''}"


def plot_band(ax: Any, x: pd.Series, stats: pd.DataFrame, label: str) -> str:
    """The mean over seeds against `x`, the seeds' range as a band where there are several; returns
    the line's colour."""
    (line,) = ax.plot(x, stats["mean"], marker=".", label=label)
    if stats["seeds"].max() > 1:
        ax.fill_between(x, stats["low"], stats["high"], color=line.get_color(), alpha=0.2)
    return to_hex(line.get_color())


def learning_figure(curves: pd.DataFrame, sweep: str | None = None) -> Figure:
    """Two panels, reduction vs environment steps and vs wall time: per (method, arms) the mean over
    seeds with the seeds' range as a band; the legend says how many seeds."""
    refuse_empty(
        curves,
        sweep,
        "no finished policy run{where} has a validation curve; train with validation.every > 0 "
        "(the default), e.g. `ballbot-lab sweep sweeps/ch3-quick.toml`",
    )
    fig = Figure(figsize=(12.0, 4.5), layout="constrained")
    FigureCanvasAgg(fig)
    by_steps, by_wall = fig.subplots(1, 2, sharey=True)
    for (method, arms, _), group in curves.groupby(["method", "arms", "settings"], sort=True):
        stats = seed_band(group, "reduction", wall_s=("wall_s", "mean"))
        settings = group["label"].iloc[0]
        label = f"{method}, {arms}{f', {settings}' if settings else ''} ({seeds_label(group)})"
        for ax, x in ((by_steps, stats["env_steps"]), (by_wall, stats["wall_s"] / 60.0)):
            plot_band(ax, x, stats, label)
    by_steps.set(xlabel="environment steps", ylabel="validation reduction of mean max $F_z$ (%)")
    by_wall.set(xlabel="training wall time (min)")
    for ax in (by_steps, by_wall):
        ax.axhline(0.0, color="grey", lw=0.8)
        ax.grid(alpha=0.3)
    # below both panels: a legend of long settings inside the figure's width squeezed the axes away
    fig.legend(*by_steps.get_legend_handles_labels(), loc="outside lower center", fontsize=8)
    fig.suptitle("Validation during training: deterministic policy on fixed validation falls (band: seeds' range)")
    return fig
