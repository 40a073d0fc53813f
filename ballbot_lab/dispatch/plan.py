"""From a sweep to the runs this call must execute: register, recover, requeue, select."""

from __future__ import annotations

import shutil
from dataclasses import dataclass
from pathlib import Path

from ballbot_lab.dispatch.local import Task, recover_orphans
from ballbot_lab.spec import canonical_json
from ballbot_lab.store import Store, repo
from ballbot_lab.sweep import Sweep

RUNNABLE = ("queued", "interrupted")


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
        sweep_id = repo.upsert_sweep(s, sweep.name, sweep.path, sweep.text)
        repo.register_runs(s, sweep_id, [(r.id, sweep.kind, canonical_json(r.spec)) for r in sweep.runs])


def preview(store: Store, sweep: Sweep) -> list[PlanRow]:
    """The expanded runs with their stored status ('new' if not stored), writing nothing."""
    with store.session() as s:
        rows = []
        for r in sweep.runs:
            stored = repo.get_run(s, r.id)
            rows.append(PlanRow(r.id, r.position, stored.status if stored else "new", r.spec))
    return rows


def tasks_to_run(store: Store, sweep: Sweep, *, retry_failed: bool = False, force: bool = False,
                 run_root: Path | None = None) -> list[Task]:
    """Register the sweep, then pick its runs to execute: queued and interrupted ones, plus failed
    ones with `retry_failed` (a training resumes from its last checkpoint), plus every done or
    failed one with `force` (results and run directory discarded: it starts from scratch)."""
    register(store, sweep)
    recover_orphans(store)
    ids = [r.id for r in sweep.runs]
    with store.session() as s:
        status = {r.id: r.status for r in repo.list_runs(s, sweep=sweep.name)}
        again = [i for i in ids if (force and status[i] in ("done", "failed"))
                 or (retry_failed and status[i] == "failed")]
        if again:
            repo.requeue(s, again)
            status.update({i: "queued" for i in again})
    if force and run_root is not None:
        for i in again:
            shutil.rmtree(run_root / i, ignore_errors=True)
    return [Task(r.id, r.spec) for r in sweep.runs if status[r.id] in RUNNABLE]
