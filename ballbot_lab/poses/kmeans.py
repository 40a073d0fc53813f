"""K-means on the pose features and the silhouette scan over k (thesis section 4.3.3).

Three features per pose: the median time of impact, the median body of impact and the 95th
percentile of the maximum contact force, each standardised to zero mean and unit variance over the
poses (the scaler is stored with the clustering), then clustered by seeded K-means
(scikit-learn). The silhouette score (eq. 4.2) rates each clustering; `scan` computes it for
k = 2, 4, ..., 68 and names the best k's.

A stored clustering is looked up by name (`k12` for k = 12); `clustering_grid` names the grid of
the dataset it was made from. `cluster_of` gives the cluster of any arm pose through the pose of
that grid whose joint intervals contain it (`poses.grid.pose_of`), the query the multi-policy and
the cluster-id observation of chapter 4 need.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import numpy as np
from sklearn.cluster import KMeans
from sklearn.metrics import silhouette_score
from sqlalchemy.orm import Session
from threadpoolctl import threadpool_limits

from ballbot_lab.core.errors import UserError
from ballbot_lab.poses.grid import N_POSES, pose_of
from ballbot_lab.poses.spec import stored_grid
from ballbot_lab.store import poses as store_poses
from ballbot_lab.store.poses import ClusteringRecord, PoseFeatureRow, ScanRow

FEATURES: tuple[str, ...] = ("time_median", "body_median", "force_p95")
"""The clustering features, attributes of `store_poses.PoseFeatureRow`."""
SCAN_KS: tuple[int, ...] = tuple(range(2, 70, 2))
"""k = 2, 4, ..., 68 (thesis)."""
N_INIT = 10
"""K-means restarts from different seeded centroids; the lowest within-cluster sum of squares wins."""
BEST_COUNT = 3
"""Best k's a scan names (the thesis examined three: 52, 12, 4)."""


@dataclass(frozen=True)
class ClusterFit:
    """One K-means clustering of a dataset's poses, not yet stored."""

    k: int
    seed: int
    pose_ids: np.ndarray
    """(n,) the poses clustered, in id order."""
    labels: np.ndarray
    """(n,) cluster 0..k-1 of each pose."""
    centroids: np.ndarray
    """(k, 3) in standardised units."""
    scaler_mean: np.ndarray
    scaler_std: np.ndarray
    silhouette: float


@dataclass(frozen=True)
class ScanResult:
    """A silhouette scan: one row per k, and the best k's, best first."""

    dataset_id: str
    rows: list[ScanRow]
    best: list[int]
    skipped: list[int]
    """k's left out: a dataset of n poses has silhouettes only for 2 <= k <= n - 1."""


def clustering_name(k: int) -> str:
    """The stored name of the clustering into k clusters: "k12"."""
    return f"k{k}"


def feature_matrix(rows: Sequence[PoseFeatureRow]) -> tuple[np.ndarray, np.ndarray]:
    """(pose ids (n,), features (n, 3) in FEATURES order) of a dataset's rows.

    Raises UserError if a pose has no features (all its episodes flagged): K-means needs every one.
    """
    ids = np.array([r.pose_id for r in rows], int)
    x = np.array([[getattr(r, f) for f in FEATURES] for r in rows], float).reshape(len(rows), len(FEATURES))
    bad = ids[~np.isfinite(x).all(axis=1)]
    if len(bad):
        raise UserError(
            f"poses {', '.join(map(str, bad[:10]))} have no features (every episode flagged); "
            "rebuild the dataset with `ballbot-lab cluster --rebuild`"
        )
    return ids, x


