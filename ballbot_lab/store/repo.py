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

from ballbot_lab.errors import UserError, closest
from ballbot_lab.store.models import (
    RUN_STATUSES,
    Artifact,
    EpisodeBodyForce,
    FreefallEpisode,
    Metric,
    Run,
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
class EpisodeRow:
    """Summary of one free-fall episode; ``body_max_fz`` maps body name to its peak Fz."""

    episode: int
    seed: int
    arms: str
    duration: float
    on_ground: bool
    flagged: bool
    flag_reason: str | None
    max_force_norm: float
    max_fz: float
    max_fz_body: str
    max_fz_body_id: int
    max_fz_time: float
    max_joint_yank: float
    max_momentum_change: float
    ball_max_fz: float
    impact_time: float | None
    body_max_fz: dict[str, float] = field(default_factory=dict)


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
            f"unknown run status '{status}': choose from {', '.join(RUN_STATUSES)}"
            + closest(status, RUN_STATUSES)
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
        update(Sweep)
        .where(Sweep.name == name)
        .values(source_path=source_path, source_text=source_text),
        execution_options={"synchronize_session": False},
    )
    return session.scalars(select(Sweep.id).where(Sweep.name == name)).one()


def register_runs(
    session: Session, sweep_id: int, runs: Sequence[tuple[str, str, str]]
) -> None:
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
            [
                {"sweep_id": sweep_id, "run_id": run_id, "position": position}
                for run_id, position in positions.items()
            ],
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
        stmt = stmt.join(SweepRun, SweepRun.run_id == Run.id).where(
            SweepRun.sweep_id == _sweep_id(session, sweep)
        )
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
) -> bool:
    """Atomically mark a run running for this host and process; False if someone else has it.

    Only a run currently in ``from_statuses`` is claimed. A successful claim also deletes any
    results left by an earlier, unfinished attempt (an interrupted run's partial metrics), so
    that the new attempt can write its own without clashing with the old ones.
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
        return False
    _delete_results(session, [run_id])
    return True


def heartbeat(session: Session, run_ids: Sequence[str]) -> None:
    """Stamp the running ones among ``run_ids`` as alive now."""
    now = _now()
    for chunk in _chunks(list(run_ids)):
        session.execute(
            update(Run)
            .where(Run.id.in_(chunk), Run.status == "running")
            .values(heartbeat_at=now),
            execution_options={"synchronize_session": False},
        )


def finish_run(
    session: Session, run_id: str, *, versions: dict[str, Any], run_dir: str | None
) -> bool:
    """Mark a running run done, with the versions it ran under; True if it was running.

    A run that is not running (already done, failed, re-queued) is left as it is: a late
    duplicate never overwrites a finished run.
    """
    now = _now()
    result = session.execute(
        update(Run)
        .where(Run.id == run_id, Run.status == "running")
        .values(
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


def fail_run(session: Session, run_id: str, error: str) -> bool:
    """Mark a running or queued run failed with ``error``; True if it changed."""
    result = session.execute(
        update(Run)
        .where(Run.id == run_id, Run.status.in_(["running", "queued"]))
        .values(status="failed", error=error, ended_at=_now()),
        execution_options={"synchronize_session": False},
    )
    return _rowcount(result) == 1


def interrupt_runs(session: Session, run_ids: Sequence[str]) -> int:
    """Mark the running ones among ``run_ids`` interrupted (claimable again); how many."""
    now = _now()
    changed = 0
    for chunk in _chunks(list(run_ids)):
        changed += _rowcount(
            session.execute(
                update(Run)
                .where(Run.id.in_(chunk), Run.status == "running")
                .values(status="interrupted", ended_at=now),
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
        ids.extend(
            session.scalars(
                select(Run.id).where(Run.id.in_(chunk), Run.status.in_(_REQUEUABLE))
            )
        )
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


# --------------------------------------------------------------------------- results


def add_metrics(session: Session, run_id: str, rows: Iterable[tuple[str, int, float]]) -> None:
    """Store (key, step, value) scalars of a run in one executemany; NaN is kept as NaN."""
    # Explicit conversions: numpy scalars (int64, float32, bool_) cannot be bound by sqlite3.
    params = [
        {"run_id": run_id, "key": str(key), "step": int(step), "value": float(value)}
        for key, step, value in rows
    ]
    if params:
        session.execute(insert(Metric), params)


def get_metrics(
    session: Session, run_id: str, key: str | None = None
) -> list[tuple[str, int, float]]:
    """(key, step, value) of a run, optionally of one key, ordered by key and step."""
    stmt = select(Metric.key, Metric.step, Metric.value).where(Metric.run_id == run_id)
    if key is not None:
        stmt = stmt.where(Metric.key == key)
    return [
        (k, int(step), float(value))
        for k, step, value in session.execute(stmt.order_by(Metric.key, Metric.step))
    ]


def delete_results_with_prefix(session: Session, run_id: str, prefixes: Sequence[str]) -> None:
    """Remove a run's metrics and artifacts whose key / name starts with one of `prefixes`
    (a re-evaluation replaces the evaluation rows and keeps the training curves)."""
    for prefix in prefixes:
        session.execute(delete(Metric).where(Metric.run_id == run_id, Metric.key.startswith(prefix, autoescape=True)))
        session.execute(delete(Artifact).where(Artifact.run_id == run_id,
                                               Artifact.name.startswith(prefix, autoescape=True)))


def metrics_of_runs(session: Session, run_ids: Sequence[str], prefix: str = "") -> dict[str, list[tuple[str, int, float]]]:
    """(key, step, value) rows of many runs at once, optionally only keys starting with `prefix`."""
    out: dict[str, list[tuple[str, int, float]]] = {r: [] for r in run_ids}
    for chunk in _chunks(list(run_ids)):
        stmt = select(Metric.run_id, Metric.key, Metric.step, Metric.value).where(Metric.run_id.in_(chunk))
        if prefix:
            stmt = stmt.where(Metric.key.startswith(prefix, autoescape=True))
        for run_id, key, step, value in session.execute(stmt.order_by(Metric.run_id, Metric.key, Metric.step)):
            out[run_id].append((key, int(step), float(value)))
    return out


def add_artifact(
    session: Session, run_id: str, name: str, path: str, sha256: str, size: int
) -> None:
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
