"""Tables 4.3 (cluster-size study) and 4.4 (the four methods): store -> DataFrame -> table.

`ch4_results` reads the summaries of finished `ch4_policy` runs (`poses/job.py`) on the default
pose grid (`Ch4PolicySpec.grid`; runs of another grid test other poses and are left out, counted in
the frame's `attrs["other_grid"]`); `ch4_table` lays them out as the thesis does. All values are
stored as fractions (eq. 4.7); the tables print T-Delta-M and TS in percent and the success /
failure means and stds as fractions (Table 4.4's units; Table 4.3 prints some columns in other
units, its thesis rows are converted).
"""

from __future__ import annotations

import pandas as pd
from sqlalchemy.orm import Session

from ballbot_lab.core import thesis
from ballbot_lab.core.errors import UserError
from ballbot_lab.experiments import stored_spec
from ballbot_lab.poses.spec import Ch4PolicySpec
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
RESULT_COLUMNS = ("row", "run_id", "method", "clustering", "eval_episodes", *SUMMARY)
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
    """One row per table row with results (columns `RESULT_COLUMNS`): the summary of the latest
    finished run on the default pose grid that fills it (of `sweep`, if given). `attrs["other_grid"]`
    counts the finished runs that would fill a row but are on another grid."""
    rows: dict[str, dict] = {}
    runs = store_runs.list_runs(session, sweep=sweep, status="done", kind=Ch4PolicySpec.kind)
    specs = [(r, stored_spec(Ch4PolicySpec.kind, r.spec["spec"])) for r in runs]
    rows_of = [(r, s, row_of(table_id, s)) for r, s in specs]
    filling = [(r, s, row) for r, s, row in rows_of if row is not None]
    found = [(r, s, row) for r, s, row in filling if s.grid == Ch4PolicySpec.grid]
    metrics = store_results.metrics_of_runs(session, [r.id for r, _, _ in found], prefix="summary/")
    for r, spec, row in found:
        values = {key.removeprefix("summary/"): value for key, _, value in metrics[r.id]}
        if "t_delta_m" not in values:
            continue
        rows[row] = {
            "row": row,
            "run_id": r.id,
            "method": spec.method,
            "clustering": spec.clustering,
            "eval_episodes": spec.eval_episodes,
            **{k: values.get(k) for k in SUMMARY},
        }
    frame = pd.DataFrame(list(rows.values()), columns=list(RESULT_COLUMNS))
    frame.attrs["other_grid"] = len(filling) - len(found)
    return frame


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
                    _pct(r["t_delta_m"]),
                    _pct(r["ts"], sign=False),
                    _pm(r["s_delta_m"], r["s_delta_std"]),
                    _pm(r["f_delta_m"], r["f_delta_std"]),
                    str(int(r["poses"])),
                ]
            )
        if paper:
            records.append(_thesis_record(label, published))
    notes = [
        (
            "Delta-M = (free - policy) / free per pose (eq. 4.7), from the mean over its test falls of the "
            "largest floor F_z (Mcf, eq. 4.6); success: policy below free fall. T-Delta-M and TS in percent, "
            "success / failure mean +- std (population) as fractions."
        )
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


def _pct(value: float | None, sign: bool = True) -> str:
    return "-" if value is None or pd.isna(value) else f"{float(value) * 100:{'+' if sign else ''}.2f}"


def _pm(mean: float | None, std: float | None) -> str:
    if mean is None or pd.isna(mean):
        return "-"
    return f"{float(mean):.2f}" + ("" if std is None or pd.isna(std) else f" +- {float(std):.4f}")
