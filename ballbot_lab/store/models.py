"""ORM tables of the results database.

Narrow tables with natural unique keys, metrics in long form (one row per run, key and step),
and a one-row ``schema_info`` table whose version the code checks before touching anything.
The Alembic migrations in ``migrations/versions`` must produce exactly these tables: a test
compares them.
"""

from __future__ import annotations

import math
import re
from datetime import UTC, datetime
from typing import Any

from sqlalchemy import (
    BigInteger,
    Boolean,
    CheckConstraint,
    DateTime,
    Dialect,
    Double,
    ForeignKey,
    ForeignKeyConstraint,
    Index,
    Integer,
    MetaData,
    String,
    Text,
    UniqueConstraint,
)
from sqlalchemy.dialects import sqlite
from sqlalchemy.orm import DeclarativeBase, Mapped, mapped_column
from sqlalchemy.types import TypeDecorator, TypeEngine

# Bump together with a new Alembic revision that writes the new number into schema_info.
SCHEMA_VERSION = 5

# A 64-bit integer: BIGINT on PostgreSQL; SQLite's INTEGER already holds 64 bits (migration 0003).
INT64 = BigInteger().with_variant(Integer(), "sqlite")

RUN_STATUSES: tuple[str, ...] = ("queued", "running", "done", "failed", "interrupted")

# Explicit constraint names: Alembic (and SQLite batch mode in later migrations) can only
# alter or drop a constraint it can name, and the names must agree across dialects.
NAMING_CONVENTION = {
    "ix": "ix_%(table_name)s_%(column_0_N_name)s",
    "uq": "uq_%(table_name)s_%(column_0_N_name)s",
    "ck": "ck_%(table_name)s_%(constraint_name)s",
    "fk": "fk_%(table_name)s_%(column_0_N_name)s_%(referred_table_name)s",
    "pk": "pk_%(table_name)s",
}


# SQLite has no date type: timestamps are text, here always in UTC with the offset written out, so
# that a value means the same instant to any reader and compares in time order as text. The
# pattern also reads the offset-less text of databases written before schema version 5.
_SQLITE_FORMAT = "%(year)04d-%(month)02d-%(day)02d %(hour)02d:%(minute)02d:%(second)02d.%(microsecond)06d+00:00"
_SQLITE_PATTERN = re.compile(r"(\d+)-(\d+)-(\d+) (\d+):(\d+):(\d+)(?:\.(\d+))?(?:\+00:00)?$")


class UTCDateTime(TypeDecorator[datetime]):
    """Timezone-aware UTC datetimes, stored with their time zone on every dialect.

    PostgreSQL: ``timestamp with time zone``. SQLite: text such as
    ``2026-12-16 14:20:01.123456+00:00``. A naive datetime is refused on write (local or UTC?);
    values read back are aware, in UTC, whatever the server's or session's time zone.
    """

    impl = DateTime(timezone=True)
    cache_ok = True

    def load_dialect_impl(self, dialect: Dialect) -> TypeEngine[Any]:
        if dialect.name == "sqlite":
            return dialect.type_descriptor(sqlite.DATETIME(storage_format=_SQLITE_FORMAT, regexp=_SQLITE_PATTERN))
        return dialect.type_descriptor(DateTime(timezone=True))

    def process_bind_param(self, value: datetime | None, dialect: Dialect) -> datetime | None:
        if value is None:
            return None
        if value.tzinfo is None:
            raise ValueError(f"naive datetime {value!r}: pass a timezone-aware datetime")
        return value.astimezone(UTC)

    def process_result_value(self, value: datetime | None, dialect: Dialect) -> datetime | None:
        if value is None:
            return None
        # SQLite hands back the UTC text parsed as naive; PostgreSQL an aware datetime in the
        # session's time zone.
        return value.replace(tzinfo=UTC) if value.tzinfo is None else value.astimezone(UTC)


class NanDouble(TypeDecorator[float]):
    """A double where NaN survives the round trip, stored as NULL.

    SQLite cannot store NaN (it silently turns it into NULL), and a diverged simulation does
    produce NaN; so NULL in such a column means NaN, on every dialect alike.
    """

    impl = Double
    cache_ok = True

    def process_bind_param(self, value: float | None, dialect: Dialect) -> float | None:
        if value is None:
            return None
        value = float(value)
        return None if math.isnan(value) else value

    def process_result_value(self, value: float | None, dialect: Dialect) -> float:
        return math.nan if value is None else float(value)


