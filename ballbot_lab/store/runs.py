"""Sweeps and the run lifecycle: register, claim, heartbeat, finish, fail, interrupt, requeue; a
run's history.

Every function takes the caller's Session (one transaction, from ``Store.session()``) and
returns plain frozen dataclasses or tuples, never ORM rows, so nothing escapes its session.
Status changes are conditional UPDATEs (``WHERE status IN ...``) checked by row count, so
that two workers racing for one run, or a late duplicate result, cannot overwrite a finished
run. Bulk writes go through executemany, not one ORM object per row.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass
from datetime import datetime
from typing import Any

from sqlalchemy import delete, func, insert, select, update
from sqlalchemy.orm import Session

from ballbot_lab.core.errors import UserError, closest
from ballbot_lab.store._common import _chunks, _delete_results, _insert_ignoring_conflicts, _now, _rowcount
from ballbot_lab.store.models import RUN_STATUSES, Run, RunEvent, Sweep, SweepRun

_RUN_ID_MAX = 16

# Statuses a run may be re-queued from (running is excluded: someone is working on it).
_REQUEUABLE = ("failed", "interrupted", "done")


@dataclass(frozen=True)
class RunRecord:
    """One run as stored; ``spec`` and ``versions`` are parsed from their JSON."""

    id: str
    kind: str
    spec: dict[str, Any]
    status: str
    attempts: int
    error: str | None
    host: str | None
    pid: int | None
    heartbeat_at: datetime | None
    started_at: datetime | None
    ended_at: datetime | None
    created_at: datetime
    versions: dict[str, Any] | None
    run_dir: str | None  # relative to the run root (store/files.py); None until it is done
    sweeps: tuple[str, ...]  # names of the sweeps it belongs to, oldest sweep first

    @property
    def finished(self) -> tuple[datetime, str]:
        """Sort key: when the run finished (its creation where it has not), ties by id."""
        return (self.ended_at or self.created_at, self.id)


@dataclass(frozen=True)
class RunEventRecord:
    """One entry of a run's history (:func:`add_run_event`)."""

    run_id: str
    at: datetime
    kind: str
    detail: str


@dataclass(frozen=True)
class SweepRecord:
    """One sweep and how many of its runs are in each status (every status, zeros included)."""

    id: int
    name: str
    source_path: str
    created_at: datetime
    counts: dict[str, int]


def _check_status(status: str) -> None:
    if status not in RUN_STATUSES:
        raise UserError(
            f"unknown run status '{status}': choose from {', '.join(RUN_STATUSES)}" + closest(status, RUN_STATUSES)
        )


def _sweep_id(session: Session, name: str) -> int:
    sweep_id = session.scalar(select(Sweep.id).where(Sweep.name == name))
    if sweep_id is None:
        names = session.scalars(select(Sweep.name)).all()
        raise UserError(f"no sweep named '{name}'" + closest(name, names))
    return sweep_id


def _zero_counts() -> dict[str, int]:
    return dict.fromkeys(RUN_STATUSES, 0)


def _links(session: Session, run_ids: Sequence[str]) -> dict[str, list[tuple[int, int, str]]]:
    """(sweep id, position, sweep name) of each run's sweeps, oldest sweep first."""
    links: dict[str, list[tuple[int, int, str]]] = {}
    for chunk in _chunks(run_ids):
        rows = session.execute(
            select(SweepRun.run_id, SweepRun.sweep_id, SweepRun.position, Sweep.name)
            .join(Sweep, Sweep.id == SweepRun.sweep_id)
            .where(SweepRun.run_id.in_(chunk))
            .order_by(SweepRun.sweep_id)
        )
        for run_id, sweep_id, position, name in rows:
            links.setdefault(run_id, []).append((sweep_id, position, name))
    return links


