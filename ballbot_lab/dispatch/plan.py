"""From a sweep to the runs this call must execute: register, recover, requeue, select."""

from __future__ import annotations

import math
import shutil
from dataclasses import dataclass
from datetime import UTC, datetime, timedelta
from pathlib import Path

from ballbot_lab.core.errors import UserError
from ballbot_lab.core.spec import canonical_json
from ballbot_lab.dispatch.core import HEARTBEAT_S, Task, recover_orphans
from ballbot_lab.store import Store
from ballbot_lab.store import runs as store_runs
from ballbot_lab.sweep import Sweep

RUNNABLE = ("queued", "interrupted")
STALE_AFTER_S = 2 * HEARTBEAT_S
"""A running run whose last heartbeat is older than this is stale."""
MAX_STALE_AFTER_S = 365 * 86400.0
"""Longest silence one may wait for (a year): a longer one would mean no run is ever stale."""


def stale_after_problem(stale_after_s: float) -> str | None:
    """Why `stale_after_s` is not a silence to wait for (None when it is)."""
    if not (math.isfinite(stale_after_s) and 1 <= stale_after_s <= MAX_STALE_AFTER_S):
        return f"{stale_after_s:g} is not a number of seconds in [1, {MAX_STALE_AFTER_S:.0f}] (up to a year)"
    return None


def silent_since(stale_after_s: float = STALE_AFTER_S) -> datetime:
    """The heartbeat time before which a running run counts as stale, now."""
    problem = stale_after_problem(stale_after_s)
    if problem:
        raise UserError(f"stale after: {problem}")
    return datetime.now(UTC) - timedelta(seconds=stale_after_s)


@dataclass(frozen=True)
class PlanRow:
    """A run of a sweep as `sweep --dry-run` shows it."""

    id: str
    position: int
    status: str
    spec: object


def register(store: Store, sweep: Sweep) -> None:
    """Record the sweep and its runs; runs already stored keep their status and results."""
    with store.session() as s:
        sweep_id = store_runs.upsert_sweep(s, sweep.name, sweep.path, sweep.text)
        store_runs.register_runs(s, sweep_id, [(r.id, sweep.kind, canonical_json(r.spec)) for r in sweep.runs])


def preview(store: Store, sweep: Sweep) -> list[PlanRow]:
    """The expanded runs with their stored status ('new' if not stored), writing nothing."""
    with store.session() as s:
        rows = []
        for r in sweep.runs:
            stored = store_runs.get_run(s, r.id)
            rows.append(PlanRow(r.id, r.position, stored.status if stored else "new", r.spec))
    return rows


def tasks_to_run(
    store: Store,
    sweep: Sweep,
    *,
    retry_failed: bool = False,
    force: bool = False,
    retry_stale: bool = False,
    stale_after_s: float = STALE_AFTER_S,
    run_root: Path | None = None,
) -> list[Task]:
    """Register the sweep, then pick its runs to execute: queued and interrupted ones, plus failed
    ones with `retry_failed` (a training resumes from its last checkpoint), plus stale ones with
    `retry_stale` (running, but silent for `stale_after_s`: requeued, and their silent worker can
    no longer write them), plus every done or failed one with `force` (results and run directory
    discarded: it starts from scratch)."""
    since = silent_since(stale_after_s)  # a bad value is refused before anything is written
    register(store, sweep)
    recover_orphans(store)
    ids = [r.id for r in sweep.runs]
    if retry_stale:
        with store.session() as s:
            stale = [r.id for r in store_runs.stale_runs(s, since, sweep=sweep.name)]
            store_runs.requeue_stale(s, stale, since)
    with store.session() as s:
        status = {r.id: r.status for r in store_runs.list_runs(s, sweep=sweep.name)}
        again = [
            i for i in ids if (force and status[i] in ("done", "failed")) or (retry_failed and status[i] == "failed")
        ]
        if again:
            store_runs.requeue(s, again)
            status.update({i: "queued" for i in again})
    if force and run_root is not None:
        for i in again:
            shutil.rmtree(run_root / i, ignore_errors=True)
    return [Task(r.id, r.spec) for r in sweep.runs if status[r.id] in RUNNABLE]