class Base(DeclarativeBase):
    """Declarative base with the shared naming convention."""

    metadata = MetaData(naming_convention=NAMING_CONVENTION)
    type_annotation_map: dict[Any, Any] = {datetime: UTCDateTime()}


class SchemaInfo(Base):
    """One row: the schema version this database is at."""

    __tablename__ = "schema_info"

    version: Mapped[int] = mapped_column(Integer, primary_key=True, autoincrement=False)


class Sweep(Base):
    """A sweep file as it was when last run; its runs are linked through ``sweep_runs``."""

    __tablename__ = "sweeps"

    id: Mapped[int] = mapped_column(Integer, primary_key=True, autoincrement=True)
    name: Mapped[str] = mapped_column(String, unique=True)
    source_path: Mapped[str] = mapped_column(String)
    source_text: Mapped[str] = mapped_column(Text)
    created_at: Mapped[datetime]


class Run(Base):
    """One experiment, keyed by the hash of its canonical spec so equal specs share results."""

    __tablename__ = "runs"
    __table_args__ = (
        CheckConstraint("status IN (" + ", ".join(f"'{s}'" for s in RUN_STATUSES) + ")", name="status"),
        Index(None, "status"),
    )

    id: Mapped[str] = mapped_column(String(16), primary_key=True)
    kind: Mapped[str] = mapped_column(String)
    spec_json: Mapped[str] = mapped_column(Text)
    status: Mapped[str] = mapped_column(String, default="queued")
    attempts: Mapped[int] = mapped_column(Integer, default=0)
    error: Mapped[str | None] = mapped_column(Text)
    host: Mapped[str | None] = mapped_column(String)
    pid: Mapped[int | None] = mapped_column(Integer)
    heartbeat_at: Mapped[datetime | None]
    started_at: Mapped[datetime | None]
    ended_at: Mapped[datetime | None]
    created_at: Mapped[datetime]
    versions_json: Mapped[str | None] = mapped_column(Text)
    # The run's folder relative to the run root (`store/files.py`), so that a copied or moved
    # database with its runs folder still finds its files; absolute only for rows migration 0005
    # found outside the run root it was given.
    run_dir: Mapped[str | None] = mapped_column(String)


class RunEvent(Base):
    """One entry of a run's history: something done to a stored run that its rows do not show
    (such as an evaluation that went ahead with a changed artifact), oldest first by id."""

    __tablename__ = "run_events"
    __table_args__ = (Index(None, "run_id"),)

    id: Mapped[int] = mapped_column(Integer, primary_key=True, autoincrement=True)
    run_id: Mapped[str] = mapped_column(String(16), ForeignKey("runs.id", ondelete="CASCADE"))
    at: Mapped[datetime]
    kind: Mapped[str] = mapped_column(String)
    detail: Mapped[str] = mapped_column(Text)


class SweepRun(Base):
    """Membership of a run in a sweep, with its order there; a run may be in several sweeps."""

    __tablename__ = "sweep_runs"
    # The primary key serves lookups by sweep; this one serves "which sweeps is this run in".
    __table_args__ = (Index(None, "run_id"),)

    sweep_id: Mapped[int] = mapped_column(ForeignKey("sweeps.id", ondelete="CASCADE"), primary_key=True)
    run_id: Mapped[str] = mapped_column(String(16), ForeignKey("runs.id", ondelete="CASCADE"), primary_key=True)
    position: Mapped[int] = mapped_column(Integer)


class Metric(Base):
    """One scalar of a run at one step (long form: new metrics need no schema change)."""

    __tablename__ = "metrics"
    __table_args__ = (
        UniqueConstraint("run_id", "key", "step"),
        Index(None, "run_id", "key"),
    )

    id: Mapped[int] = mapped_column(Integer, primary_key=True, autoincrement=True)
    run_id: Mapped[str] = mapped_column(String(16), ForeignKey("runs.id", ondelete="CASCADE"))
    key: Mapped[str] = mapped_column(String)
    step: Mapped[int] = mapped_column(Integer)
    # Nullable only because NULL is how NaN is stored (see NanDouble).
    value: Mapped[float] = mapped_column(NanDouble, nullable=True)


