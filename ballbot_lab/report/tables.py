"""Thesis tables as pure functions: database session -> DataFrame + title + notes.

Every number comes from the stored episodes; nothing is taken from a sweep's memory.
"""

from __future__ import annotations

from dataclasses import dataclass

import pandas as pd
from sqlalchemy.orm import Session

from ballbot_lab.errors import UserError, closest
from ballbot_lab.report import thesis
from ballbot_lab.report.balance import BALANCE_SWEEP, balance_results, balance_table
from ballbot_lab.report.balance import TABLE_ID as BALANCE_TABLE
from ballbot_lab.report.ch3 import TABLE_IDS, ch3_table, table_train_test
from ballbot_lab.report.ch3_data import ch3_results
from ballbot_lab.report.ch4 import TABLE_IDS as CH4_TABLE_IDS
from ballbot_lab.report.ch4 import ch4_results, ch4_table
from ballbot_lab.report.format import newtons
from ballbot_lab.report.metrics import HEADERS, METRICS, five_metrics
from ballbot_lab.spec import ARM_CONFIGURATIONS
from ballbot_lab.store import repo

FREEFALL_SWEEP = "sweeps/freefall.toml"
CH3_SWEEP = "sweeps/ch3-quick.toml"
CH4_SWEEP = "sweeps/ch4-quick.toml"
TABLES = ("freefall", *TABLE_IDS, *CH4_TABLE_IDS, BALANCE_TABLE)


@dataclass(frozen=True)
class Report:
    title: str
    frame: pd.DataFrame
    notes: list[str]


def build_table(s: Session, name: str, *, sweep: str | None = None, paper: bool = False) -> Report:
    """The table `name` (see TABLES) from the database behind `s`."""
    if name not in TABLES:
        raise UserError(f"unknown table {name!r}; choose one of {', '.join(TABLES)}{closest(name, TABLES)}")
    if name == "freefall":
        return freefall_table(s, sweep=sweep, paper=paper)
    if name == BALANCE_TABLE:
        return Report(*balance_table(balance_results(s, sweep), paper=paper, sweep_hint=BALANCE_SWEEP))
    if name in CH4_TABLE_IDS:
        title, frame, notes = ch4_table(name, ch4_results(s, name, sweep), paper=paper, sweep_hint=CH4_SWEEP)
        return Report(title, frame, notes)
    train, test = table_train_test(name)
    title, frame, notes = ch3_table(name, ch3_results(s, train, test, sweep), paper=paper, sweep_hint=CH3_SWEEP)
    return Report(title, frame, notes)


def freefall_table(s: Session, *, sweep: str | None = None, paper: bool = False) -> Report:
    """The "Free Fall" rows of Tables 3.5-3.8: per arm configuration (and simulator rate) the five
    metrics over every stored, unflagged free-fall episode."""
    runs = repo.list_runs(s, sweep=sweep, status="done", kind="freefall")
    episodes = repo.freefall_episodes(s, [r.id for r in runs])
    groups: dict[tuple, dict] = {}
    for r in runs:
        spec = r.spec["spec"]
        key = (spec["arms"], spec["sim"]["sim_hz"], spec["count_ball"])
        g = groups.setdefault(key, {"runs": 0, "rows": []})
        g["runs"] += 1
        g["rows"] += episodes.get(r.id, [])
    records, notes = [], []
    flagged_total = 0
    for arms in ARM_CONFIGURATIONS:
        keys = sorted(k for k in groups if k[0] == arms)
        if not keys:
            records.append(_row(arms, None, None, None, {}))
            notes.append(f"- {arms}: no free-fall runs stored; run `ballbot-lab sweep {FREEFALL_SWEEP}`")
        for key in keys:
            rows = groups[key]["rows"]
            good = [e for e in rows if not e.flagged]
            flagged_total += len(rows) - len(good)
            values = five_metrics([e.max_force_norm for e in good], [e.max_fz for e in good]) if good else {}
            records.append(_row(arms, key[1], len(good), key[2], values))
        if paper:
            records.append(_row(f"{arms} (thesis Table {thesis.FREE_FALL_TABLES[arms]})", None, None, None,
                                dict(zip(METRICS, thesis.FREE_FALL[arms]))))
    counted = {k[2] for k in groups}
    notes.insert(0, "Ball floor contact: " + (
        "counted in the metrics" if counted == {True} else "excluded from the metrics (it carries the weight)"
        if counted <= {False} else "counted in some rows (see 'Ball counted')"))
    if flagged_total:
        notes.append(f"{flagged_total} flagged episodes (NaN or MuJoCo warnings) left out.")
    title = "Free Fall: contact-force quantities per arm configuration (thesis Tables 3.5-3.8)"
    return Report(title, pd.DataFrame.from_records(records), notes)


def _row(arms: str, sim_hz: float | None, episodes: int | None, count_ball: bool | None,
         values: dict[str, float]) -> dict:
    row = {
        "Arms": arms,
        "Sim Hz": "-" if sim_hz is None else f"{sim_hz:g}",
        "Episodes": "-" if episodes is None else episodes,
        "Ball counted": "-" if count_ball is None else ("yes" if count_ball else "no"),
    }
    for m in METRICS:
        row[HEADERS[m]] = newtons(values.get(m))
    return row