def _record(run: Run, sweeps: Sequence[tuple[int, int, str]]) -> RunRecord:
    return RunRecord(
        id=run.id,
        kind=run.kind,
        spec=json.loads(run.spec_json),
        status=run.status,
        attempts=run.attempts,
        error=run.error,
        host=run.host,
        pid=run.pid,
        heartbeat_at=run.heartbeat_at,
        started_at=run.started_at,
        ended_at=run.ended_at,
        created_at=run.created_at,
        versions=None if run.versions_json is None else json.loads(run.versions_json),
        run_dir=run.run_dir,
        sweeps=tuple(name for _, _, name in sweeps),
    )


def _insert_missing_runs(session: Session, runs: Sequence[tuple[str, str, str]]) -> None:
    """Insert the runs not stored yet as queued; existing runs are left exactly as they are.

    Raises ValueError if an id is already stored with another kind or spec: the id is a hash
    of the spec, so that means a bug in computing it, and mixing results would be worse.
    """
    parsed: dict[str, tuple[str, Any, str]] = {}
    for run_id, kind, spec_json in runs:
        if not run_id or len(run_id) > _RUN_ID_MAX:
            raise ValueError(f"run id {run_id!r} must be 1 to {_RUN_ID_MAX} characters")
        parsed.setdefault(run_id, (kind, json.loads(spec_json), spec_json))
    ids = list(parsed)
    existing: set[str] = set()
    for chunk in _chunks(ids):
        for run_id, kind, spec_json in session.execute(
            select(Run.id, Run.kind, Run.spec_json).where(Run.id.in_(chunk))
        ):
            existing.add(run_id)
            new_kind, new_spec, _ = parsed[run_id]
            if kind != new_kind or json.loads(spec_json) != new_spec:
                raise ValueError(
                    f"run {run_id} is stored with kind {kind!r} and spec {spec_json}, "
                    f"now registered as {new_kind!r} with a different spec"
                )
    now = _now()
    rows = [
        {
            "id": run_id,
            "kind": kind,
            "spec_json": spec_json,
            "status": "queued",
            "attempts": 0,
            "created_at": now,
        }
        for run_id, (kind, _, spec_json) in parsed.items()
        if run_id not in existing
    ]
    if rows:
        session.execute(_insert_ignoring_conflicts(session, Run), rows)


def upsert_sweep(session: Session, name: str, source_path: str, source_text: str) -> int:
    """Record a sweep file under its name, replacing path and text if the name exists; its id."""
    session.execute(
        _insert_ignoring_conflicts(session, Sweep).values(
            name=name, source_path=source_path, source_text=source_text, created_at=_now()
        )
    )
    session.execute(
        update(Sweep).where(Sweep.name == name).values(source_path=source_path, source_text=source_text),
        execution_options={"synchronize_session": False},
    )
    return session.scalars(select(Sweep.id).where(Sweep.name == name)).one()


def register_runs(session: Session, sweep_id: int, runs: Sequence[tuple[str, str, str]]) -> None:
    """Make ``runs`` ((run_id, kind, spec_json) in order) the runs of a sweep.

    Runs not stored yet are inserted as queued; runs already stored (by this or another sweep)
    keep their status and results. The sweep's membership is replaced by this list, positions
    0, 1, ..., so it matches the sweep file just recorded by :func:`upsert_sweep`; a run listed
    twice keeps its first position.
    """
    _insert_missing_runs(session, runs)
    positions: dict[str, int] = {}
    for run_id, _, _ in runs:
        positions.setdefault(run_id, len(positions))
    session.execute(
        delete(SweepRun).where(SweepRun.sweep_id == sweep_id),
        execution_options={"synchronize_session": False},
    )
    if positions:
        session.execute(
            insert(SweepRun),
            [{"sweep_id": sweep_id, "run_id": run_id, "position": position} for run_id, position in positions.items()],
        )


def register_run(session: Session, run_id: str, kind: str, spec_json: str) -> None:
    """Insert one run as queued unless it exists (one-off commands; no sweep)."""
    _insert_missing_runs(session, [(run_id, kind, spec_json)])


