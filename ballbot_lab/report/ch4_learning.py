"""Figure "ch4-learning": the learning curves of chapter 4 trainings, T-Delta-M against environment
steps, one line per table row (Table 4.4's methods, Table 4.3's cluster sizes), its seeds as a band.

A run's curve is its `curve/t_delta_m` rows (percent, step = 0-based iteration; `poses/curve.py`:
one fall per pose of the run's scope from seeded starts apart from the test falls) against its
`curve/env_steps`, the environment steps of the whole method by then (a multi-policy: all its members
together). The run's test result (`summary/t_delta_m`, its own test falls) is marked at its last
point. Only runs on the default pose grid, the latest of each seed per row (as the tables count).

Store rows -> DataFrame (`ch4_learning_curves`) -> Figure (`ch4_learning_figure`).
"""

from __future__ import annotations

import pandas as pd
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from sqlalchemy.orm import Session

from ballbot_lab.experiments import stored_spec
from ballbot_lab.poses.spec import Ch4PolicySpec
from ballbot_lab.report.ch4 import TABLE_IDS, row_of
from ballbot_lab.report.learning import plot_band, refuse_empty, seed_band, seeds_label
from ballbot_lab.store import results as store_results
from ballbot_lab.store import runs as store_runs

CH4_LEARNING_FIGURE = "ch4-learning"
COLUMNS = ("run", "table", "row", "seed", "iteration", "env_steps", "t_delta_m", "test_t_delta_m")
"""`t_delta_m`: the curve (percent); `test_t_delta_m`: the run's test T-Delta-M (percent, the same on
every row of a run)."""
_CURVE_KEYS = ("curve/t_delta_m", "curve/env_steps")


def ch4_learning_curves(s: Session, sweep: str | None = None) -> pd.DataFrame:
    """One row per curve point of the latest finished run of each (table row, seed) with a curve."""
    runs = store_runs.list_runs(s, sweep=sweep, status="done", kind=Ch4PolicySpec.kind)
    specs = {r.id: stored_spec(Ch4PolicySpec.kind, r.spec["spec"]) for r in runs}
    latest: dict[tuple[str, str, int], store_runs.RunRecord] = {}
    for r in sorted(runs, key=lambda r: r.finished):
        spec = specs[r.id]
        if spec.grid != Ch4PolicySpec.grid or not spec.curve_every:
            continue
        for table in TABLE_IDS:
            if (row := row_of(table, spec)) is not None:
                latest[(table, row, spec.seed)] = r
    ids = sorted({r.id for r in latest.values()})
    curves = store_results.metrics_of_runs(s, ids, prefix="curve/")
    tests = store_results.metrics_of_runs(s, ids, prefix="summary/t_delta_m")
    rows = []
    for (table, row, seed), r in sorted(latest.items()):
        values = {key: {step: v for k, step, v in curves[r.id] if k == key} for key in _CURVE_KEYS}
        test = next((100.0 * v for k, _, v in tests[r.id] if k == "summary/t_delta_m"), float("nan"))
        rows += [
            (r.id, table, row, seed, it, values["curve/env_steps"][it], value, test)
            for it, value in sorted(values["curve/t_delta_m"].items())
        ]
    return pd.DataFrame(rows, columns=list(COLUMNS))


def ch4_learning_figure(curves: pd.DataFrame, sweep: str | None = None) -> Figure:
    """T-Delta-M against environment steps per table row: the mean over seeds with the seeds' range
    as a band, each seed's test result as an open circle at its last point."""
    refuse_empty(
        curves,
        sweep,
        "no finished chapter 4 run{where} has a learning curve; train with curve_every > 0, "
        "e.g. `ballbot-lab sweep sweeps/ch4-quick.toml`",
    )
    fig = Figure(figsize=(8.0, 4.8), layout="constrained")
    FigureCanvasAgg(fig)
    ax = fig.subplots()
    for (table, row), group in curves.groupby(["table", "row"], sort=True):
        stats = seed_band(group, "t_delta_m")
        color = plot_band(ax, stats["env_steps"], stats, f"Table {table}: {row} ({seeds_label(group)})")
        ends = group.sort_values("iteration").groupby("seed").last()
        ax.scatter(ends["env_steps"], ends["test_t_delta_m"], s=40, facecolors="none", edgecolors=color)
    ax.axhline(0.0, color="grey", lw=0.8)
    ax.set(xlabel="environment steps (a multi-policy: all members together)", ylabel="T-Delta-M (%)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.suptitle(
        "Chapter 4 learning curves: one fall per pose from fixed starts (open circles: the test falls)", fontsize=10
    )
    return fig