class Artifact(Base):
    """A file a run produced, by path relative to the run root, with its checksum."""

    __tablename__ = "artifacts"
    __table_args__ = (UniqueConstraint("run_id", "name"),)

    id: Mapped[int] = mapped_column(Integer, primary_key=True, autoincrement=True)
    run_id: Mapped[str] = mapped_column(String(16), ForeignKey("runs.id", ondelete="CASCADE"))
    name: Mapped[str] = mapped_column(String)
    path: Mapped[str] = mapped_column(String)
    sha256: Mapped[str] = mapped_column(String(64))
    size: Mapped[int] = mapped_column(INT64)
    created_at: Mapped[datetime]


class FreefallEpisode(Base):
    """Summary of one free-fall episode: peak contact forces and what flagged it.

    The measured maxima are NaN-able (NULL means NaN): a diverged episode is still recorded,
    flagged, rather than losing the whole run to a NOT NULL error.
    """

    __tablename__ = "freefall_episodes"

    run_id: Mapped[str] = mapped_column(String(16), ForeignKey("runs.id", ondelete="CASCADE"), primary_key=True)
    episode: Mapped[int] = mapped_column(Integer, primary_key=True, autoincrement=False)
    # 63-bit episode seeds (core/seeding.episode_seed).
    seed: Mapped[int] = mapped_column(INT64)
    arms: Mapped[str] = mapped_column(String)
    duration: Mapped[float] = mapped_column(NanDouble, nullable=True)
    on_ground: Mapped[bool] = mapped_column(Boolean)
    flagged: Mapped[bool] = mapped_column(Boolean)
    flag_reason: Mapped[str | None] = mapped_column(Text)
    max_force_norm: Mapped[float] = mapped_column(NanDouble, nullable=True)
    max_fz: Mapped[float] = mapped_column(NanDouble, nullable=True)
    max_fz_body: Mapped[str] = mapped_column(String)
    max_fz_body_id: Mapped[int] = mapped_column(Integer)
    max_fz_time: Mapped[float] = mapped_column(NanDouble, nullable=True)
    max_joint_yank: Mapped[float] = mapped_column(NanDouble, nullable=True)
    max_momentum_change: Mapped[float] = mapped_column(NanDouble, nullable=True)
    # Kept apart from max_fz: the ball carries the robot's weight, so it would dominate.
    ball_max_fz: Mapped[float] = mapped_column(NanDouble, nullable=True)
    # NULL here means "never hit the ground", not NaN: a plain double.
    impact_time: Mapped[float | None] = mapped_column(Double)


class EpisodeBodyForce(Base):
    """Peak vertical contact force per body within one free-fall episode."""

    __tablename__ = "episode_body_forces"
    __table_args__ = (
        ForeignKeyConstraint(
            ["run_id", "episode"],
            ["freefall_episodes.run_id", "freefall_episodes.episode"],
            ondelete="CASCADE",
        ),
    )

    run_id: Mapped[str] = mapped_column(String(16), primary_key=True)
    episode: Mapped[int] = mapped_column(Integer, primary_key=True, autoincrement=False)
    body: Mapped[str] = mapped_column(String, primary_key=True)
    max_fz: Mapped[float] = mapped_column(NanDouble, nullable=True)


class PoseDataset(Base):
    """The chapter 4 free-fall dataset of one `PoseDatasetSpec`, keyed by the spec's run id.

    ``complete`` turns true once every pose of the spec has its features; until then a build
    resumes from the poses missing in ``pose_features``.
    """

    __tablename__ = "pose_datasets"

    id: Mapped[str] = mapped_column(String(16), primary_key=True)
    spec_json: Mapped[str] = mapped_column(Text)
    created_at: Mapped[datetime]
    complete: Mapped[bool] = mapped_column(Boolean, default=False)


