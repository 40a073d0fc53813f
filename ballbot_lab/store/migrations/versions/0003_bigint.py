"""64-bit episode seeds and artifact sizes, for PostgreSQL.

Revision ID: 0003
Revises: 0002
Create Date: 2026-12-14

A free-fall episode's seed is a 63-bit number (core/seeding.episode_seed) and an artifact may
pass 2 GiB: PostgreSQL's INTEGER holds 32 bits, so both become BIGINT there. SQLite's INTEGER
already holds 64 bits, and rebuilding the tables there (batch mode) would, with foreign keys on,
cascade-delete the per-body forces of every episode: SQLite is left as it is.
"""

from __future__ import annotations

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0003"
down_revision: str | Sequence[str] | None = "0002"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None

# Frozen copies: later revisions must not change what this one writes.
_VERSION = 3
_PREVIOUS = 2
_COLUMNS = (("freefall_episodes", "seed"), ("artifacts", "size"))


def upgrade() -> None:
    """Widen the columns on PostgreSQL and record schema version 3."""
    if op.get_bind().dialect.name == "postgresql":
        for table, column in _COLUMNS:
            op.alter_column(table, column, type_=sa.BigInteger(), existing_type=sa.Integer(), existing_nullable=False)
    op.execute(sa.text(f"UPDATE schema_info SET version = {_VERSION}"))


def downgrade() -> None:
    """Narrow them again (fails on PostgreSQL if a stored value needs 64 bits)."""
    if op.get_bind().dialect.name == "postgresql":
        for table, column in _COLUMNS:
            op.alter_column(table, column, type_=sa.Integer(), existing_type=sa.BigInteger(), existing_nullable=False)
    op.execute(sa.text(f"UPDATE schema_info SET version = {_PREVIOUS}"))
