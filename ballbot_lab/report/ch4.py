"""Tables 4.3 (cluster-size study) and 4.4 (the four methods): store -> DataFrame -> table.

`ch4_results` reads the summaries of finished `ch4_policy` runs (`poses/job.py`) on the default
pose grid (`Ch4PolicySpec.grid`; runs of another grid test other poses and are left out, counted in
the frame's `attrs["other_grid"]`); `ch4_table` lays them out as the thesis does. All values are
stored as fractions (eq. 4.7); the tables print T-Delta-M and TS in percent and the success /
failure means and stds as fractions (Table 4.4's units; Table 4.3 prints some columns in other
units, its thesis rows are converted).
"""

from __future__ import annotations

import numpy as np
import pandas as pd
from sqlalchemy.orm import Session

from ballbot_lab.core import thesis
from ballbot_lab.core.errors import UserError
from ballbot_lab.experiments import stored_spec
from ballbot_lab.poses.spec import Ch4PolicySpec
from ballbot_lab.report.settings import flat_specs, one_training, settings_labels
from ballbot_lab.report.stats import mean_interval
from ballbot_lab.store import results as store_results
from ballbot_lab.store import runs as store_runs

TABLE_IDS = ("4.3", "4.4")
SIZE_ROWS = {"Large": "k4", "Medium": "k12", "Small": "k52"}
"""Table 4.3 rows and the clustering each comes from (k = 4, 12, 52)."""
METHOD_ROWS = {
    "multi": "Multi-policy with clustering",
    "cluster_obs": "Single-policy with cluster information",
    "single": "Single-policy w/o clustering information",
    "curriculum": "Curriculum learning",
}
"""Table 4.4 rows by `Ch4PolicySpec.method`, in the thesis' order."""
METHOD_CLUSTERING = "k12"
"""Table 4.4 is on the 12-cluster configuration."""
SUMMARY = ("t_delta_m", "ts", "s_delta_m", "s_delta_std", "f_delta_m", "f_delta_std", "poses")
RESULT_COLUMNS = (
    *("row", "run_id", "method", "clustering", "eval_episodes", "seeds", *SUMMARY),
    *("t_delta_m_lo", "t_delta_m_hi", "ts_lo", "ts_hi"),
)
"""`run_id`: the most recently finished of the row's runs; `poses`: those measured in every seed;
`*_lo`, `*_hi`: the 95 % bootstrap interval (fractions, NaN with fewer than two poses)."""
_NOT_TRAINING = ("seed", "ppo.save_interval", "eval_episodes")
"""Spec fields that do not make a run a different training (`report.settings`): the seed, how often
it saved checkpoints and how many test falls per pose it ran (`eval_seed`, which draws the starts,
does: a pose is compared across seeds from the same starts)."""
THESIS_EPISODES = 20


def row_of(table_id: str, spec: Ch4PolicySpec) -> str | None:
    """The row of `table_id` a run fills, or None."""
    subset = bool(spec.clusters or spec.top_clusters)
    if table_id == "4.3":
        if spec.method != "multi" or not subset:
            return None
        return next((row for row, name in SIZE_ROWS.items() if name == spec.clustering), None)
    if table_id == "4.4":
        return None if subset or spec.clustering != METHOD_CLUSTERING else METHOD_ROWS[spec.method]
    raise UserError(f"unknown chapter 4 table {table_id!r}; choose one of {', '.join(TABLE_IDS)}")


