"""Every stored measurement as one tidy table, for analysis outside this tool (`ballbot-lab export`).

One row per (run, metric key, step) of every finished run: the `metrics` table, and for free-fall
runs their unflagged episodes (`freefall_episodes`, as the `episode/...` keys of
`metric_keys.EPISODE_KEYS`). Each row carries the run's factors, read from its stored spec, and the
key's unit (`metric_keys`, documented in docs/metrics.md):

- `run`, `kind`, `sweep` (the run's sweeps, comma-separated), `method` (the table row it fills:
  "Policy 12.5 Hz", "Free Fall", a chapter 4 method, "PPO" / "LQR (planar design)"), `arms` (the
  training configuration), `paradigm` (chapter 5 model), `clustering` (chapter 4), `seed`;
- `sim_hz`, `control_hz` (the spec's rates), `physics_hz` (the MuJoCo step: the physics section's
  rate; chapter 5 steps MuJoCo at `sim_hz`), `physics` (`experiments.physics_id`, chapters 3-4);
- `engine` (what stepped the physics, from `sim.engine`: `mujoco.batch`, C MuJoCo on the CPU in
  float64, or `mujoco_warp`, MuJoCo Warp in float32) and `mujoco` (the MuJoCo version the run
  recorded);
- `started_at`, `ended_at`: UTC, with their offset (a stored value without a zone is UTC);
- `key`, `unit`, `step`, `value` (NaN where a simulation diverged).
"""

from __future__ import annotations

import importlib.util
import os
from collections.abc import Sequence
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import pandas as pd
from sqlalchemy.orm import Session

from ballbot_lab.core.errors import UserError
from ballbot_lab.core.results import EpisodeRow
from ballbot_lab.experiments import ENGINE_COLUMN, EXPERIMENTS, experiment, physics_id, stored_spec
from ballbot_lab.report.balance import CONTROLLER_LABELS
from ballbot_lab.report.ch3 import FREE_FALL
from ballbot_lab.report.metric_keys import unit_of
from ballbot_lab.store import results as store_results
from ballbot_lab.store import runs as store_runs

EXPORT_FORMATS = ("csv", "parquet")
FACTORS = (
    "run",
    "kind",
    "sweep",
    "method",
    "arms",
    "paradigm",
    "clustering",
    "seed",
    "sim_hz",
    "control_hz",
    "physics_hz",
    "physics",
    "engine",
    "mujoco",
    "started_at",
    "ended_at",
)
COLUMNS = (*FACTORS, "key", "unit", "step", "value")
_TEXT = ("run", "kind", "sweep", "method", "arms", "paradigm", "clustering", "physics", "engine", "mujoco")
ENGINE = "mujoco.batch"
"""The engine of a run whose spec names none (chapter 4 clusterings step nothing themselves)."""
DEFAULT_PARQUET = Path("export.parquet")

# The free-fall episode columns exported, as `episode/<column>` (metric_keys.EPISODE_KEYS).
_EPISODE_COLUMNS = (
    "max_fz",
    "max_force_norm",
    "max_fz_time",
    "max_fz_body_id",
    "impact_time",
    "max_joint_yank",
    "max_momentum_change",
    "ball_max_fz",
    "duration",
    "on_ground",
)


def check_export(fmt: str, kind: str | None) -> None:
    """Raise the UserError for a format or kind that is not one, or Parquet without pyarrow."""
    if fmt not in EXPORT_FORMATS:
        raise UserError(f"--format {fmt!r}: choose one of {', '.join(EXPORT_FORMATS)}")
    if kind is not None:
        experiment(kind)
    if fmt == "parquet" and importlib.util.find_spec("pyarrow") is None:
        raise UserError("--format parquet needs pyarrow: pip install 'ballbot-lab[parquet]'")


