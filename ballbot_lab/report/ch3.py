"""Tables 3.5-3.12 (thesis section 3.3) in the thesis layout, from measured results.

Pure functions: the caller queries the database and hands over one row per (method, train, test);
nothing here opens a session.

Layout: one row per method, first "Free Fall", then the methods in the thesis' order, then our extra
methods. Each metric cell holds the value in the thesis' style followed by the reduction against the
free fall and its 95 % bootstrap interval, "5.62e3 N (30.1 % [22.0, 37.5])": the thesis prints the
reduction under each value, and one cell per pair keeps the table rectangular in the terminal,
Markdown and LaTeX. CSV gets `Report.numbers` instead: one numeric column per quantity.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pandas as pd

from ballbot_lab.core import thesis
from ballbot_lab.core.errors import UserError, closest
from ballbot_lab.humanoid.metrics import HEADERS, METRICS
from ballbot_lab.report.format import Report, newtons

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

METRIC_COLUMNS = tuple(c for m in METRICS for c in (m, f"{m}_lo", f"{m}_hi", f"red_{m}", f"red_{m}_lo", f"red_{m}_hi"))
"""Per metric: the value and the reduction P in percent, each with its 95 % interval [lo, hi]."""

RESULT_COLUMNS = (
    "method",
    "train",
    "test",
    "physics",
    "seeds",
    "falls",
    "episodes",
    *METRIC_COLUMNS,
    *(f"free_{m}" for m in METRICS),
    "free_episodes",
)
"""The columns `ch3_table` reads from `results` (`ch3_data.ch3_results` documents them)."""

NUMBER_COLUMNS = ("method", "source", "falls", "seeds", "physics", *METRIC_COLUMNS)
"""The columns of `Report.numbers` (the CSV): one row per table row; `source` is "ours" or "thesis";
the Free Fall row has values only; NaN (an empty CSV field) where nothing was measured."""

INTERVAL = "95 % bootstrap interval over falls (and training seeds)"


def table_train_test(table_id: str) -> tuple[str, str]:
    """The (train, test) arm configurations of a table: ("along", "along") for "3.5",
    ("mixed", "both_bent") for "3.12"."""
    if table_id not in thesis.CH3_TABLES:
        raise UserError(
            f"unknown table {table_id!r}; choose one of {', '.join(TABLE_IDS)}{closest(table_id, TABLE_IDS)}"
        )
    t = thesis.CH3_TABLES[table_id]
    return t["train"], t["test"]


def one_physics(results: pd.DataFrame) -> str | None:
    """The physics id all rows of `results` share (None without rows); a UserError where they come
    from several physics, whose falls differ, so that their reductions do not compare."""
    if "physics" not in results.columns:
        return None
    ids = sorted({str(p) for p in results["physics"].dropna()})
    if len(ids) > 1:
        raise UserError(
            f"the results come from {len(ids)} physics ({', '.join(ids)}); a table compares "
            f"methods on one physics: pick one, e.g. with --physics {ids[0]}"
        )
    return ids[0] if ids else None


def ch3_table(table_id: str, results: pd.DataFrame, *, paper: bool, sweep_hint: str) -> Report:
    """Table `table_id` ("3.5" ... "3.12") from `results` (columns `RESULT_COLUMNS`, one row per
    (method, train, test), all of one physics (`one_physics`); rows of other train/test pairs are
    ignored).

    Returns the Report: text cells, the same rows as numbers (`NUMBER_COLUMNS`, for CSV), notes.
    Methods without a row show "-" everywhere and a note names `sweep_hint`, the sweep that measures
    them. With `paper`, each of our thesis rows is followed by the thesis' own row, labelled
    "<method> (thesis)".
    """
    train, test = table_train_test(table_id)
    physics = one_physics(results)
    rows = _select(results, train, test)
    title = f"Table {table_id}: {thesis.CH3_CAPTIONS[table_id].rstrip('.')}"
    notes = [
        f"Train: {train}; test: {test}. Cells: value (P % [lo, hi]): P = (free - policy) / free x 100 "
        f"(thesis eq. 3.11), negative where the policy meets more force than the free fall; [lo, hi] its "
        f"{INTERVAL}. Values and P are means over training seeds; Episodes: test falls x training seeds, "
        "each fall paired with the free fall from the same start."
    ]

    others = [m for m in rows if m not in METHODS and m not in EXTRA_METHODS]
    order = [m for m in (*METHODS, *EXTRA_METHODS, *others) if m in rows]
    free, free_episodes, free_note = _free_fall(rows, order)
    if free_note:
        notes.append(free_note)

    published = thesis.CH3_TABLES[table_id]["rows"]
    entries = [_free_entry(free, free_episodes, physics)]
    if paper:
        entries.append(_thesis_entry(FREE_FALL, published[FREE_FALL]))
    missing = []
    for method in METHODS:
        if method in rows:
            entries.append(_measured_entry(method, method, rows[method]))
        else:
            missing.append(method)
            entries.append(_missing_entry(method))
        if paper:
            entries.append(_thesis_entry(method, published[method]))
    for method in (m for m in (*EXTRA_METHODS, *others) if m in rows):
        entries.append(_measured_entry(f"{method} (extra)", method, rows[method]))
        what = EXTRA_DESCRIPTIONS.get(method, "a method of ours")
        notes.append(f"{method} (extra): not in the thesis; {what}.")

    if missing:
        notes.append(
            f"Missing rows ({', '.join(missing)}): no results for train={train}, test={test}; "
            f"run `ballbot-lab sweep {sweep_hint}`."
        )
    if free is None and rows:
        notes.append(
            f"No free fall measured for test={test}: reductions not computed; run `ballbot-lab sweep {sweep_hint}`."
        )
    counts = sorted({int(rows[m]["falls"]) for m in order})
    if counts and counts != [THESIS_EPISODES]:
        notes.append(f"Test falls per row: {', '.join(map(str, counts))} (the thesis uses {THESIS_EPISODES}).")
    if paper:
        notes.append(
            f'Rows marked "(thesis)": Table {table_id} as printed in the thesis ({THESIS_EPISODES} test episodes each).'
        )
    frame = pd.DataFrame.from_records([text for text, _ in entries], columns=_columns())
    numbers = pd.DataFrame.from_records([number for _, number in entries], columns=list(NUMBER_COLUMNS))
    return Report(title, frame, notes, numbers.astype({"falls": "Int64", "seeds": "Int64"}))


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
        raise ValueError(
            f"results hold several rows for train={train}, test={test} and method(s) "
            f"{', '.join(twice)}; expected one per (method, train, test)"
        )
    return {str(r["method"]): r for _, r in sel.iterrows()}


def _own_free(row: pd.Series) -> tuple[float, ...] | None:
    """The free fall stored with this row (the same falls), if all five metrics are there."""
    free = tuple(float(row[f"free_{m}"]) for m in METRICS)
    return None if any(math.isnan(v) for v in free) else free


def _free_fall(
    rows: dict[str, pd.Series], order: list[str]
) -> tuple[tuple[float, ...] | None, int | str | None, str | None]:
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
        return (
            tuple(values[0]),
            episodes[0] if episodes else None,
            f"Free Fall: measured on the falls of the {names[0]} row{same}.",
        )
    shown = episodes[0] if len(episodes) == 1 else (f"{episodes[0]}-{episodes[-1]}" if episodes else None)
    return (
        tuple(values.mean(axis=0)),
        shown,
        (
            f"Free Fall: the free-fall values stored with the rows {', '.join(names)} differ; the Free Fall row "
            f"shows their mean, and each reduction uses the free fall of its own row's falls."
        ),
    )


Entry = tuple[dict[str, str], dict[str, Any]]
"""One table row: (text cells by column of `_columns`, numbers by `NUMBER_COLUMNS`)."""


def _numbers(
    method: str, source: str, falls: object = None, seeds: object = None, physics: object = None, **values: float
) -> dict[str, Any]:
    """A row of `Report.numbers`: NaN for every quantity not given."""
    return {
        "method": method,
        "source": source,
        "falls": falls,
        "seeds": seeds,
        "physics": physics,
        **{c: float(values.get(c, math.nan)) for c in METRIC_COLUMNS},
    }


def _text(label: str, episodes: str, cells: list[str]) -> dict[str, str]:
    return {"Method": label, "Episodes": episodes, **dict(zip((HEADERS[m] for m in METRICS), cells))}


def _measured_entry(label: str, method: str, row: pd.Series) -> Entry:
    number = _numbers(
        method, "ours", int(row["falls"]), int(row["seeds"]), str(row["physics"]), **{c: row[c] for c in METRIC_COLUMNS}
    )
    cells = [_cell(*(number[c] for c in (m, f"red_{m}", f"red_{m}_lo", f"red_{m}_hi"))) for m in METRICS]
    return _text(label, f"{int(row['falls'])} x {int(row['seeds'])}", cells), number


def _missing_entry(method: str) -> Entry:
    return _text(method, "-", ["-"] * len(METRICS)), _numbers(method, "ours")


def _free_entry(values: tuple[float, ...] | None, episodes: int | str | None, physics: str | None) -> Entry:
    falls = episodes if isinstance(episodes, int) else None  # a range "10-20" has no one count
    number = _numbers(FREE_FALL, "ours", falls, None, physics, **dict(zip(METRICS, values or ())))
    return _text(FREE_FALL, _count(episodes), [newtons(number[m]) for m in METRICS]), number


def _thesis_entry(label: str, row: dict) -> Entry:
    """The thesis' row as printed: reductions to two decimals, no interval (the thesis has none)."""
    values = dict(zip(METRICS, row["values"]))
    cells = [newtons(v) for v in row["values"]]
    if row["reductions"] is not None:
        values.update({f"red_{m}": r for m, r in zip(METRICS, row["reductions"])})
        cells = [f"{c} ({r:.2f}%)" for c, r in zip(cells, row["reductions"])]
    return (
        _text(f"{label} (thesis)", str(THESIS_EPISODES), cells),
        _numbers(label, "thesis", THESIS_EPISODES, **values),
    )


def _count(episodes: int | str | None) -> str:
    if isinstance(episodes, str):
        return episodes
    return "-" if episodes is None or pd.isna(episodes) else str(int(episodes))


def _cell(value: float, red: float, lo: float, hi: float) -> str:
    """ "5.62e3 N (30.1 % [22.0, 37.5])": the value, its reduction and the reduction's interval; only
    the value where no reduction is known; "-" where nothing was measured."""
    if math.isnan(value):
        return "-"
    if math.isnan(red):
        return newtons(value)
    interval = "" if math.isnan(lo) or math.isnan(hi) else f" [{lo:.1f}, {hi:.1f}]"
    return f"{newtons(value)} ({red:.1f} %{interval})"