def ch4_results(session: Session, table_id: str, sweep: str | None = None) -> pd.DataFrame:
    """One row per table row with results (columns `RESULT_COLUMNS`), from the finished runs on the
    default pose grid that fill it (of `sweep`, if given): of one training (`settings.one_training`),
    the latest run of each training seed. T-Delta-M and TS are means over seeds of each seed's mean
    over the poses measured in every seed, with 95 % bootstrap intervals over seeds and poses
    (`stats.mean_interval`); the success / failure means and stds are means over seeds of each
    run's. `attrs["other_grid"]` counts the finished runs that would fill a row but are on another
    grid, `attrs["notes"]` says what else was left out."""
    runs = store_runs.list_runs(session, sweep=sweep, status="done", kind=Ch4PolicySpec.kind)
    specs = {r.id: stored_spec(Ch4PolicySpec.kind, r.spec["spec"]) for r in runs}
    filling = [(r, row) for r in runs if (row := row_of(table_id, specs[r.id])) is not None]
    found = [(r, row) for r, row in filling if specs[r.id].grid == Ch4PolicySpec.grid]
    ids = [r.id for r, _ in found]
    summaries, poses = (store_results.metrics_of_runs(session, ids, prefix=p) for p in ("summary/", "pose/"))
    by_row: dict[str, list[store_runs.RunRecord]] = {}
    for r, row in found:
        by_row.setdefault(row, []).append(r)
    rows, notes = [], []
    for row, row_runs in by_row.items():
        counted, note = _one_training(row_runs, specs, row)
        notes += note
        latest: dict[int, tuple[Ch4PolicySpec, dict[str, float]]] = {}
        last = ""
        for r in sorted(counted, key=lambda r: r.finished):
            values = {key: value for key, _, value in summaries[r.id] + poses[r.id]}
            if "summary/t_delta_m" in values:
                latest[specs[r.id].seed], last = (specs[r.id], values), r.id  # later runs replace earlier ones
        if latest:
            rows.append(_row(row, list(latest.values()), last))
    frame = pd.DataFrame(rows, columns=list(RESULT_COLUMNS))
    frame.attrs["other_grid"] = len(filling) - len(found)
    frame.attrs["notes"] = notes
    return frame


def _one_training(
    runs: list[store_runs.RunRecord], specs: dict[str, Ch4PolicySpec], row: str
) -> tuple[list[store_runs.RunRecord], list[str]]:
    labels = settings_labels(flat_specs({r.id: specs[r.id] for r in runs}), _NOT_TRAINING)
    seeds = {r.id: specs[r.id].seed for r in runs}
    ids, notes = one_training(labels, seeds, {r.id: r.finished for r in runs}, row)
    return [r for r in runs if r.id in set(ids)], notes


def _row(row: str, seeds: list[tuple[Ch4PolicySpec, dict[str, float]]], run_id: str) -> dict:
    """The result row from the latest run of each seed (its spec and stored metrics)."""
    spec = seeds[0][0]
    per_pose = [_pose_values(values) for _, values in seeds]
    common = sorted(set.intersection(*(set(p) for p in per_pose)))
    out: dict = {
        "row": row,
        "run_id": run_id,
        "method": spec.method,
        "clustering": spec.clustering,
        "eval_episodes": spec.eval_episodes,
        "seeds": len(seeds),
        "poses": len(common),
    }
    for j, name in enumerate(("t_delta_m", "ts")):
        if common:
            interval = mean_interval([[p[i][j] for i in common] for p in per_pose])
            out.update({name: interval.value, f"{name}_lo": interval.lo, f"{name}_hi": interval.hi})
        else:  # runs stored without per-pose rows: the mean of their summaries, no interval
            out[name] = float(np.mean([v.get(f"summary/{name}", np.nan) for _, v in seeds]))
    if not common:
        out["poses"] = int(np.mean([v.get("summary/poses", 0) for _, v in seeds]))
    for name in ("s_delta_m", "s_delta_std", "f_delta_m", "f_delta_std"):
        present = [v[f"summary/{name}"] for _, v in seeds if f"summary/{name}" in v]
        out[name] = float(np.mean(present)) if present else None
    return out


def _pose_values(values: dict[str, float]) -> dict[int, tuple[float, float]]:
    """Pose id -> (Delta-M, success) of the poses a run measured (`poses/job.py` stores both)."""
    found: dict[int, dict[str, float]] = {}
    for key, value in values.items():
        parts = key.split("/")
        if len(parts) == 3 and parts[0] == "pose" and parts[2] in ("delta", "success"):
            found.setdefault(int(parts[1]), {})[parts[2]] = value
    return {p: (v["delta"], v["success"]) for p, v in found.items() if len(v) == 2}


