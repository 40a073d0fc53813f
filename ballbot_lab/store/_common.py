"""Helpers the store modules share: the clock, chunked IN lists, row counts, conflict-free inserts,
and clearing what a run produced before it starts again.

Private to the store package; it imports only the models, so every store module may use it.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from datetime import UTC, datetime
from typing import Any, TypeVar

from sqlalchemy import CursorResult, Insert, delete, insert
from sqlalchemy.orm import Session

from ballbot_lab.store.models import Artifact, EpisodeBodyForce, FreefallEpisode, Metric

# Ids per IN (...) list: well below the bound-parameter limit of older SQLite builds (999).
_CHUNK = 500

_T = TypeVar("_T")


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


def _delete_results(session: Session, run_ids: Sequence[str]) -> None:
    """Remove everything a run produced, so that it can start again from a clean slate."""
    for chunk in _chunks(run_ids):
        # Children first: does not rely on ON DELETE CASCADE being enforced.
        for model in (EpisodeBodyForce, FreefallEpisode, Metric, Artifact):
            session.execute(
                delete(model).where(model.run_id.in_(chunk)),
                execution_options={"synchronize_session": False},
            )