def get_run(session: Session, run_id: str) -> RunRecord | None:
    """The run with exactly this id, or None."""
    # populate_existing: this session may hold the row from before a conditional UPDATE, which
    # (synchronize_session=False) does not refresh loaded objects.
    run = session.get(Run, run_id, populate_existing=True)
    if run is None:
        return None
    return _record(run, _links(session, [run_id]).get(run_id, []))


def resolve_run(session: Session, prefix: str) -> RunRecord:
    """The one run whose id starts with ``prefix`` (an exact id always wins).

    Raises UserError when no run matches, or when several do, listing them.
    """
    prefix = prefix.strip()
    if not prefix:
        raise UserError("empty run id")
    exact = get_run(session, prefix)
    if exact is not None:
        return exact
    shown = 10
    # substr, not LIKE: LIKE is case-insensitive on SQLite and case-sensitive on PostgreSQL.
    matches = session.execute(
        select(Run.id, Run.kind, Run.status)
        .where(func.substr(Run.id, 1, len(prefix)) == prefix)
        .order_by(Run.id)
        .limit(shown + 1)
    ).all()
    if not matches:
        raise UserError(f"no run with id starting '{prefix}'")
    if len(matches) > 1:
        listed = "; ".join(f"{i} ({kind}, {status})" for i, kind, status in matches[:shown])
        more = ", and more" if len(matches) > shown else ""
        raise UserError(f"run id '{prefix}' is ambiguous: it matches {listed}{more}")
    found = get_run(session, matches[0][0])
    assert found is not None
    return found


def list_runs(
    session: Session,
    *,
    sweep: str | None = None,
    status: str | None = None,
    kind: str | None = None,
) -> list[RunRecord]:
    """Runs, optionally of one sweep, status and kind.

    Ordered by position in the sweep; without a sweep, by each run's oldest sweep and its
    position there, then runs in no sweep; ties by created_at, then id. Raises UserError for
    an unknown sweep name or status.
    """
    stmt = select(Run).execution_options(populate_existing=True)
    if status is not None:
        _check_status(status)
        stmt = stmt.where(Run.status == status)
    if kind is not None:
        stmt = stmt.where(Run.kind == kind)
    if sweep is not None:
        stmt = (
            stmt.join(SweepRun, SweepRun.run_id == Run.id)
            .where(SweepRun.sweep_id == _sweep_id(session, sweep))
            .order_by(SweepRun.position, Run.created_at, Run.id)
        )
    runs = list(session.scalars(stmt))
    links = _links(session, [run.id for run in runs])
    if sweep is None:

        def order(run: Run) -> tuple[Any, ...]:
            first = links.get(run.id)
            if first:
                return (0, first[0][0], first[0][1], run.created_at, run.id)
            return (1, 0, 0, run.created_at, run.id)

        runs.sort(key=order)
    return [_record(run, links.get(run.id, [])) for run in runs]


def list_sweeps(session: Session) -> list[SweepRecord]:
    """All sweeps, oldest first, with their runs counted by status."""
    counts: dict[int, dict[str, int]] = {}
    for sweep_id, status, n in session.execute(
        select(SweepRun.sweep_id, Run.status, func.count())
        .join(Run, Run.id == SweepRun.run_id)
        .group_by(SweepRun.sweep_id, Run.status)
    ):
        counts.setdefault(sweep_id, _zero_counts())[status] = int(n)
    return [
        SweepRecord(
            id=sweep_id,
            name=name,
            source_path=source_path,
            created_at=created_at,
            counts=counts.get(sweep_id, _zero_counts()),
        )
        for sweep_id, name, source_path, created_at in session.execute(
            select(Sweep.id, Sweep.name, Sweep.source_path, Sweep.created_at).order_by(Sweep.id)
        )
    ]


def status_counts(session: Session, sweep: str | None = None) -> dict[str, int]:
    """Number of runs in each status (every status, zeros included), of one sweep or all."""
    stmt = select(Run.status, func.count()).group_by(Run.status)
    if sweep is not None:
        stmt = stmt.join(SweepRun, SweepRun.run_id == Run.id).where(SweepRun.sweep_id == _sweep_id(session, sweep))
    counts = _zero_counts()
    for status, n in session.execute(stmt):
        counts[status] = int(n)
    return counts


