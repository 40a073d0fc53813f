"""Repository functions: everything the rest of ballbot-lab reads from or writes to the database.

Every function takes the caller's Session (one transaction, from ``Store.session()``) and
returns plain frozen dataclasses or tuples, never ORM rows, so nothing escapes its session.
Status changes are conditional UPDATEs (``WHERE status IN ...``) checked by row count, so
that two workers racing for one run, or a late duplicate result, cannot overwrite a finished
run. Bulk writes go through executemany, not one ORM object per row.
"""

from __future__ import annotations

import json
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass, field
from datetime import UTC, datetime
from typing import Any, TypeVar

from sqlalchemy import CursorResult, Insert, delete, func, insert, select, update
from sqlalchemy.orm import Session

from ballbot_lab.core.errors import UserError, closest
from ballbot_lab.core.results import EpisodeRow
from ballbot_lab.store.models import (
    RUN_STATUSES,
    Artifact,
    Clustering,
    ClusterLabel,
    EpisodeBodyForce,
    FreefallEpisode,
    Metric,
    PoseDataset,
    PoseFeature,
    Run,
    SilhouetteScan,
    Sweep,
    SweepRun,
)

# Ids per IN (...) list: well below the bound-parameter limit of older SQLite builds (999).
_CHUNK = 500
_RUN_ID_MAX = 16

# Statuses a run may be re-queued from (running is excluded: someone is working on it).
_REQUEUABLE = ("failed", "interrupted", "done")

_T = TypeVar("_T")


# --------------------------------------------------------------------------- records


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
    run_dir: str | None
    sweeps: tuple[str, ...]  # names of the sweeps it belongs to, oldest sweep first


@dataclass(frozen=True)
class SweepRecord:
    """One sweep and how many of its runs are in each status (every status, zeros included)."""

    id: int
    name: str
    source_path: str
    created_at: datetime
    counts: dict[str, int]


@dataclass(frozen=True)
class ArtifactRecord:
    """A file a run produced; ``path`` is relative to the run root."""

    run_id: str
    name: str
    path: str
    sha256: str
    size: int


# --------------------------------------------------------------------------- helpers


def _now() -> datetime:
    return datetime.now(UTC)


def _chunks(items: Sequence[_T], size: int = _CHUNK) -> Iterator[Sequence[_T]]:
    for start in range(0, len(items), size):
        yield items[start : start + size]


def _rowcount(result: Any) -> int:
    # Session.execute is typed as returning Result; DML statements give a CursorResult.
    assert isinstance(result, CursorResult)
    return int(result.rowcount)


def _insert_ignoring_conflicts(session: Session, model: Any) -> Insert:
    """INSERT that skips rows whose key exists already (another process may insert them first).

    SQLite and PostgreSQL both say ON CONFLICT DO NOTHING; elsewhere a plain INSERT, which is
    still correct because callers first leave out the rows they found to exist.
    """
    dialect = session.get_bind().dialect.name
    if dialect == "sqlite":
        from sqlalchemy.dialects.sqlite import insert as sqlite_insert

        return sqlite_insert(model).on_conflict_do_nothing()
    if dialect == "postgresql":
        from sqlalchemy.dialects.postgresql import insert as pg_insert

        return pg_insert(model).on_conflict_do_nothing()
    return insert(model)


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