def standardise(x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(z, mean, std): each column to zero mean and unit variance; a constant column keeps std 1."""
    mean = x.mean(axis=0)
    std = x.std(axis=0)
    std = np.where(std > 0, std, 1.0)
    return (x - mean) / std, mean, std


def check_k(k: int, n_poses: int) -> None:
    """UserError unless 2 <= k <= n_poses - 1 (the silhouette needs two clusters and one pose more)."""
    if k < 2 or k > n_poses - 1:
        raise UserError(
            f"--k {k}: choose 2 <= k <= {n_poses - 1} (the dataset has {n_poses} poses; "
            "the silhouette needs at least 2 clusters and fewer clusters than poses)"
        )


def fit(rows: Sequence[PoseFeatureRow], k: int, seed: int = 0) -> ClusterFit:
    """K-means with k clusters on the standardised features, seeded: same rows and seed, same labels."""
    ids, x = feature_matrix(rows)
    check_k(k, len(ids))
    z, mean, std = standardise(x)
    # 625 points: OpenMP's thread start-up costs 100x the work itself (3 s instead of 0.03 s per fit)
    with threadpool_limits(1):
        km = KMeans(n_clusters=k, n_init=N_INIT, random_state=seed).fit(z)
    labels = km.labels_.astype(int)
    distinct = len(np.unique(labels))
    score = float(silhouette_score(z, labels)) if 2 <= distinct <= len(ids) - 1 else math.nan
    return ClusterFit(
        k=k,
        seed=seed,
        pose_ids=ids,
        labels=labels,
        centroids=km.cluster_centers_,
        scaler_mean=mean,
        scaler_std=std,
        silhouette=score,
    )


def cluster(session: Session, dataset_id: str, k: int, seed: int = 0, name: str | None = None) -> ClusteringRecord:
    """Cluster a stored dataset into k clusters and store it under `name` (default "k{k}"),
    replacing a clustering stored under that name."""
    rows = _complete_rows(session, dataset_id)
    result = fit(rows, k, seed)
    name = name or clustering_name(k)
    store_poses.save_clustering(
        session,
        name,
        dataset_id=dataset_id,
        k=k,
        seed=seed,
        silhouette=result.silhouette,
        features=FEATURES,
        scaler_mean=result.scaler_mean.tolist(),
        scaler_std=result.scaler_std.tolist(),
        centroids=result.centroids.tolist(),
        labels={int(p): int(lab) for p, lab in zip(result.pose_ids, result.labels, strict=True)},
    )
    stored = store_poses.get_clustering(session, name)
    assert stored is not None
    return stored


def best_ks(rows: Sequence[ScanRow], count: int = BEST_COUNT) -> list[int]:
    """The `count` k's of highest silhouette, best first (ties: the smaller k)."""
    ranked = sorted((r for r in rows if math.isfinite(r.silhouette)), key=lambda r: (-r.silhouette, r.k))
    return [r.k for r in ranked[:count]]


def scan(session: Session, dataset_id: str, ks: Iterable[int] = SCAN_KS, seed: int = 0) -> ScanResult:
    """Silhouette of the K-means clustering for every k in `ks`, stored (replacing the dataset's
    earlier scan); k's the dataset is too small for are skipped."""
    rows = _complete_rows(session, dataset_id)
    ks = sorted(set(ks))
    usable = [k for k in ks if 2 <= k <= len(rows) - 1]
    if not usable:
        raise UserError(f"no k of {ks} fits a dataset of {len(rows)} poses (need 2 <= k <= {len(rows) - 1})")
    scan_rows = [ScanRow(k=k, silhouette=fit(rows, k, seed).silhouette, seed=seed) for k in usable]
    store_poses.save_silhouette_scan(session, dataset_id, scan_rows)
    return ScanResult(
        dataset_id=dataset_id, rows=scan_rows, best=best_ks(scan_rows), skipped=[k for k in ks if k not in usable]
    )


def clustering_grid(session: Session, clustering: ClusteringRecord) -> str:
    """The grid of the dataset `clustering` was made from (`poses/grid.py`)."""
    record = store_poses.get_pose_dataset(session, clustering.dataset_id)
    if record is None:  # the clusterings table's foreign key keeps the dataset while a clustering exists
        raise UserError(f"clustering {clustering.name}: its dataset {clustering.dataset_id} is not stored")
    return stored_grid(record.spec["spec"])


def cluster_of(clustering: ClusteringRecord, angles14: np.ndarray, grid: str) -> int | np.ndarray:
    """The cluster of an arm pose, (14,) -> int, or of many, (n, 14) -> (n,): the label of the pose of
    `grid` (the clustering's, `clustering_grid`) whose joint intervals contain the left arm's
    shoulder and elbow angles.

    Raises UserError for a pose the clustering does not cover (a dataset of a subset of poses).
    """
    table = np.full(N_POSES, -1, int)
    for p, lab in clustering.labels.items():
        table[p] = lab
    ids = pose_of(angles14, grid)
    labels = table[ids]
    if np.any(labels < 0):
        missing = np.unique(np.asarray(ids)[np.asarray(labels) < 0])
        raise UserError(
            f"clustering {clustering.name} has no label for grid poses "
            f"{', '.join(map(str, missing[:10]))} (its dataset covers {len(clustering.labels)} poses)"
        )
    return int(labels) if np.ndim(labels) == 0 else labels


def _complete_rows(session: Session, dataset_id: str) -> list[PoseFeatureRow]:
    record = store_poses.get_pose_dataset(session, dataset_id)
    if record is None:
        raise UserError(f"no pose dataset {dataset_id} stored; build it with `ballbot-lab cluster --k K`")
    if not record.complete:
        raise UserError(
            f"pose dataset {dataset_id} is incomplete ({record.poses_stored} poses stored); "
            "run `ballbot-lab cluster --k K` to finish it"
        )
    return store_poses.pose_features(session, dataset_id)