def claim_run(
    session: Session,
    run_id: str,
    *,
    host: str,
    pid: int,
    from_statuses: Sequence[str] = ("queued", "interrupted"),
) -> int:
    """Atomically mark a run running for this host and process; its attempt number, or 0 if
    someone else has it.

    Only a run currently in ``from_statuses`` is claimed. A successful claim also deletes any
    results left by an earlier, unfinished attempt (an interrupted run's partial metrics), so
    that the new attempt can write its own without clashing with the old ones. The attempt
    number is the claim's fencing token: pass it to :func:`finish_run`, :func:`fail_run`,
    :func:`heartbeat` and :func:`interrupt_runs` so that a worker whose run was meanwhile
    re-queued and claimed again (a stale run retried elsewhere) can no longer change it.
    """
    for status in from_statuses:
        _check_status(status)
    now = _now()
    result = session.execute(
        update(Run)
        .where(Run.id == run_id, Run.status.in_(list(from_statuses)))
        .values(
            status="running",
            attempts=Run.attempts + 1,
            host=host,
            pid=pid,
            started_at=now,
            heartbeat_at=now,
            ended_at=None,
            error=None,
            versions_json=None,
            run_dir=None,
        ),
        execution_options={"synchronize_session": False},
    )
    if _rowcount(result) != 1:
        return 0
    _delete_results(session, [run_id])
    return int(session.scalars(select(Run.attempts).where(Run.id == run_id)).one())


def _owned(stmt: Any, attempt: int | None) -> Any:
    """Restrict a status UPDATE to one claim (attempt) of the run, when the caller names it."""
    return stmt if attempt is None else stmt.where(Run.attempts == attempt)


def heartbeat(session: Session, run_ids: Sequence[str], *, attempt: int | None = None) -> None:
    """Stamp the running ones among ``run_ids`` as alive now (only the claim ``attempt``, if given)."""
    now = _now()
    for chunk in _chunks(list(run_ids)):
        session.execute(
            _owned(update(Run).where(Run.id.in_(chunk), Run.status == "running"), attempt).values(heartbeat_at=now),
            execution_options={"synchronize_session": False},
        )


def finish_run(
    session: Session,
    run_id: str,
    *,
    versions: dict[str, Any],
    run_dir: str | None,
    attempt: int | None = None,
) -> bool:
    """Mark a running run done, with the versions it ran under and its folder (relative to the run
    root); True if it was running.

    A run that is not running (already done, failed, re-queued), or running under another
    claim than ``attempt``, is left as it is: a late duplicate never overwrites a finished run.
    """
    now = _now()
    result = session.execute(
        _owned(update(Run).where(Run.id == run_id, Run.status == "running"), attempt).values(
            status="done",
            ended_at=now,
            heartbeat_at=now,
            error=None,
            versions_json=json.dumps(versions, sort_keys=True),
            run_dir=run_dir,
        ),
        execution_options={"synchronize_session": False},
    )
    return _rowcount(result) == 1


def fail_run(session: Session, run_id: str, error: str, *, attempt: int | None = None) -> bool:
    """Mark a running or queued run failed with ``error`` (only the claim ``attempt``, if given);
    True if it changed."""
    result = session.execute(
        _owned(update(Run).where(Run.id == run_id, Run.status.in_(["running", "queued"])), attempt).values(
            status="failed", error=error, ended_at=_now()
        ),
        execution_options={"synchronize_session": False},
    )
    return _rowcount(result) == 1


def interrupt_runs(session: Session, run_ids: Sequence[str], *, attempt: int | None = None) -> int:
    """Mark the running ones among ``run_ids`` interrupted (claimable again; only the claim
    ``attempt``, if given); how many."""
    now = _now()
    changed = 0
    for chunk in _chunks(list(run_ids)):
        changed += _rowcount(
            session.execute(
                _owned(update(Run).where(Run.id.in_(chunk), Run.status == "running"), attempt).values(
                    status="interrupted", ended_at=now
                ),
                execution_options={"synchronize_session": False},
            )
        )
    return changed