def _delete_results(session: Session, run_ids: Sequence[str]) -> None:
    """Remove everything a run produced, so that it can start again from a clean slate."""
    for chunk in _chunks(run_ids):
        # Children first: does not rely on ON DELETE CASCADE being enforced.
        for model in (EpisodeBodyForce, FreefallEpisode, Metric, Artifact):
            session.execute(
                delete(model).where(model.run_id.in_(chunk)),
                execution_options={"synchronize_session": False},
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


# --------------------------------------------------------------------------- sweeps and runs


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


# --------------------------------------------------------------------------- status changes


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
    """Mark a running run done, with the versions it ran under; True if it was running.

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


# --------------------------------------------------------------------------- results


def add_metrics(session: Session, run_id: str, rows: Iterable[tuple[str, int, float]]) -> None:
    """Store (key, step, value) scalars of a run in one executemany; NaN is kept as NaN."""
    # Explicit conversions: numpy scalars (int64, float32, bool_) cannot be bound by sqlite3.
    params = [
        {"run_id": run_id, "key": str(key), "step": int(step), "value": float(value)} for key, step, value in rows
    ]
    if params:
        session.execute(insert(Metric), params)


def get_metrics(session: Session, run_id: str, key: str | None = None) -> list[tuple[str, int, float]]:
    """(key, step, value) of a run, optionally of one key, ordered by key and step."""
    stmt = select(Metric.key, Metric.step, Metric.value).where(Metric.run_id == run_id)
    if key is not None:
        stmt = stmt.where(Metric.key == key)
    return [(k, int(step), float(value)) for k, step, value in session.execute(stmt.order_by(Metric.key, Metric.step))]


def delete_results_with_prefix(session: Session, run_id: str, prefixes: Sequence[str]) -> None:
    """Remove a run's metrics and artifacts whose key / name starts with one of `prefixes`
    (a re-evaluation replaces the evaluation rows and keeps the training curves)."""
    for prefix in prefixes:
        session.execute(delete(Metric).where(Metric.run_id == run_id, Metric.key.startswith(prefix, autoescape=True)))
        session.execute(
            delete(Artifact).where(Artifact.run_id == run_id, Artifact.name.startswith(prefix, autoescape=True))
        )


def metrics_of_runs(
    session: Session, run_ids: Sequence[str], prefix: str = ""
) -> dict[str, list[tuple[str, int, float]]]:
    """(key, step, value) rows of many runs at once, optionally only keys starting with `prefix`."""
    out: dict[str, list[tuple[str, int, float]]] = {r: [] for r in run_ids}
    for chunk in _chunks(list(run_ids)):
        stmt = select(Metric.run_id, Metric.key, Metric.step, Metric.value).where(Metric.run_id.in_(chunk))
        if prefix:
            stmt = stmt.where(Metric.key.startswith(prefix, autoescape=True))
        for run_id, key, step, value in session.execute(stmt.order_by(Metric.run_id, Metric.key, Metric.step)):
            out[run_id].append((key, int(step), float(value)))
    return out


def add_artifact(session: Session, run_id: str, name: str, path: str, sha256: str, size: int) -> None:
    """Record a file a run produced (``path`` relative to the run root)."""
    if len(sha256) != 64:
        raise ValueError(f"sha256 must be 64 hex digits, got {sha256!r}")
    session.execute(
        insert(Artifact).values(
            run_id=run_id,
            name=name,
            path=str(path),
            sha256=sha256.lower(),
            size=int(size),
            created_at=_now(),
        )
    )


def list_artifacts(session: Session, run_id: str) -> list[ArtifactRecord]:
    """The files a run produced, by name."""
    return [
        ArtifactRecord(run_id=run_id, name=name, path=path, sha256=sha256, size=int(size))
        for name, path, sha256, size in session.execute(
            select(Artifact.name, Artifact.path, Artifact.sha256, Artifact.size)
            .where(Artifact.run_id == run_id)
            .order_by(Artifact.name)
        )
    ]


def add_freefall_episodes(session: Session, run_id: str, episodes: Sequence[EpisodeRow]) -> None:
    """Store a run's free-fall episodes and their per-body peak forces, in two executemanys."""

    def opt(value: float | None) -> float | None:
        return None if value is None else float(value)

    episode_params = [
        {
            "run_id": run_id,
            "episode": int(e.episode),
            "seed": int(e.seed),
            "arms": str(e.arms),
            "duration": float(e.duration),
            "on_ground": bool(e.on_ground),
            "flagged": bool(e.flagged),
            "flag_reason": e.flag_reason,
            "max_force_norm": float(e.max_force_norm),
            "max_fz": float(e.max_fz),
            "max_fz_body": str(e.max_fz_body),
            "max_fz_body_id": int(e.max_fz_body_id),
            "max_fz_time": float(e.max_fz_time),
            "max_joint_yank": float(e.max_joint_yank),
            "max_momentum_change": float(e.max_momentum_change),
            "ball_max_fz": float(e.ball_max_fz),
            "impact_time": opt(e.impact_time),
        }
        for e in episodes
    ]
    body_params = [
        {"run_id": run_id, "episode": int(e.episode), "body": str(body), "max_fz": float(fz)}
        for e in episodes
        for body, fz in e.body_max_fz.items()
    ]
    if episode_params:
        session.execute(insert(FreefallEpisode), episode_params)
    if body_params:
        session.execute(insert(EpisodeBodyForce), body_params)


def freefall_episodes(session: Session, run_ids: Sequence[str]) -> dict[str, list[EpisodeRow]]:
    """Free-fall episodes of each run, by episode number; every requested id is a key."""
    result: dict[str, list[EpisodeRow]] = {run_id: [] for run_id in run_ids}
    ids = list(result)
    for chunk in _chunks(ids):
        bodies: dict[tuple[str, int], dict[str, float]] = {}
        for run_id, episode, body, fz in session.execute(
            select(
                EpisodeBodyForce.run_id,
                EpisodeBodyForce.episode,
                EpisodeBodyForce.body,
                EpisodeBodyForce.max_fz,
            )
            .where(EpisodeBodyForce.run_id.in_(chunk))
            .order_by(EpisodeBodyForce.body)
        ):
            bodies.setdefault((run_id, episode), {})[body] = fz
        for e in session.scalars(
            select(FreefallEpisode)
            .where(FreefallEpisode.run_id.in_(chunk))
            .order_by(FreefallEpisode.run_id, FreefallEpisode.episode)
            .execution_options(populate_existing=True)
        ):
            result[e.run_id].append(
                EpisodeRow(
                    episode=e.episode,
                    seed=e.seed,
                    arms=e.arms,
                    duration=e.duration,
                    on_ground=bool(e.on_ground),
                    flagged=bool(e.flagged),
                    flag_reason=e.flag_reason,
                    max_force_norm=e.max_force_norm,
                    max_fz=e.max_fz,
                    max_fz_body=e.max_fz_body,
                    max_fz_body_id=e.max_fz_body_id,
                    max_fz_time=e.max_fz_time,
                    max_joint_yank=e.max_joint_yank,
                    max_momentum_change=e.max_momentum_change,
                    ball_max_fz=e.ball_max_fz,
                    impact_time=e.impact_time,
                    body_max_fz=bodies.get((e.run_id, e.episode), {}),
                )
            )
    return result


# --------------------------------------------------------------------------- chapter 4 clustering


@dataclass(frozen=True)
class PoseDatasetRecord:
    """A stored pose dataset; ``spec`` is parsed from its JSON, ``poses_stored`` counts features."""

    id: str
    spec: dict[str, Any]
    created_at: datetime
    complete: bool
    poses_stored: int


@dataclass(frozen=True)
class PoseFeatureRow:
    """Free-fall statistics of one grid pose (see models.PoseFeature); ``values`` are the four
    joint angles (shoulder sagittal, frontal, transversal, elbow), rad."""

    pose_id: int
    values: tuple[float, float, float, float]
    episodes: int
    flagged: int
    time_mean: float
    time_median: float
    body_mean: float
    body_median: float
    force_mean: float
    force_p95: float


@dataclass(frozen=True)
class ClusteringRecord:
    """A stored K-means clustering; ``labels`` maps pose id to cluster, ``centroids`` are in
    standardised units ((x - scaler_mean) / scaler_std), one tuple per cluster."""

    id: int
    name: str
    dataset_id: str
    k: int
    seed: int
    silhouette: float
    created_at: datetime
    features: tuple[str, ...]
    scaler_mean: tuple[float, ...]
    scaler_std: tuple[float, ...]
    centroids: tuple[tuple[float, ...], ...]
    labels: dict[int, int] = field(default_factory=dict)


@dataclass(frozen=True)
class ScanRow:
    """Silhouette score of one k of a scan."""

    k: int
    silhouette: float
    seed: int


_POSE_JOINT_COLUMNS = ("shoulder_sagittal", "shoulder_frontal", "shoulder_transversal", "elbow")


def upsert_pose_dataset(session: Session, dataset_id: str, spec_json: str) -> None:
    """Record a pose dataset (incomplete) unless it exists.

    Raises ValueError if the id is stored with another spec: the id is a hash of the spec.
    """
    stored = session.scalar(select(PoseDataset.spec_json).where(PoseDataset.id == dataset_id))
    if stored is not None:
        if json.loads(stored) != json.loads(spec_json):
            raise ValueError(f"pose dataset {dataset_id} is stored with spec {stored}, now given {spec_json}")
        return
    session.execute(
        _insert_ignoring_conflicts(session, PoseDataset).values(
            id=dataset_id, spec_json=spec_json, created_at=_now(), complete=False
        )
    )


def get_pose_dataset(session: Session, dataset_id: str) -> PoseDatasetRecord | None:
    """The pose dataset with this id, or None."""
    row = session.execute(
        select(PoseDataset.id, PoseDataset.spec_json, PoseDataset.created_at, PoseDataset.complete).where(
            PoseDataset.id == dataset_id
        )
    ).one_or_none()
    if row is None:
        return None
    n = session.scalar(select(func.count()).select_from(PoseFeature).where(PoseFeature.dataset_id == dataset_id))
    return PoseDatasetRecord(
        id=row.id,
        spec=json.loads(row.spec_json),
        created_at=row.created_at,
        complete=bool(row.complete),
        poses_stored=int(n or 0),
    )


def set_pose_dataset_complete(session: Session, dataset_id: str, complete: bool = True) -> None:
    """Mark a pose dataset complete (every pose of its spec stored) or not."""
    session.execute(
        update(PoseDataset).where(PoseDataset.id == dataset_id).values(complete=complete),
        execution_options={"synchronize_session": False},
    )


def clear_pose_dataset(session: Session, dataset_id: str) -> None:
    """Delete a dataset's features and everything computed from them (scans, clusterings and their
    labels), keeping the dataset row, marked incomplete: a rebuild starts from nothing."""
    clustering_ids = list(session.scalars(select(Clustering.id).where(Clustering.dataset_id == dataset_id)))
    for chunk in _chunks(clustering_ids):
        session.execute(
            delete(ClusterLabel).where(ClusterLabel.clustering_id.in_(chunk)),
            execution_options={"synchronize_session": False},
        )
    for model in (Clustering, SilhouetteScan, PoseFeature):
        session.execute(
            delete(model).where(model.dataset_id == dataset_id), execution_options={"synchronize_session": False}
        )
    set_pose_dataset_complete(session, dataset_id, False)


def add_pose_features(session: Session, dataset_id: str, rows: Sequence[PoseFeatureRow]) -> None:
    """Store the features of some poses of a dataset in one executemany; NaN is kept as NaN."""
    params = [
        {
            "dataset_id": dataset_id,
            "pose_id": int(r.pose_id),
            **{c: float(v) for c, v in zip(_POSE_JOINT_COLUMNS, r.values, strict=True)},
            "episodes": int(r.episodes),
            "flagged": int(r.flagged),
            "time_mean": float(r.time_mean),
            "time_median": float(r.time_median),
            "body_mean": float(r.body_mean),
            "body_median": float(r.body_median),
            "force_mean": float(r.force_mean),
            "force_p95": float(r.force_p95),
        }
        for r in rows
    ]
    if params:
        session.execute(insert(PoseFeature), params)


def stored_pose_ids(session: Session, dataset_id: str) -> set[int]:
    """Ids of the poses whose features a dataset holds."""
    return {int(p) for p in session.scalars(select(PoseFeature.pose_id).where(PoseFeature.dataset_id == dataset_id))}


def pose_features(session: Session, dataset_id: str) -> list[PoseFeatureRow]:
    """A dataset's pose features, by pose id."""
    return [
        PoseFeatureRow(
            pose_id=f.pose_id,
            values=tuple(float(getattr(f, c)) for c in _POSE_JOINT_COLUMNS),  # type: ignore[arg-type]
            episodes=f.episodes,
            flagged=f.flagged,
            time_mean=f.time_mean,
            time_median=f.time_median,
            body_mean=f.body_mean,
            body_median=f.body_median,
            force_mean=f.force_mean,
            force_p95=f.force_p95,
        )
        for f in session.scalars(
            select(PoseFeature)
            .where(PoseFeature.dataset_id == dataset_id)
            .order_by(PoseFeature.pose_id)
            .execution_options(populate_existing=True)
        )
    ]


def save_clustering(
    session: Session,
    name: str,
    *,
    dataset_id: str,
    k: int,
    seed: int,
    silhouette: float,
    features: Sequence[str],
    scaler_mean: Sequence[float],
    scaler_std: Sequence[float],
    centroids: Sequence[Sequence[float]],
    labels: dict[int, int],
) -> int:
    """Store a clustering under ``name``, replacing one stored under that name; its id."""
    old = session.scalar(select(Clustering.id).where(Clustering.name == name))
    if old is not None:
        session.execute(
            delete(ClusterLabel).where(ClusterLabel.clustering_id == old),
            execution_options={"synchronize_session": False},
        )
        session.execute(
            delete(Clustering).where(Clustering.id == old), execution_options={"synchronize_session": False}
        )
    clustering_id = session.scalars(
        insert(Clustering)
        .values(
            name=name,
            dataset_id=dataset_id,
            k=int(k),
            seed=int(seed),
            silhouette=float(silhouette),
            created_at=_now(),
            features_json=json.dumps(list(features)),
            scaler_mean_json=json.dumps([float(v) for v in scaler_mean]),
            scaler_std_json=json.dumps([float(v) for v in scaler_std]),
            centroids_json=json.dumps([[float(v) for v in c] for c in centroids]),
        )
        .returning(Clustering.id)
    ).one()
    if labels:
        session.execute(
            insert(ClusterLabel),
            [{"clustering_id": clustering_id, "pose_id": int(p), "label": int(lab)} for p, lab in labels.items()],
        )
    return int(clustering_id)


def _clustering_record(c: Clustering, labels: dict[int, int]) -> ClusteringRecord:
    return ClusteringRecord(
        id=c.id,
        name=c.name,
        dataset_id=c.dataset_id,
        k=c.k,
        seed=c.seed,
        silhouette=c.silhouette,
        created_at=c.created_at,
        features=tuple(json.loads(c.features_json)),
        scaler_mean=tuple(json.loads(c.scaler_mean_json)),
        scaler_std=tuple(json.loads(c.scaler_std_json)),
        centroids=tuple(tuple(row) for row in json.loads(c.centroids_json)),
        labels=labels,
    )


def get_clustering(session: Session, name: str) -> ClusteringRecord | None:
    """The clustering stored under ``name`` with its labels, or None."""
    c = session.scalars(
        select(Clustering).where(Clustering.name == name).execution_options(populate_existing=True)
    ).one_or_none()
    if c is None:
        return None
    labels = {
        int(p): int(lab)
        for p, lab in session.execute(
            select(ClusterLabel.pose_id, ClusterLabel.label)
            .where(ClusterLabel.clustering_id == c.id)
            .order_by(ClusterLabel.pose_id)
        )
    }
    return _clustering_record(c, labels)


def list_clusterings(session: Session) -> list[ClusteringRecord]:
    """Every stored clustering without its labels, by name."""
    return [
        _clustering_record(c, {})
        for c in session.scalars(select(Clustering).order_by(Clustering.name).execution_options(populate_existing=True))
    ]


def save_silhouette_scan(session: Session, dataset_id: str, rows: Sequence[ScanRow]) -> None:
    """Replace a dataset's stored silhouette scan with ``rows``."""
    session.execute(
        delete(SilhouetteScan).where(SilhouetteScan.dataset_id == dataset_id),
        execution_options={"synchronize_session": False},
    )
    now = _now()
    if rows:
        session.execute(
            insert(SilhouetteScan),
            [
                {
                    "dataset_id": dataset_id,
                    "k": int(r.k),
                    "seed": int(r.seed),
                    "silhouette": float(r.silhouette),
                    "created_at": now,
                }
                for r in rows
            ],
        )


def silhouette_scan(session: Session, dataset_id: str | None = None) -> tuple[str | None, list[ScanRow]]:
    """(dataset id, rows by k) of a dataset's scan; without an id, of the latest scanned dataset.
    (None, []) when nothing is stored."""
    if dataset_id is None:
        dataset_id = session.scalar(
            select(SilhouetteScan.dataset_id).order_by(SilhouetteScan.created_at.desc()).limit(1)
        )
        if dataset_id is None:
            return None, []
    rows = [
        ScanRow(k=int(k), silhouette=float(s), seed=int(seed))
        for k, s, seed in session.execute(
            select(SilhouetteScan.k, SilhouetteScan.silhouette, SilhouetteScan.seed)
            .where(SilhouetteScan.dataset_id == dataset_id)
            .order_by(SilhouetteScan.k)
        )
    ]
    return dataset_id, rows