def ch4_table(
    table_id: str, results: pd.DataFrame, *, paper: bool, sweep_hint: str
) -> tuple[str, pd.DataFrame, list[str]]:
    """Table `table_id` ("4.3" or "4.4") from `results` (`ch4_results`' columns). Rows without results
    show "-" and a note names `sweep_hint`; with `paper` each row is followed by the thesis' own."""
    if table_id not in TABLE_IDS:
        raise UserError(f"unknown chapter 4 table {table_id!r}; choose one of {', '.join(TABLE_IDS)}")
    labels = list(SIZE_ROWS) if table_id == "4.3" else list(METHOD_ROWS.values())
    first = "Cluster size" if table_id == "4.3" else "Method"
    columns = [first, "T-Delta-M (%)", "TS (%)", "Success (s-Delta-M +- std)", "Failure (f-Delta-M +- std)", "Poses"]
    title = f"Table {table_id}: {thesis.CH4_CAPTIONS[table_id].split('. ')[0].rstrip('.')}"
    by_row = {r["row"]: r for r in results.to_dict("records")} if len(results) else {}
    published = thesis.CH4_TABLES[table_id]
    records, missing = [], []
    for label in labels:
        r = by_row.get(label)
        if r is None:
            missing.append(label)
            records.append([label, "-", "-", "-", "-", "-"])
        else:
            records.append(
                [
                    label,
                    _pct(r["t_delta_m"]) + _bounds(r.get("t_delta_m_lo"), r.get("t_delta_m_hi")),
                    _pct(r["ts"], sign=False) + _bounds(r.get("ts_lo"), r.get("ts_hi"), sign=False),
                    _pm(r["s_delta_m"], r["s_delta_std"]),
                    _pm(r["f_delta_m"], r["f_delta_std"]),
                    str(int(r["poses"])) + (f" x {_seeds(r)}" if _seeds(r) > 1 else ""),
                ]
            )
        if paper:
            records.append(_thesis_record(label, published))
    notes = [
        (
            "Delta-M = (free - policy) / free per pose (eq. 4.7), from the mean over its test falls of the "
            "largest floor F_z (Mcf, eq. 4.6); success: policy below free fall. T-Delta-M and TS in percent, "
            "success / failure mean +- std (population) as fractions. [lo, hi]: 95 % bootstrap interval over "
            "training seeds and poses (the same poses in every seed); Poses: poses x training seeds. Means over "
            "seeds of each seed's value."
        ),
        *results.attrs.get("notes", []),
    ]
    if table_id == "4.3":
        notes.append("Large / Medium / Small: multi-policy on the highest-force clusters of k4 / k12 / k52.")
    if missing:
        notes.append(
            f"Missing rows ({', '.join(missing)}): run `ballbot-lab sweep {sweep_hint}`"
            + (
                " (after `ballbot-lab cluster --k 4`, `--k 12`, `--k 52`)."
                if table_id == "4.3"
                else " (after `ballbot-lab cluster --k 12`)."
            )
        )
    other = int(results.attrs.get("other_grid", 0))
    if other:
        notes.append(
            f"Left out: {other} finished run(s) on another pose grid than {Ch4PolicySpec.grid!r} (docs/ch4.md); "
            "a table holds one grid's poses."
        )
    counts = sorted({int(r["eval_episodes"]) for r in by_row.values()})
    if counts and counts != [THESIS_EPISODES]:
        notes.append(f"Test falls per pose: {', '.join(map(str, counts))} (the thesis uses {THESIS_EPISODES}).")
    if paper:
        notes.append(
            f'Rows marked "(thesis)": Table {table_id} as printed, brought to the units above'
            + (" (Table 4.3 prints TS and the stds as fractions, the means in percent)." if table_id == "4.3" else ".")
        )
    return title, pd.DataFrame(records, columns=columns), notes


def _thesis_record(label: str, published: dict) -> list[str]:
    values = published["rows"][label]
    as_fraction = [
        None if v is None else (v / 100 if unit == "percent" else v)
        for v, unit in zip(values, published["units"], strict=True)
    ]
    t, ts, s, s_std, f, f_std = as_fraction
    return [f"{label} (thesis)", _pct(t), _pct(ts, sign=False), _pm(s, s_std), _pm(f, f_std), "-"]


def _bounds(lo: float | None, hi: float | None, sign: bool = True) -> str:
    """ " [lo, hi]" in percent, or "" where there is no interval (fewer than two poses)."""
    if lo is None or hi is None or pd.isna(lo) or pd.isna(hi):
        return ""
    return f" [{_pct(lo, sign)}, {_pct(hi, sign)}]"


def _seeds(r: dict) -> int:
    return 1 if r.get("seeds") is None or pd.isna(r["seeds"]) else int(r["seeds"])


def _pct(value: float | None, sign: bool = True) -> str:
    return "-" if value is None or pd.isna(value) else f"{float(value) * 100:{'+' if sign else ''}.2f}"


def _pm(mean: float | None, std: float | None) -> str:
    if mean is None or pd.isna(mean):
        return "-"
    return f"{float(mean):.2f}" + ("" if std is None or pd.isna(std) else f" +- {float(std):.4f}")