class PoseFeature(Base):
    """Free-fall statistics of one grid pose over its episodes (thesis section 4.3.3).

    Times are seconds to the maximum contact force, bodies are MuJoCo body ids, forces newtons.
    NaN-able (NULL means NaN): a pose whose episodes were all flagged has no statistics.
    """

    __tablename__ = "pose_features"

    dataset_id: Mapped[str] = mapped_column(
        String(16), ForeignKey("pose_datasets.id", ondelete="CASCADE"), primary_key=True
    )
    pose_id: Mapped[int] = mapped_column(Integer, primary_key=True, autoincrement=False)
    shoulder_sagittal: Mapped[float] = mapped_column(Double)
    shoulder_frontal: Mapped[float] = mapped_column(Double)
    shoulder_transversal: Mapped[float] = mapped_column(Double)
    elbow: Mapped[float] = mapped_column(Double)
    episodes: Mapped[int] = mapped_column(Integer)
    flagged: Mapped[int] = mapped_column(Integer)
    time_mean: Mapped[float] = mapped_column(NanDouble, nullable=True)
    time_median: Mapped[float] = mapped_column(NanDouble, nullable=True)
    body_mean: Mapped[float] = mapped_column(NanDouble, nullable=True)
    body_median: Mapped[float] = mapped_column(NanDouble, nullable=True)
    force_mean: Mapped[float] = mapped_column(NanDouble, nullable=True)
    force_p95: Mapped[float] = mapped_column(NanDouble, nullable=True)


class Clustering(Base):
    """A K-means clustering of a pose dataset, by name (``k12``); its labels are in cluster_labels.

    The JSON columns hold lists: the feature names, the standardising scaler (mean and std per
    feature) and the centroids in standardised units, one list per cluster.
    """

    __tablename__ = "clusterings"
    __table_args__ = (Index(None, "dataset_id"),)

    id: Mapped[int] = mapped_column(Integer, primary_key=True, autoincrement=True)
    name: Mapped[str] = mapped_column(String, unique=True)
    dataset_id: Mapped[str] = mapped_column(String(16), ForeignKey("pose_datasets.id", ondelete="CASCADE"))
    k: Mapped[int] = mapped_column(Integer)
    seed: Mapped[int] = mapped_column(Integer)
    silhouette: Mapped[float] = mapped_column(Double)
    created_at: Mapped[datetime]
    features_json: Mapped[str] = mapped_column(Text)
    scaler_mean_json: Mapped[str] = mapped_column(Text)
    scaler_std_json: Mapped[str] = mapped_column(Text)
    centroids_json: Mapped[str] = mapped_column(Text)


class ClusterLabel(Base):
    """The cluster (0..k-1) of one pose in one clustering."""

    __tablename__ = "cluster_labels"

    clustering_id: Mapped[int] = mapped_column(ForeignKey("clusterings.id", ondelete="CASCADE"), primary_key=True)
    pose_id: Mapped[int] = mapped_column(Integer, primary_key=True, autoincrement=False)
    label: Mapped[int] = mapped_column(Integer)


class SilhouetteScan(Base):
    """Silhouette score of the K-means clustering of a dataset into k clusters (one scan row)."""

    __tablename__ = "silhouette_scans"

    dataset_id: Mapped[str] = mapped_column(
        String(16), ForeignKey("pose_datasets.id", ondelete="CASCADE"), primary_key=True
    )
    k: Mapped[int] = mapped_column(Integer, primary_key=True, autoincrement=False)
    seed: Mapped[int] = mapped_column(Integer)
    silhouette: Mapped[float] = mapped_column(Double)
    created_at: Mapped[datetime]


class Calibration(Base):
    """A fit of the model's unknowns to measurements (`ballbot-lab calibrate`), by name.

    `params_json` holds the fitted spec fields (a dict), `residuals_json` one entry per target cell
    (configuration, metric, target value, ours, relative error), `settings_json` how it was fitted
    (trials, falls per configuration, physics rate, optimiser, seed), `versions_json` the code.
    """

    __tablename__ = "calibrations"

    id: Mapped[int] = mapped_column(Integer, primary_key=True, autoincrement=True)
    name: Mapped[str] = mapped_column(String, unique=True)
    target: Mapped[str] = mapped_column(String)
    objective: Mapped[float] = mapped_column(Double)
    params_json: Mapped[str] = mapped_column(Text)
    residuals_json: Mapped[str] = mapped_column(Text)
    settings_json: Mapped[str] = mapped_column(Text)
    versions_json: Mapped[str] = mapped_column(Text)
    created_at: Mapped[datetime]