def export_frame(s: Session, *, sweep: str | None = None, kind: str | None = None) -> pd.DataFrame:
    """The tidy table (columns `COLUMNS`) of the finished runs, optionally of one sweep and kind;
    a UserError when there is nothing to export (or the sweep or kind does not exist)."""
    if kind is not None:
        experiment(kind)
    runs = store_runs.list_runs(s, sweep=sweep, status="done", kind=kind)
    metrics = store_results.metrics_of_runs(s, [r.id for r in runs])
    episodes = store_results.freefall_episodes(s, [r.id for r in runs if r.kind == "freefall"])
    units: dict[str, str] = {}
    records: list[tuple[Any, ...]] = []
    for r in runs:
        factors = run_factors(r)
        for key, step, value in metrics[r.id] + _episode_rows(episodes.get(r.id, [])):
            if key not in units:
                units[key] = unit_of(key)
            records.append((*factors.values(), key, units[key], step, value))
    if not records:
        where = "".join((f" of kind {kind}" if kind else "", f" in sweep {sweep!r}" if sweep else ""))
        raise UserError(f"nothing to export: no finished run{where} has results stored")
    frame = pd.DataFrame.from_records(records, columns=list(COLUMNS))
    for column in ("started_at", "ended_at"):
        frame[column] = pd.to_datetime(frame[column], utc=True)
    for column in (*_TEXT, "key", "unit"):
        frame[column] = frame[column].astype("string")  # one string type, also where all are missing
    frame["seed"] = frame["seed"].astype("Int64")
    frame["step"] = frame["step"].astype("int64")
    for column in ("sim_hz", "control_hz", "physics_hz", "value"):
        frame[column] = frame[column].astype("float64")
    return frame


def run_factors(record: store_runs.RunRecord) -> dict[str, Any]:
    """The factor columns (`FACTORS`) of one stored run, from its spec and versions."""
    data = record.spec["spec"]
    spec = stored_spec(record.kind, data)
    sim = getattr(spec, "sim", None)
    physics = getattr(spec, "physics", None)
    return {
        "run": record.id,
        "kind": record.kind,
        "sweep": ",".join(record.sweeps),
        "method": _method(record.kind, spec),
        "arms": getattr(spec, "arms", None),
        "paradigm": getattr(spec, "paradigm", None),
        "clustering": getattr(spec, "clustering", None),
        "seed": getattr(spec, "seed", None),
        "sim_hz": None if sim is None else sim.sim_hz,
        "control_hz": None if sim is None else sim.control_hz,
        "physics_hz": physics.hz if physics is not None else (None if sim is None else sim.sim_hz),
        "physics": physics_id(record.kind, data) if EXPERIMENTS[record.kind].humanoid else None,
        "engine": ENGINE_COLUMN.get(getattr(sim, "engine", "mujoco"), ENGINE),
        "mujoco": (record.versions or {}).get("mujoco"),
        "started_at": utc(record.started_at),
        "ended_at": utc(record.ended_at),
    }


def utc(value: datetime | None) -> datetime | None:
    """`value` in UTC, a naive one read as UTC (how the store writes them)."""
    if value is None:
        return None
    return value.replace(tzinfo=UTC) if value.tzinfo is None else value.astimezone(UTC)


def to_csv(frame: pd.DataFrame) -> str:
    """The table as CSV, timestamps in ISO 8601 with their offset (2026-01-02T03:04:05+00:00)."""
    out = frame.copy()
    for column in ("started_at", "ended_at"):
        out[column] = [None if pd.isna(t) else t.isoformat() for t in out[column]]
    return out.to_csv(index=False)


def write_export(frame: pd.DataFrame, fmt: str, path: Path) -> Path:
    """Write the table to `path` as CSV or Parquet (timestamps typed, UTC), creating its folder;
    written beside and renamed, so that a failure leaves no partial file."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp")
    try:
        if fmt == "csv":
            tmp.write_text(to_csv(frame))
        else:
            frame.to_parquet(tmp, engine="pyarrow", index=False)
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
    return path


def _method(kind: str, spec: Any) -> str | None:
    if kind == "freefall":
        return FREE_FALL
    if kind == "balance":
        return CONTROLLER_LABELS.get(spec.controller, spec.controller)
    return getattr(spec, "method", None)


def _episode_rows(episodes: Sequence[EpisodeRow]) -> list[tuple[str, int, float]]:
    rows = []
    for e in episodes:
        if e.flagged:
            continue
        for column in _EPISODE_COLUMNS:
            value = getattr(e, column)
            if value is not None:  # impact_time: never hit the ground
                rows.append((f"episode/{column}", int(e.episode), float(value)))
    return rows
