"""Chapter 4 clustering: pose datasets, pose features, clusterings, their labels, silhouette scans.

Revision ID: 0002
Revises: 0001
Create Date: 2025-02-01

Written by hand against models.py (a test compares the two); only adds tables, so a version 1
database keeps every row it had.
"""

from __future__ import annotations

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0002"
down_revision: str | Sequence[str] | None = "0001"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None

# Frozen copies: later revisions must not change what this one writes.
_VERSION = 2
_PREVIOUS = 1


def upgrade() -> None:
    """Create the clustering tables and record schema version 2."""
    op.create_table(
        "pose_datasets",
        sa.Column("id", sa.String(16), nullable=False),
        sa.Column("spec_json", sa.Text(), nullable=False),
        sa.Column("created_at", sa.DateTime(), nullable=False),
        sa.Column("complete", sa.Boolean(), nullable=False),
        sa.PrimaryKeyConstraint("id", name="pk_pose_datasets"),
    )
    op.create_table(
        "pose_features",
        sa.Column("dataset_id", sa.String(16), nullable=False),
        sa.Column("pose_id", sa.Integer(), autoincrement=False, nullable=False),
        sa.Column("shoulder_sagittal", sa.Double(), nullable=False),
        sa.Column("shoulder_frontal", sa.Double(), nullable=False),
        sa.Column("shoulder_transversal", sa.Double(), nullable=False),
        sa.Column("elbow", sa.Double(), nullable=False),
        sa.Column("episodes", sa.Integer(), nullable=False),
        sa.Column("flagged", sa.Integer(), nullable=False),
        sa.Column("time_mean", sa.Double(), nullable=True),
        sa.Column("time_median", sa.Double(), nullable=True),
        sa.Column("body_mean", sa.Double(), nullable=True),
        sa.Column("body_median", sa.Double(), nullable=True),
        sa.Column("force_mean", sa.Double(), nullable=True),
        sa.Column("force_p95", sa.Double(), nullable=True),
        sa.ForeignKeyConstraint(
            ["dataset_id"],
            ["pose_datasets.id"],
            name="fk_pose_features_dataset_id_pose_datasets",
            ondelete="CASCADE",
        ),
        sa.PrimaryKeyConstraint("dataset_id", "pose_id", name="pk_pose_features"),
    )
    op.create_table(
        "clusterings",
        sa.Column("id", sa.Integer(), autoincrement=True, nullable=False),
        sa.Column("name", sa.String(), nullable=False),
        sa.Column("dataset_id", sa.String(16), nullable=False),
        sa.Column("k", sa.Integer(), nullable=False),
        sa.Column("seed", sa.Integer(), nullable=False),
        sa.Column("silhouette", sa.Double(), nullable=False),
        sa.Column("created_at", sa.DateTime(), nullable=False),
        sa.Column("features_json", sa.Text(), nullable=False),
        sa.Column("scaler_mean_json", sa.Text(), nullable=False),
        sa.Column("scaler_std_json", sa.Text(), nullable=False),
        sa.Column("centroids_json", sa.Text(), nullable=False),
        sa.ForeignKeyConstraint(
            ["dataset_id"],
            ["pose_datasets.id"],
            name="fk_clusterings_dataset_id_pose_datasets",
            ondelete="CASCADE",
        ),
        sa.PrimaryKeyConstraint("id", name="pk_clusterings"),
        sa.UniqueConstraint("name", name="uq_clusterings_name"),
    )
    op.create_index("ix_clusterings_dataset_id", "clusterings", ["dataset_id"])
    op.create_table(
        "cluster_labels",
        sa.Column("clustering_id", sa.Integer(), nullable=False),
        sa.Column("pose_id", sa.Integer(), autoincrement=False, nullable=False),
        sa.Column("label", sa.Integer(), nullable=False),
        sa.ForeignKeyConstraint(
            ["clustering_id"],
            ["clusterings.id"],
            name="fk_cluster_labels_clustering_id_clusterings",
            ondelete="CASCADE",
        ),
        sa.PrimaryKeyConstraint("clustering_id", "pose_id", name="pk_cluster_labels"),
    )
    op.create_table(
        "silhouette_scans",
        sa.Column("dataset_id", sa.String(16), nullable=False),
        sa.Column("k", sa.Integer(), autoincrement=False, nullable=False),
        sa.Column("seed", sa.Integer(), nullable=False),
        sa.Column("silhouette", sa.Double(), nullable=False),
        sa.Column("created_at", sa.DateTime(), nullable=False),
        sa.ForeignKeyConstraint(
            ["dataset_id"],
            ["pose_datasets.id"],
            name="fk_silhouette_scans_dataset_id_pose_datasets",
            ondelete="CASCADE",
        ),
        sa.PrimaryKeyConstraint("dataset_id", "k", name="pk_silhouette_scans"),
    )
    op.execute(sa.text(f"UPDATE schema_info SET version = {_VERSION}"))


def downgrade() -> None:
    """Drop the clustering tables (children first) and go back to schema version 1."""
    for table in ("silhouette_scans", "cluster_labels", "clusterings", "pose_features", "pose_datasets"):
        op.drop_table(table)
    op.execute(sa.text(f"UPDATE schema_info SET version = {_PREVIOUS}"))
