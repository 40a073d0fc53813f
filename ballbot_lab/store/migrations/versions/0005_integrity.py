"""Run folders relative to the run root, timestamps with their time zone, a history per run.

Revision ID: 0005
Revises: 0004
Create Date: 2026-12-16

Run folders. Until now `runs.run_dir` held the absolute path the run was written under, so a copied
database (with a copy of its runs folder) still pointed at the original's files, and `evaluate` on
the copy wrote into the original. From here on it is relative to the run root (`store/files.py`),
resolved against `--run-root` or the default root (`runs/` beside a SQLite file). The run root this
migration relativises against is the one `ballbot-lab db upgrade` was given (`--run-root`, default
as for every command); run through the plain `alembic` command it is `runs/` beside a SQLite file,
and on PostgreSQL no root at all (every row is left as it is).

- A row whose absolute folder lies under that root becomes the relative path below it (normally the
  run id), so it moves with the root.
- A row whose folder lies elsewhere (a run written with another `--run-root`) keeps its absolute
  path and stays readable from there: `show`, `render` and `report` read its files where they are.
  `evaluate` writes only under the run root it is given, so it refuses such a run until it is given
  the run root the folder lies in (`--run-root`). Each such row gets an entry in its history saying
  so (`ballbot-lab show`).

Artifact paths were already relative to the run root and are unchanged.

Timestamps. Every timestamp column becomes `timestamp with time zone` on PostgreSQL (the stored
values were naive UTC and are read as UTC). SQLite has no such type: its text values get their
offset written out (`+00:00`) in place, without rebuilding a table (which, with foreign keys on,
would cascade-delete child rows; see 0003).

History. A new table `run_events` (run, time, kind, detail) records what was done to a stored run
beyond its rows, e.g. an evaluation that used an artifact whose checksum had changed.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from datetime import UTC, datetime
from pathlib import Path, PurePosixPath

import sqlalchemy as sa
from alembic import context, op

revision: str = "0005"
down_revision: str | Sequence[str] | None = "0004"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None

# Frozen copies: later revisions must not change what this one writes.
_VERSION = 5
_PREVIOUS = 4
_TIMESTAMPS = (
    ("sweeps", "created_at", False),
    ("runs", "heartbeat_at", True),
    ("runs", "started_at", True),
    ("runs", "ended_at", True),
    ("runs", "created_at", False),
    ("artifacts", "created_at", False),
    ("pose_datasets", "created_at", False),
    ("clusterings", "created_at", False),
    ("silhouette_scans", "created_at", False),
    ("calibrations", "created_at", False),
)
_UTC_SUFFIX = "+00:00"
_KEPT_ABSOLUTE = "run_dir_kept_absolute"


def _run_root(bind: sa.Connection) -> Path | None:
    """The run root to relativise against: the caller's, else runs/ beside a SQLite file; None when
    emitting SQL offline (`alembic upgrade --sql`), which cannot read the rows to rewrite."""
    if context.is_offline_mode():
        return None
    given = context.config.attributes.get("run_root")
    if given:
        return Path(given)
    if bind.dialect.name == "sqlite":
        for _, name, file in bind.exec_driver_sql("PRAGMA database_list"):
            if name == "main" and file:
                return Path(os.path.realpath(file)).parent / "runs"
    return None


def _now(bind: sa.Connection) -> object:
    now = datetime.now(UTC)
    if bind.dialect.name == "sqlite":
        return now.strftime("%Y-%m-%d %H:%M:%S.%f") + _UTC_SUFFIX
    return now


def upgrade() -> None:
    """Create run_events, relativise run_dir, zone the timestamps, record schema version 5."""
    bind = op.get_bind()
    sqlite = bind.dialect.name == "sqlite"
    op.create_table(
        "run_events",
        sa.Column("id", sa.Integer(), autoincrement=True, nullable=False),
        sa.Column("run_id", sa.String(16), nullable=False),
        sa.Column("at", sa.DateTime(timezone=True), nullable=False),
        sa.Column("kind", sa.String(), nullable=False),
        sa.Column("detail", sa.Text(), nullable=False),
        sa.ForeignKeyConstraint(["run_id"], ["runs.id"], name="fk_run_events_run_id_runs", ondelete="CASCADE"),
        sa.PrimaryKeyConstraint("id", name="pk_run_events"),
    )
    op.create_index("ix_run_events_run_id", "run_events", ["run_id"])

    for table, column, nullable in _TIMESTAMPS:
        if sqlite:
            op.execute(
                sa.text(
                    f"UPDATE {table} SET {column} = {column} || :suffix "
                    f"WHERE {column} IS NOT NULL AND {column} NOT LIKE :pattern"
                ).bindparams(suffix=_UTC_SUFFIX, pattern=f"%{_UTC_SUFFIX}")
            )
        elif bind.dialect.name == "postgresql":
            op.alter_column(
                table,
                column,
                type_=sa.DateTime(timezone=True),
                existing_type=sa.DateTime(),
                existing_nullable=nullable,
                postgresql_using=f"{column} AT TIME ZONE 'UTC'",
            )

    root = _run_root(bind)
    if root is not None:
        runs = sa.table("runs", sa.column("id", sa.String), sa.column("run_dir", sa.String))
        events = sa.table("run_events", sa.column("run_id"), sa.column("at"), sa.column("kind"), sa.column("detail"))
        relative, kept = [], []
        for run_id, run_dir in bind.execute(sa.select(runs.c.id, runs.c.run_dir).where(runs.c.run_dir.is_not(None))):
            path = Path(run_dir)
            if not path.is_absolute():
                continue
            if path.is_relative_to(root):
                relative.append({"rid": run_id, "rel": PurePosixPath(path.relative_to(root)).as_posix() or "."})
            else:
                kept.append(
                    {
                        "run_id": run_id,
                        "at": _now(bind),
                        "kind": _KEPT_ABSOLUTE,
                        "detail": (
                            f"migration 0005: the run's folder {path} is outside the run root {root}; it is read "
                            f"from there, and `evaluate` writes into it only with --run-root {path.parent}"
                        ),
                    }
                )
        if relative:
            bind.execute(
                sa.update(runs).where(runs.c.id == sa.bindparam("rid")).values(run_dir=sa.bindparam("rel")), relative
            )
        if kept:
            bind.execute(sa.insert(events), kept)
    op.execute(sa.text(f"UPDATE schema_info SET version = {_VERSION}"))


def downgrade() -> None:
    """Absolute run folders again (where a run root is known), naive UTC timestamps, no history."""
    bind = op.get_bind()
    root = _run_root(bind)
    if root is not None:
        runs = sa.table("runs", sa.column("id", sa.String), sa.column("run_dir", sa.String))
        rows = [
            {"rid": run_id, "abs": str(root / run_dir)}
            for run_id, run_dir in bind.execute(sa.select(runs.c.id, runs.c.run_dir).where(runs.c.run_dir.is_not(None)))
            if not Path(run_dir).is_absolute()
        ]
        if rows:
            bind.execute(
                sa.update(runs).where(runs.c.id == sa.bindparam("rid")).values(run_dir=sa.bindparam("abs")), rows
            )
    for table, column, nullable in _TIMESTAMPS:
        if bind.dialect.name == "sqlite":
            op.execute(
                sa.text(
                    f"UPDATE {table} SET {column} = substr({column}, 1, length({column}) - {len(_UTC_SUFFIX)}) "
                    f"WHERE {column} LIKE :pattern"
                ).bindparams(pattern=f"%{_UTC_SUFFIX}")
            )
        elif bind.dialect.name == "postgresql":
            op.alter_column(
                table,
                column,
                type_=sa.DateTime(),
                existing_type=sa.DateTime(timezone=True),
                existing_nullable=nullable,
                postgresql_using=f"{column} AT TIME ZONE 'UTC'",
            )
    op.drop_index("ix_run_events_run_id", table_name="run_events")
    op.drop_table("run_events")
    op.execute(sa.text(f"UPDATE schema_info SET version = {_PREVIOUS}"))
