"""Chapter 4 figures: the silhouette score against k, and the pose features coloured by cluster.

Pure functions: rows in, `matplotlib.figure.Figure` out, built on `Figure` with an Agg canvas and
never through pyplot (see `figures.py`). `ch4_figure` reads what they need from the store.
"""

from __future__ import annotations

import math
import re
from collections.abc import Sequence

import matplotlib
import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from sqlalchemy.orm import Session

from ballbot_lab.core.errors import UserError
from ballbot_lab.poses.kmeans import BEST_COUNT, best_ks, feature_matrix
from ballbot_lab.store import poses as store_poses
from ballbot_lab.store.poses import ScanRow

FIGURE_NAMES = ("silhouette", "clusters-k<K>")
"""What `ch4_figure` draws: the stored scan, or the stored clustering kK (clusters-k12)."""

_AXES = ("median time of impact [s]", "median body of impact [body id]", "95th percentile of max F_z [N]")
_PAIRS = ((0, 2), (1, 2), (0, 1))


def silhouette_figure(rows: Sequence[ScanRow], best: int = BEST_COUNT) -> Figure:
    """Silhouette score against the number of clusters k, the `best` highest k's marked."""
    fig = Figure(figsize=(7.0, 4.0), layout="constrained")
    FigureCanvasAgg(fig)
    ax = fig.subplots()
    rows = sorted(rows, key=lambda r: r.k)
    ks = [r.k for r in rows]
    scores = [r.silhouette for r in rows]
    ax.plot(ks, scores, marker="o", markersize=4, linewidth=1.2, color="tab:blue")
    for rank, k in enumerate(best_ks(rows, best), start=1):
        s = next(r.silhouette for r in rows if r.k == k)
        ax.plot([k], [s], marker="o", markersize=9, markerfacecolor="none", color="tab:red")
        ax.annotate(f"#{rank}: k = {k}", (k, s), textcoords="offset points", xytext=(4, 8), fontsize=8, color="tab:red")
    ax.set_xlabel("number of clusters k")
    ax.set_ylabel("silhouette score")
    ax.set_title("Silhouette score of K-means on the pose features (thesis section 4.3.3)", fontsize=10)
    if ks:
        ax.set_xticks(ks[:: max(1, math.ceil(len(ks) / 17))])
    ax.grid(alpha=0.3)
    return fig


def cluster_scatter_figure(features: np.ndarray, labels: np.ndarray, k: int) -> Figure:
    """The poses in feature space, pairwise, coloured by cluster.

    `features`: (n, 3) median time of impact, median body of impact, 95th percentile of the
    maximum contact force (kmeans.FEATURES order), in their own units; `labels`: (n,) 0..k-1.
    """
    x = np.asarray(features, float)
    lab = np.asarray(labels, int)
    if x.ndim != 2 or x.shape[1] != len(_AXES) or len(lab) != len(x):
        raise ValueError(f"features must be (n, 3) and labels (n,), got {x.shape} and {lab.shape}")
    fig = Figure(figsize=(14.0, 4.6), layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(1, len(_PAIRS))
    cmap = matplotlib.colormaps["tab10" if k <= 10 else "tab20" if k <= 20 else "turbo"]
    colors = [cmap(i % cmap.N) if k <= 20 else cmap(i / max(1, k - 1)) for i in range(k)]
    for ax, (i, j) in zip(axes, _PAIRS):
        for c in range(k):
            m = lab == c
            if m.any():
                ax.scatter(
                    x[m, i], x[m, j], s=14, color=colors[c], alpha=0.75, edgecolors="none", label=f"{c} ({m.sum()})"
                )
        ax.set_xlabel(_AXES[i])
        ax.set_ylabel(_AXES[j])
        ax.grid(alpha=0.3)
    if k <= 20:
        axes[-1].legend(
            title="cluster (poses)",
            fontsize=7,
            title_fontsize=7,
            loc="upper left",
            bbox_to_anchor=(1.01, 1.0),
            borderaxespad=0.0,
        )
    fig.suptitle(f"Pose features coloured by cluster, k = {k} ({len(x)} poses)", fontsize=10)
    return fig


def ch4_figure(session: Session, name: str) -> Figure:
    """The figure `name` from the store: "silhouette" (the latest stored scan) or "clusters-kK"
    (the stored clustering kK over its dataset's features)."""
    if name == "silhouette":
        dataset_id, rows = store_poses.silhouette_scan(session)
        if not rows:
            raise UserError("no silhouette scan stored; run `ballbot-lab cluster --scan`")
        return silhouette_figure(rows)
    match = re.fullmatch(r"clusters-k(\d+)", name)
    if match is None:
        raise UserError(f"unknown chapter 4 figure {name!r}; choose silhouette or clusters-kK (e.g. clusters-k12)")
    k = int(match.group(1))
    record = store_poses.get_clustering(session, f"k{k}")
    if record is None:
        raise UserError(f"no clustering k{k} stored; run `ballbot-lab cluster --k {k}`")
    features = [r for r in store_poses.pose_features(session, record.dataset_id) if r.pose_id in record.labels]
    ids, x = feature_matrix(features)
    return cluster_scatter_figure(x, np.array([record.labels[int(p)] for p in ids]), record.k)
