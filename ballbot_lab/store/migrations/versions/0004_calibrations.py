"""Calibrations: fits of the model's unknowns to the thesis' measurements.

Revision ID: 0004
Revises: 0003
Create Date: 2026-12-15

Only adds a table, so a version 3 database keeps every row it had.
"""

from __future__ import annotations

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0004"
down_revision: str | Sequence[str] | None = "0003"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None

# Frozen copies: later revisions must not change what this one writes.
_VERSION = 4
_PREVIOUS = 3


def upgrade() -> None:
    """Create the calibrations table and record schema version 4."""
    op.create_table(
        "calibrations",
        sa.Column("id", sa.Integer(), autoincrement=True, nullable=False),
        sa.Column("name", sa.String(), nullable=False),
        sa.Column("target", sa.String(), nullable=False),
        sa.Column("objective", sa.Double(), nullable=False),
        sa.Column("params_json", sa.Text(), nullable=False),
        sa.Column("residuals_json", sa.Text(), nullable=False),
        sa.Column("settings_json", sa.Text(), nullable=False),
        sa.Column("versions_json", sa.Text(), nullable=False),
        sa.Column("created_at", sa.DateTime(), nullable=False),
        sa.PrimaryKeyConstraint("id", name="pk_calibrations"),
        sa.UniqueConstraint("name", name="uq_calibrations_name"),
    )
    op.execute(sa.text(f"UPDATE schema_info SET version = {_VERSION}"))


def downgrade() -> None:
    """Drop the table again."""
    op.drop_table("calibrations")
    op.execute(sa.text(f"UPDATE schema_info SET version = {_PREVIOUS}"))
