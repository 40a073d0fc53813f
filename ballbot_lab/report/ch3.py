"""Tables 3.5-3.12 (thesis section 3.3) in the thesis layout, from measured results.

Pure functions: the caller queries the database and hands over one row per (method, train, test);
nothing here opens a session.

Layout: one row per method, first "Free Fall", then the methods in the thesis' order, then our extra
methods. Each metric cell holds the value in the thesis' style followed by the reduction against the
free fall, "5.62e3 N (30.06%)": the thesis prints the reduction under each value, and one cell per
pair keeps the table rectangular in every format of `format.render` (terminal, Markdown, LaTeX, CSV).
"""

from __future__ import annotations

import math

import numpy as np
import pandas as pd

from ballbot_lab.errors import UserError, closest
from ballbot_lab.report import thesis
from ballbot_lab.report.format import newtons
from ballbot_lab.report.metrics import HEADERS, METRICS, reduction

METHODS = ("Baseline", "Momentum-Based", "Mean-Based", "Dense", "Policy 25 Hz", "Policy 12.5 Hz")
"""The thesis' methods, in the row order of Tables 3.5-3.12."""

EXTRA_METHODS = ("Scripted reflex",)
"""Ours, not in the thesis: shown after the thesis' methods, labelled as extras."""

EXTRA_DESCRIPTIONS = {
    "Scripted reflex": "a hand-made arm swing (no learning)",
}

TABLE_IDS = tuple(thesis.CH3_TABLES)
"""("3.5", ..., "3.12")."""

FREE_FALL = "Free Fall"
THESIS_EPISODES = 10
"""Test episodes per setting in the thesis (section 3.3)."""

RESULT_COLUMNS = ("method", "train", "test", "episodes", *METRICS,
                  *(f"free_{m}" for m in METRICS), "free_episodes")
"""The columns `ch3_table` reads from `results`."""


def table_train_test(table_id: str) -> tuple[str, str]:
    """The (train, test) arm configurations of a table: ("along", "along") for "3.5",
    ("mixed", "both_bent") for "3.12"."""
    if table_id not in thesis.CH3_TABLES:
        raise UserError(f"unknown table {table_id!r}; choose one of {', '.join(TABLE_IDS)}"
                        f"{closest(table_id, TABLE_IDS)}")
    t = thesis.CH3_TABLES[table_id]
    return t["train"], t["test"]


def ch3_table(table_id: str, results: pd.DataFrame, *, paper: bool,
              sweep_hint: str) -> tuple[str, pd.DataFrame, list[str]]:
    """Table `table_id` ("3.5" ... "3.12") from `results` (columns `RESULT_COLUMNS`, one row per
    (method, train, test); rows of other train/test pairs are ignored).

    Returns (title, frame, notes). Methods without a row show "-" everywhere and a note names
    `sweep_hint`, the sweep that measures them. With `paper`, each of our thesis rows is followed by
    the thesis' own row, labelled "<method> (thesis)".
    """
    train, test = table_train_test(table_id)
    rows = _select(results, train, test)
    title = f"Table {table_id}: {thesis.CH3_CAPTIONS[table_id].rstrip('.')}"
    notes = [f"Train: {train}; test: {test}. Cells: value (reduction P = (free - policy) / free x 100, "
             "thesis eq. 3.11); a negative P means more force than the free fall."]

    others = [m for m in rows if m not in METHODS and m not in EXTRA_METHODS]
    order = [m for m in (*METHODS, *EXTRA_METHODS, *others) if m in rows]
    free, free_episodes, free_note = _free_fall(rows, order)
    if free_note:
        notes.append(free_note)

    published = thesis.CH3_TABLES[table_id]["rows"]
    records = [_record(FREE_FALL, free_episodes, free, None)]
    if paper:
        records.append(_thesis_record(FREE_FALL, published[FREE_FALL]))
    missing = []
    for method in METHODS:
        if method in rows:
            row = rows[method]
            records.append(_record(method, row["episodes"], _metrics(row, ""), _own_free(row) or free))
        else:
            missing.append(method)
            records.append(_record(method, None, None, None))
        if paper:
            records.append(_thesis_record(method, published[method]))
    for method in (m for m in (*EXTRA_METHODS, *others) if m in rows):
        row = rows[method]
        records.append(_record(f"{method} (extra)", row["episodes"], _metrics(row, ""), _own_free(row) or free))
        what = EXTRA_DESCRIPTIONS.get(method, "a method of ours")
        notes.append(f"{method} (extra): not in the thesis; {what}.")

    if missing:
        notes.append(f"Missing rows ({', '.join(missing)}): no results for train={train}, test={test}; "
                     f"run `ballbot-lab sweep {sweep_hint}`.")
    if free is None and rows:
        notes.append(f"No free fall measured for test={test}: reductions not computed; "
                     f"run `ballbot-lab sweep {sweep_hint}`.")
    counts = sorted({int(rows[m]["episodes"]) for m in order})
    if counts and counts != [THESIS_EPISODES]:
        notes.append(f"Test episodes per row: {', '.join(map(str, counts))} (the thesis uses {THESIS_EPISODES}).")
    if paper:
        notes.append(f'Rows marked "(thesis)": Table {table_id} as printed in the thesis '
                     f"({THESIS_EPISODES} test episodes each).")
    return title, pd.DataFrame.from_records(records, columns=_columns()), notes


