"""Initial schema: sweeps, runs, metrics, artifacts, free-fall episodes.

Revision ID: 0001
Revises:
Create Date: 2025-01-01

Written by hand against models.py (a test compares the two). Types are the plain sa ones the
models' TypeDecorators wrap (UTCDateTime -> DateTime, NanDouble -> Double), so this file does
not change when the Python side of a type does.
"""

from __future__ import annotations

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0001"
down_revision: str | Sequence[str] | None = None
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None

# Frozen copy: later revisions must not change what this one creates.
_VERSION = 1
_STATUSES = ("queued", "running", "done", "failed", "interrupted")


def upgrade() -> None:
    """Create every table and record schema version 1."""
    schema_info = op.create_table(
        "schema_info",
        sa.Column("version", sa.Integer(), autoincrement=False, nullable=False),
        sa.PrimaryKeyConstraint("version", name="pk_schema_info"),
    )
    op.create_table(
        "sweeps",
        sa.Column("id", sa.Integer(), autoincrement=True, nullable=False),
        sa.Column("name", sa.String(), nullable=False),
        sa.Column("source_path", sa.String(), nullable=False),
        sa.Column("source_text", sa.Text(), nullable=False),
        sa.Column("created_at", sa.DateTime(), nullable=False),
        sa.PrimaryKeyConstraint("id", name="pk_sweeps"),
        sa.UniqueConstraint("name", name="uq_sweeps_name"),
    )
    op.create_table(
        "runs",
        sa.Column("id", sa.String(16), nullable=False),
        sa.Column("kind", sa.String(), nullable=False),
        sa.Column("spec_json", sa.Text(), nullable=False),
        sa.Column("status", sa.String(), nullable=False),
        sa.Column("attempts", sa.Integer(), nullable=False),
        sa.Column("error", sa.Text(), nullable=True),
        sa.Column("host", sa.String(), nullable=True),
        sa.Column("pid", sa.Integer(), nullable=True),
        sa.Column("heartbeat_at", sa.DateTime(), nullable=True),
        sa.Column("started_at", sa.DateTime(), nullable=True),
        sa.Column("ended_at", sa.DateTime(), nullable=True),
        sa.Column("created_at", sa.DateTime(), nullable=False),
        sa.Column("versions_json", sa.Text(), nullable=True),
        sa.Column("run_dir", sa.String(), nullable=True),
        sa.CheckConstraint(
            "status IN (" + ", ".join(f"'{s}'" for s in _STATUSES) + ")",
            name="ck_runs_status",
        ),
        sa.PrimaryKeyConstraint("id", name="pk_runs"),
    )
    op.create_index("ix_runs_status", "runs", ["status"])
    op.create_table(
        "sweep_runs",
        sa.Column("sweep_id", sa.Integer(), nullable=False),
        sa.Column("run_id", sa.String(16), nullable=False),
        sa.Column("position", sa.Integer(), nullable=False),
        sa.ForeignKeyConstraint(["sweep_id"], ["sweeps.id"], name="fk_sweep_runs_sweep_id_sweeps", ondelete="CASCADE"),
        sa.ForeignKeyConstraint(["run_id"], ["runs.id"], name="fk_sweep_runs_run_id_runs", ondelete="CASCADE"),
        sa.PrimaryKeyConstraint("sweep_id", "run_id", name="pk_sweep_runs"),
    )
    op.create_index("ix_sweep_runs_run_id", "sweep_runs", ["run_id"])
    op.create_table(
        "metrics",
        sa.Column("id", sa.Integer(), autoincrement=True, nullable=False),
        sa.Column("run_id", sa.String(16), nullable=False),
        sa.Column("key", sa.String(), nullable=False),
        sa.Column("step", sa.Integer(), nullable=False),
        sa.Column("value", sa.Double(), nullable=True),
        sa.ForeignKeyConstraint(["run_id"], ["runs.id"], name="fk_metrics_run_id_runs", ondelete="CASCADE"),
        sa.PrimaryKeyConstraint("id", name="pk_metrics"),
        sa.UniqueConstraint("run_id", "key", "step", name="uq_metrics_run_id_key_step"),
    )
    op.create_index("ix_metrics_run_id_key", "metrics", ["run_id", "key"])
    op.create_table(
        "artifacts",
        sa.Column("id", sa.Integer(), autoincrement=True, nullable=False),
        sa.Column("run_id", sa.String(16), nullable=False),
        sa.Column("name", sa.String(), nullable=False),
        sa.Column("path", sa.String(), nullable=False),
        sa.Column("sha256", sa.String(64), nullable=False),
        sa.Column("size", sa.Integer(), nullable=False),
        sa.Column("created_at", sa.DateTime(), nullable=False),
        sa.ForeignKeyConstraint(["run_id"], ["runs.id"], name="fk_artifacts_run_id_runs", ondelete="CASCADE"),
        sa.PrimaryKeyConstraint("id", name="pk_artifacts"),
        sa.UniqueConstraint("run_id", "name", name="uq_artifacts_run_id_name"),
    )
    op.create_table(
        "freefall_episodes",
        sa.Column("run_id", sa.String(16), nullable=False),
        sa.Column("episode", sa.Integer(), autoincrement=False, nullable=False),
        sa.Column("seed", sa.Integer(), nullable=False),
        sa.Column("arms", sa.String(), nullable=False),
        sa.Column("duration", sa.Double(), nullable=True),
        sa.Column("on_ground", sa.Boolean(), nullable=False),
        sa.Column("flagged", sa.Boolean(), nullable=False),
        sa.Column("flag_reason", sa.Text(), nullable=True),
        sa.Column("max_force_norm", sa.Double(), nullable=True),
        sa.Column("max_fz", sa.Double(), nullable=True),
        sa.Column("max_fz_body", sa.String(), nullable=False),
        sa.Column("max_fz_body_id", sa.Integer(), nullable=False),
        sa.Column("max_fz_time", sa.Double(), nullable=True),
        sa.Column("max_joint_yank", sa.Double(), nullable=True),
        sa.Column("max_momentum_change", sa.Double(), nullable=True),
        sa.Column("ball_max_fz", sa.Double(), nullable=True),
        sa.Column("impact_time", sa.Double(), nullable=True),
        sa.ForeignKeyConstraint(["run_id"], ["runs.id"], name="fk_freefall_episodes_run_id_runs", ondelete="CASCADE"),
        sa.PrimaryKeyConstraint("run_id", "episode", name="pk_freefall_episodes"),
    )
    op.create_table(
        "episode_body_forces",
        sa.Column("run_id", sa.String(16), nullable=False),
        sa.Column("episode", sa.Integer(), autoincrement=False, nullable=False),
        sa.Column("body", sa.String(), nullable=False),
        sa.Column("max_fz", sa.Double(), nullable=True),
        sa.ForeignKeyConstraint(
            ["run_id", "episode"],
            ["freefall_episodes.run_id", "freefall_episodes.episode"],
            name="fk_episode_body_forces_run_id_episode_freefall_episodes",
            ondelete="CASCADE",
        ),
        sa.PrimaryKeyConstraint("run_id", "episode", "body", name="pk_episode_body_forces"),
    )
    op.bulk_insert(schema_info, [{"version": _VERSION}])


def downgrade() -> None:
    """Drop everything (children first)."""
    for table in (
        "episode_body_forces",
        "freefall_episodes",
        "artifacts",
        "metrics",
        "sweep_runs",
        "runs",
        "sweeps",
        "schema_info",
    ):
        op.drop_table(table)
