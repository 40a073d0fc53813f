"""Thesis tables as pure functions: database session -> DataFrame + title + notes.

Every number comes from the stored episodes; nothing is taken from a sweep's memory.
"""

from __future__ import annotations

import dataclasses

import pandas as pd
from sqlalchemy.orm import Session

from ballbot_lab.core import thesis
from ballbot_lab.core.errors import UserError, closest
from ballbot_lab.core.spec import spec_to_dict
from ballbot_lab.experiments import describe_physics, physics_id
from ballbot_lab.falls.spec import FreeFallSpec
from ballbot_lab.humanoid.metrics import HEADERS, METRICS, five_metrics
from ballbot_lab.humanoid.spec import ARM_CONFIGURATIONS
from ballbot_lab.report.balance import BALANCE_SWEEP, balance_results, balance_table
from ballbot_lab.report.balance import TABLE_ID as BALANCE_TABLE
from ballbot_lab.report.calibration import TABLE_ID as CALIBRATION_TABLE
from ballbot_lab.report.calibration import calibration_report
from ballbot_lab.report.ch3 import TABLE_IDS, ch3_table, table_train_test
from ballbot_lab.report.ch3_data import ch3_results
from ballbot_lab.report.ch4 import TABLE_IDS as CH4_TABLE_IDS
from ballbot_lab.report.ch4 import ch4_results, ch4_table
from ballbot_lab.report.format import Report, newtons
from ballbot_lab.store import results as store_results
from ballbot_lab.store import runs as store_runs
from ballbot_lab.store.calibrations import get_calibration, list_calibrations

FREEFALL_SWEEP = "sweeps/freefall.toml"
CH3_SWEEP = "sweeps/ch3-quick.toml"
CH4_SWEEP = "sweeps/ch4-quick.toml"
TABLES = ("freefall", *TABLE_IDS, *CH4_TABLE_IDS, BALANCE_TABLE, CALIBRATION_TABLE)


def build_table(
    s: Session, name: str, *, sweep: str | None = None, paper: bool = False, physics: str | None = None
) -> Report:
    """The table `name` (see TABLES) from the database behind `s`. `physics`: for Tables 3.5-3.12,
    the physics id whose runs to report (default: the most recently finished run's,
    `ch3_data.ch3_results`); the other tables ignore it. The report's label is `name`."""
    check_table(name)
    return dataclasses.replace(_build(s, name, sweep=sweep, paper=paper, physics=physics), label=name)


def _build(s: Session, name: str, *, sweep: str | None, paper: bool, physics: str | None) -> Report:
    if name == "freefall":
        return freefall_table(s, sweep=sweep, paper=paper)
    if name == CALIBRATION_TABLE:
        return calibration_table(s)
    if name == BALANCE_TABLE:
        return Report(*balance_table(balance_results(s, sweep), paper=paper, sweep_hint=BALANCE_SWEEP))
    if name in CH4_TABLE_IDS:
        title, frame, notes = ch4_table(name, ch4_results(s, name, sweep), paper=paper, sweep_hint=CH4_SWEEP)
        return Report(title, frame, notes)
    train, test = table_train_test(name)
    results, found = ch3_results(s, train, test, sweep, physics=physics)
    table = ch3_table(name, results, paper=paper, sweep_hint=CH3_SWEEP)
    return dataclasses.replace(table, notes=[*table.notes, *found])


def check_table(name: str) -> None:
    """Raise the UserError naming the valid tables unless `name` is one of TABLES."""
    if name not in TABLES:
        raise UserError(f"unknown table {name!r}; choose one of {', '.join(TABLES)}{closest(name, TABLES)}")


def calibration_table(s: Session, name: str | None = None) -> Report:
    """The stored calibration `name` (default: the newest) against the thesis, cell by cell."""
    record = get_calibration(s, name) if name else next(iter(list_calibrations(s)), None)
    return Report(*calibration_report(record, name))


def freefall_table(s: Session, *, sweep: str | None = None, paper: bool = False) -> Report:
    """The "Free Fall" rows of Tables 3.5-3.8: per arm configuration and physics (`experiments.physics_id`:
    rate, contact, fall start) the five metrics over every stored, unflagged free-fall episode; rows of
    different physics are never pooled."""
    runs = store_runs.list_runs(s, sweep=sweep, status="done", kind="freefall")
    episodes = store_results.freefall_episodes(s, [r.id for r in runs])
    groups: dict[tuple, dict] = {}
    described: dict[str, str] = {}
    for r in runs:
        spec = r.spec["spec"]
        physics = physics_id(r.kind, spec)
        described[physics] = describe_physics(r.kind, spec)
        key = (spec["arms"], physics, spec["count_ball"])
        g = groups.setdefault(key, {"runs": 0, "rows": []})
        g["runs"] += 1
        g["rows"] += episodes.get(r.id, [])
    default = physics_id(FreeFallSpec.kind, spec_to_dict(FreeFallSpec()))
    records, notes = [], []
    flagged_total = 0
    for arms in ARM_CONFIGURATIONS:
        keys = sorted((k for k in groups if k[0] == arms), key=lambda k: (k[1] != default, k[1], k[2]))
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
            records.append(
                _row(
                    f"{arms} (thesis Table {thesis.FREE_FALL_TABLES[arms]})",
                    None,
                    None,
                    None,
                    dict(zip(METRICS, thesis.FREE_FALL[arms])),
                )
            )
    counted = {k[2] for k in groups}
    notes.insert(
        0,
        "Ball floor contact: "
        + (
            "counted in the metrics"
            if counted == {True}
            else "excluded from the metrics (it carries the weight)"
            if counted <= {False}
            else "counted in some rows (see 'Ball counted')"
        ),
    )
    for pid in sorted(described, key=lambda p: (p != default, p)):
        notes.append(f"Physics {pid}{' (the default specs)' if pid == default else ''}: {described[pid]}.")
    if flagged_total:
        notes.append(f"{flagged_total} flagged episodes (NaN or MuJoCo warnings) left out.")
    title = "Free Fall: contact-force quantities per arm configuration (thesis Tables 3.5-3.8)"
    return Report(title, pd.DataFrame.from_records(records), notes)


def _row(
    arms: str, physics: str | None, episodes: int | None, count_ball: bool | None, values: dict[str, float]
) -> dict:
    row = {
        "Arms": arms,
        "Physics": "-" if physics is None else physics,
        "Episodes": "-" if episodes is None else episodes,
        "Ball counted": "-" if count_ball is None else ("yes" if count_ball else "no"),
    }
    for m in METRICS:
        row[HEADERS[m]] = newtons(values.get(m))
    return row