def _columns() -> list[str]:
    return ["Method", "Episodes", *(HEADERS[m] for m in METRICS)]


def _select(results: pd.DataFrame, train: str, test: str) -> dict[str, pd.Series]:
    """The rows for (train, test), keyed by method."""
    if results.empty and not set(RESULT_COLUMNS) <= set(results.columns):
        return {}
    absent = [c for c in RESULT_COLUMNS if c not in results.columns]
    if absent:
        raise ValueError(f"results lack the columns {', '.join(absent)}")
    sel = results[(results["train"] == train) & (results["test"] == test)]
    twice = sorted(set(sel["method"][sel["method"].duplicated()]))
    if twice:
        raise ValueError(f"results hold several rows for train={train}, test={test} and method(s) "
                         f"{', '.join(twice)}; expected one per (method, train, test)")
    return {str(r["method"]): r for _, r in sel.iterrows()}


def _metrics(row: pd.Series, prefix: str) -> tuple[float, ...]:
    return tuple(float(row[f"{prefix}{m}"]) for m in METRICS)


def _own_free(row: pd.Series) -> tuple[float, ...] | None:
    """The free fall stored with this row (same seeds), if all five metrics are there."""
    free = _metrics(row, "free_")
    return None if any(math.isnan(v) for v in free) else free


def _free_fall(rows: dict[str, pd.Series], order: list[str]) -> tuple[tuple[float, ...] | None, object, str | None]:
    """(values, episodes, note) of the Free Fall row from the free-fall columns of the method rows."""
    carried = [(m, _own_free(rows[m]), rows[m]["free_episodes"]) for m in order]
    carried = [(m, f, e) for m, f, e in carried if f is not None]
    if not carried:
        return None, None, None
    names = [m for m, _, _ in carried]
    values = np.array([f for _, f, _ in carried])
    episodes = sorted({int(e) for _, _, e in carried if not pd.isna(e)})
    if len(carried) == 1 or (np.allclose(values, values[0], rtol=1e-9, atol=0.0) and len(episodes) <= 1):
        same = f" (the same in all {len(carried)} rows)" if len(carried) > 1 else ""
        return tuple(values[0]), episodes[0] if episodes else None, \
            f"Free Fall: measured on the seeds of the {names[0]} row{same}."
    shown = episodes[0] if len(episodes) == 1 else (f"{episodes[0]}-{episodes[-1]}" if episodes else None)
    return tuple(values.mean(axis=0)), shown, (
        f"Free Fall: the free-fall values stored with the rows {', '.join(names)} differ; the Free Fall row "
        f"shows their mean, and each reduction uses the free fall stored with its own row.")


def _record(label: str, episodes: object, values: tuple[float, ...] | None,
            free: tuple[float, ...] | None) -> dict[str, str]:
    record = {"Method": label, "Episodes": _count(episodes)}
    for j, m in enumerate(METRICS):
        record[HEADERS[m]] = "-" if values is None else _cell(values[j], None if free is None else free[j])
    return record


def _count(episodes: object) -> str:
    if isinstance(episodes, str):
        return episodes
    return "-" if episodes is None or pd.isna(episodes) else str(int(episodes))


def _thesis_record(label: str, row: dict) -> dict[str, str]:
    record = {"Method": f"{label} (thesis)", "Episodes": str(THESIS_EPISODES)}
    reductions = row["reductions"]
    for j, m in enumerate(METRICS):
        cell = newtons(row["values"][j])
        record[HEADERS[m]] = cell if reductions is None else f"{cell} ({reductions[j]:.2f}%)"
    return record


def _cell(value: float, free: float | None) -> str:
    """"5.62e3 N (30.06%)"; only the value where no free fall is known; "-" where nothing was measured."""
    if value is None or math.isnan(value):
        return "-"
    if free is None or math.isnan(free) or free == 0:
        return newtons(value)
    return f"{newtons(value)} ({reduction(free, value):.2f}%)"
