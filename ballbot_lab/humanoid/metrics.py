"""The five chapter 3 metrics (thesis section 3.3) and their reductions against the free fall."""

from __future__ import annotations

from collections.abc import Sequence
from typing import TypeVar

import numpy as np
from numpy.typing import ArrayLike

_Value = TypeVar("_Value", float, np.ndarray)

METRICS = ("max_force_norm", "max_fz_worst_env", "max_fz_best_env", "mean_max_fz", "p95_max_fz")
"""Keys, in the column order of Tables 3.5-3.12."""

HEADERS = {
    "max_force_norm": "Max ||F|| (global)",
    "max_fz_worst_env": "Max F_z over max env",
    "max_fz_best_env": "Max F_z over min env",
    "mean_max_fz": "Mean F_z over all env",
    "p95_max_fz": "95-th percentile F_z over all env",
}


def five_metrics(max_force_norms: Sequence[float], max_fzs: Sequence[float]) -> dict[str, float]:
    """From each episode's max ||F|| and max F_z: the global max norm, the max F_z of the worst and
    of the best episode, the mean and the 95th percentile (linear interpolation) of the max F_z."""
    if len(max_fzs) == 0:
        raise ValueError("no episodes to summarise")
    return {m: float(v) for m, v in metric_arrays(max_force_norms, max_fzs).items()}


def metric_arrays(max_force_norms: ArrayLike, max_fzs: ArrayLike) -> dict[str, np.ndarray]:
    """`five_metrics` over the last axis (episodes) of arrays of any shape, so that many resamples
    are summarised at once (`stats`): shape (..., episodes) in, shape (...) out."""
    norm, fz = np.asarray(max_force_norms, float), np.asarray(max_fzs, float)
    return {
        "max_force_norm": norm.max(axis=-1),
        "max_fz_worst_env": fz.max(axis=-1),
        "max_fz_best_env": fz.min(axis=-1),
        "mean_max_fz": fz.mean(axis=-1),
        "p95_max_fz": np.percentile(fz, 95, axis=-1),
    }


def reduction(free: _Value, policy: _Value) -> _Value:
    """P = (free - policy) / free x 100 (thesis eq. 3.11), of numbers or elementwise of arrays."""
    return (free - policy) / free * 100.0
