"""Chapter 4 tables: pose datasets, pose features, clusterings, their labels, silhouette scans.

Every function takes the caller's Session and returns plain frozen records.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass, field
from datetime import datetime
from typing import Any

from sqlalchemy import delete, func, insert, select, update
from sqlalchemy.orm import Session

from ballbot_lab.store._common import _chunks, _insert_ignoring_conflicts, _now
from ballbot_lab.store.models import Clustering, ClusterLabel, PoseDataset, PoseFeature, SilhouetteScan

_POSE_JOINT_COLUMNS = ("shoulder_sagittal", "shoulder_frontal", "shoulder_transversal", "elbow")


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