def requeue(session: Session, run_ids: Sequence[str]) -> int:
    """Put failed, interrupted and done runs among ``run_ids`` back in the queue; how many.

    Their results (metrics, artifacts, free-fall episodes) are deleted in the same
    transaction, so a queued run never carries results of an earlier attempt; the attempts
    count is kept. Running and queued runs are left alone.
    """
    ids: list[str] = []
    for chunk in _chunks(list(run_ids)):
        ids.extend(session.scalars(select(Run.id).where(Run.id.in_(chunk), Run.status.in_(_REQUEUABLE))))
    changed = 0
    for chunk in _chunks(ids):
        changed += _rowcount(
            session.execute(
                update(Run)
                .where(Run.id.in_(chunk), Run.status.in_(_REQUEUABLE))
                .values(
                    status="queued",
                    error=None,
                    host=None,
                    pid=None,
                    heartbeat_at=None,
                    started_at=None,
                    ended_at=None,
                    versions_json=None,
                    run_dir=None,
                ),
                execution_options={"synchronize_session": False},
            )
        )
    _delete_results(session, ids)
    return changed


def stale_runs(session: Session, silent_since: datetime, sweep: str | None = None) -> list[RunRecord]:
    """Running runs (of one sweep, or all) whose last heartbeat is older than ``silent_since``:
    their worker, job or coordinator stopped reporting (killed, node lost, network cut)."""
    stmt = select(Run.id).where(Run.status == "running", Run.heartbeat_at < silent_since)
    if sweep is not None:
        stmt = stmt.join(SweepRun, SweepRun.run_id == Run.id).where(SweepRun.sweep_id == _sweep_id(session, sweep))
    ids = set(session.scalars(stmt))
    return [r for r in list_runs(session, sweep=sweep, status="running") if r.id in ids]


def requeue_stale(session: Session, run_ids: Sequence[str], silent_since: datetime) -> int:
    """Put the stale ones among ``run_ids`` (running, last heartbeat before ``silent_since``)
    back in the queue, their partial results deleted; how many.

    The condition is re-checked in the UPDATE itself, so a run that sent a heartbeat or
    finished meanwhile is left alone; and since a new claim raises the run's attempt number,
    the silent worker, should it wake up, can no longer write the run (see :func:`claim_run`).
    """
    ids: list[str] = []
    for chunk in _chunks(list(run_ids)):
        stmt = (
            update(Run)
            .where(Run.id.in_(chunk), Run.status == "running", Run.heartbeat_at < silent_since)
            .values(
                status="queued",
                host=None,
                pid=None,
                heartbeat_at=None,
                started_at=None,
                ended_at=None,
                error=None,
                versions_json=None,
                run_dir=None,
            )
            .returning(Run.id)
        )
        ids.extend(session.scalars(stmt, execution_options={"synchronize_session": False}))
    _delete_results(session, ids)
    return len(ids)


def add_run_event(session: Session, run_id: str, kind: str, detail: str) -> None:
    """Add an entry to a run's history: something done to the stored run that its rows do not
    show (`kind`, a short word such as ``trusted_changed_artifact``, and one line of `detail`).
    The history outlives requeues and new attempts; it goes only with the run."""
    session.execute(insert(RunEvent).values(run_id=run_id, at=_now(), kind=kind, detail=detail))


def run_events(session: Session, run_id: str) -> list[RunEventRecord]:
    """A run's history, oldest first."""
    return [
        RunEventRecord(run_id=run_id, at=at, kind=kind, detail=detail)
        for at, kind, detail in session.execute(
            select(RunEvent.at, RunEvent.kind, RunEvent.detail).where(RunEvent.run_id == run_id).order_by(RunEvent.id)
        )
    ]
