"""The `cluster` command's tables: a stored clustering (sizes and mean features per cluster, its
members) and a silhouette scan; store rows -> DataFrame / lines."""

from __future__ import annotations

import math
from collections.abc import Iterable

import numpy as np
import pandas as pd

from ballbot_lab.poses.grid import GRID_SUFFIXES, get_pose, grid_values
from ballbot_lab.poses.kmeans import ScanResult
from ballbot_lab.store.poses import ClusteringRecord, PoseFeatureRow

TITLE = "Clusters of {}, highest contact force first"


def cluster_table(record: ClusteringRecord, rows: list[PoseFeatureRow]) -> pd.DataFrame:
    """One row per cluster: size and mean features, the clusters by decreasing p95 force."""
    by_pose = {r.pose_id: r for r in rows}
    out = []
    for label in range(record.k):
        members = [by_pose[p] for p, lab in record.labels.items() if lab == label and p in by_pose]
        out.append(
            {
                "cluster": label,
                "poses": len(members),
                "time of impact (median, s)": _mean(r.time_median for r in members),
                "body of impact (median id)": _mean(r.body_median for r in members),
                "max F_z p95 (N)": _mean(r.force_p95 for r in members),
                "max F_z mean (N)": _mean(r.force_mean for r in members),
            }
        )
    frame = pd.DataFrame(out).sort_values("max F_z p95 (N)", ascending=False, kind="stable")
    formats = {
        "time of impact (median, s)": "{:.3f}",
        "body of impact (median id)": "{:.1f}",
        "max F_z p95 (N)": "{:.0f}",
        "max F_z mean (N)": "{:.0f}",
    }
    return frame.assign(**{column: frame[column].map(f.format) for column, f in formats.items()})


def cluster_header(record: ClusteringRecord, poses: int, grid: str) -> str:
    """One line naming a stored clustering and the grid of its dataset."""
    return (
        f"clustering {record.name}: k = {record.k}, seed {record.seed}, silhouette {record.silhouette:.3f}, "
        f"dataset {record.dataset_id} ({poses} poses, {grid} grid), made {record.created_at:%Y-%m-%d %H:%M} UTC"
    )


def member_lines(record: ClusteringRecord, grid: str) -> list[str]:
    """The grid legend (of `grid`, the clustering's dataset's), then each cluster's member poses as
    id[abcd] (grid index of each joint)."""
    values = np.degrees(grid_values(grid))
    lines = [
        "Members as id[abcd]: grid index a..d of "
        + ", ".join(GRID_SUFFIXES)
        + f"; values of the {grid} grid in degrees:"
    ]
    lines += [
        f"  {joint}: " + "  ".join(f"{i}={v:.0f}" for i, v in enumerate(values[j]))
        for j, joint in enumerate(GRID_SUFFIXES)
    ]
    for label in range(record.k):
        members = sorted(p for p, lab in record.labels.items() if lab == label)
        compact = " ".join(f"{p}[{''.join(map(str, get_pose(p, grid).indices))}]" for p in members)
        lines.append(f"cluster {label} ({len(members)} poses): {compact}")
    return lines


def scan_table(result: ScanResult, poses: int, seed: int, grid: str) -> tuple[pd.DataFrame, list[str]]:
    """The silhouette per k, and notes naming the best k's, the skipped ones and the dataset."""
    frame = pd.DataFrame({"k": [r.k for r in result.rows], "silhouette": [f"{r.silhouette:.4f}" for r in result.rows]})
    score = {r.k: r.silhouette for r in result.rows}
    notes = [
        f"best k: {', '.join(map(str, result.best))} (silhouette {', '.join(f'{score[b]:.3f}' for b in result.best)})"
    ]
    if result.skipped:
        notes.append(f"skipped k = {', '.join(map(str, result.skipped))}: the dataset has {poses} poses")
    notes.append(f"dataset {result.dataset_id} ({grid} grid), K-means seed {seed}; stored")
    return frame, notes


def _mean(values: Iterable[float]) -> float:
    xs = [float(v) for v in values]
    return float(np.mean(xs)) if xs else math.nan
