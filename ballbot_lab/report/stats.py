"""95 % bootstrap intervals of the chapter 3 metrics and of their reductions against the free fall.

What is resampled, and why:

- The unit is the test fall. Fall i of a run starts from the state drawn from (eval.seed, i), and
  the free fall of fall i starts from that very state, so a fall is a *pair* (free_i, policy_i) and
  is resampled as one: the interval of a reduction then reflects which falls were drawn, without
  counting the spread of the starts twice (once in the policy, once in the free fall).
- One training seed: `scipy.stats.bootstrap(paired=True, method="percentile")` of the five
  metrics of the policy and the five reductions P = (free - policy) / free x 100 computed on each
  resample of the pairs (`paired_intervals`).
- Several training seeds (`seed_intervals`): the reported value is the mean over seeds of each
  seed's metric (and of each seed's reduction). The interval is a two-level percentile bootstrap:
  every resample draws the seeds with replacement and, independently, the fall indices with
  replacement, using the same fall indices for every drawn seed and for the free fall: the test
  falls are identical across training seeds, so this keeps the pairing while letting both the
  training seed (which policy PPO happened to find) and the test falls vary. scipy's `bootstrap`
  resamples one level only, hence the numpy code.
- Percentile, not BCa: three of the metrics are extremes (max, min, 95th percentile) of about a
  hundred values, whose bootstrap distributions are lumpy; BCa's jackknife acceleration is
  unreliable there and degenerate (a warning and NaN) when a sample is constant, while the
  percentile interval of a constant sample is that constant. The bootstrap cannot see past the
  observed extreme, so the interval of a maximum never exceeds the largest fall measured: read the
  intervals of the extreme metrics as the spread due to the falls drawn, not as bounds on the worst
  possible fall.
- A fixed generator seed: the same stored episodes give the same interval in every report.
- Fewer than two falls give no interval (NaN bounds): one value cannot show its spread.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike
from scipy import stats

from ballbot_lab.humanoid.metrics import METRICS, metric_arrays, reduction

CONFIDENCE = 0.95
N_RESAMPLES = 9999
SEED = 20240601
"""Seed of the resampling generator (fixed, see the module docstring)."""

_BATCH_VALUES = 2_000_000
"""Resampled values drawn at once by `seed_intervals` per input array: bounds its memory (16 MB)."""


@dataclass(frozen=True)
class Interval:
    """A statistic and its 95 % bootstrap interval [lo, hi], from `n_falls` falls per training seed
    and `n_seeds` training seeds."""

    value: float
    lo: float
    hi: float
    n_falls: int
    n_seeds: int


@dataclass(frozen=True)
class MetricIntervals:
    """One of the five metrics (`metrics.METRICS`) of a policy and its reduction P in percent."""

    value: Interval
    reduction: Interval


def metric_intervals(
    free_norm: ArrayLike,
    free_fz: ArrayLike,
    policy_norm: ArrayLike,
    policy_fz: ArrayLike,
    *,
    n_resamples: int = N_RESAMPLES,
    seed: int = SEED,
) -> dict[str, MetricIntervals]:
    """Intervals of the five metrics and reductions, keyed by metric, from per-fall maxima.

    `policy_norm` and `policy_fz` (each fall's max ||F|| and max F_z) have shape (n_seeds, n_falls);
    `free_norm` and `free_fz` shape (n_falls,) (the free fall, shared by the seeds) or (n_seeds,
    n_falls). Column i of every array is fall i. One seed goes to `paired_intervals`, several to
    `seed_intervals`."""
    policy_norm, policy_fz = np.atleast_2d(policy_norm), np.atleast_2d(policy_fz)
    if policy_fz.shape[0] == 1:
        free_norm, free_fz = _per_seed(free_norm, free_fz, policy_fz.shape)
        return paired_intervals(
            free_norm[0], free_fz[0], policy_norm[0], policy_fz[0], n_resamples=n_resamples, seed=seed
        )
    return seed_intervals(free_norm, free_fz, policy_norm, policy_fz, n_resamples=n_resamples, seed=seed)


def paired_intervals(
    free_norm: ArrayLike,
    free_fz: ArrayLike,
    policy_norm: ArrayLike,
    policy_fz: ArrayLike,
    *,
    n_resamples: int = N_RESAMPLES,
    seed: int = SEED,
) -> dict[str, MetricIntervals]:
    """One training seed: a paired percentile bootstrap over the falls (arrays of shape (n_falls,),
    element i = fall i of the free fall and of the policy)."""
    data = tuple(np.asarray(a, float) for a in (free_norm, free_fz, policy_norm, policy_fz))
    observed = _statistics(*data)
    n_falls = data[1].shape[-1]
    if n_falls < 2:
        lo = hi = np.full_like(observed, np.nan)
    else:

        def statistic(*resampled: np.ndarray, axis: int) -> np.ndarray:
            return _statistics(*(np.moveaxis(a, axis, -1) for a in resampled))

        with warnings.catch_warnings():
            # scipy calls any NaN bound "degenerate"; a reduction against a zero free-fall metric is
            # NaN by design (`_statistics`), and the percentile method has no other way to give NaN.
            warnings.simplefilter("ignore", stats.DegenerateDataWarning)
            ci = stats.bootstrap(
                data,
                statistic,
                paired=True,
                vectorized=True,
                n_resamples=n_resamples,
                method="percentile",
                confidence_level=CONFIDENCE,
                rng=seed,
            ).confidence_interval
        lo, hi = np.asarray(ci.low), np.asarray(ci.high)
    return _intervals(observed, lo, hi, n_falls, 1)


def seed_intervals(
    free_norm: ArrayLike,
    free_fz: ArrayLike,
    policy_norm: ArrayLike,
    policy_fz: ArrayLike,
    *,
    n_resamples: int = N_RESAMPLES,
    seed: int = SEED,
) -> dict[str, MetricIntervals]:
    """Several training seeds: the mean over seeds of each seed's metric and reduction, with a
    two-level percentile bootstrap (seeds, then the same fall indices for all of them). Arrays of
    shape (n_seeds, n_falls), row s = training seed s, column i = fall i; the free fall's may also
    have shape (n_falls,), shared by the seeds."""
    policy = tuple(np.asarray(a, float) for a in (policy_norm, policy_fz))
    data = (*_per_seed(free_norm, free_fz, policy[1].shape), *policy)
    n_seeds, n_falls = data[3].shape
    observed = _statistics(*data).mean(axis=-1)
    if n_falls < 2:
        nan = np.full_like(observed, np.nan)
        return _intervals(observed, nan, nan, n_falls, n_seeds)
    lo, hi = _two_level_bounds(data, _statistics, n_resamples, seed)
    return _intervals(observed, lo, hi, n_falls, n_seeds)


def mean_interval(values: ArrayLike, *, n_resamples: int = N_RESAMPLES, seed: int = SEED) -> Interval:
    """The mean over training seeds of each seed's mean over items (chapter 4: the poses), with the
    two-level percentile bootstrap of `seed_intervals` (seeds, then the same items for every drawn
    seed: item i is the same pose, tested from the same starts, in every seed). `values`: (n_seeds,
    n_items), or (n_items,) for one seed. Fewer than two items give NaN bounds."""
    v = np.atleast_2d(np.asarray(values, float))
    n_seeds, n_items = v.shape
    observed = float(v.mean())
    if n_items < 2:
        return Interval(observed, np.nan, np.nan, n_items, n_seeds)
    lo, hi = _two_level_bounds((v,), lambda a: a.mean(axis=-1)[None], n_resamples, seed)
    return Interval(observed, float(lo[0]), float(hi[0]), n_items, n_seeds)


def _two_level_bounds(
    data: tuple[np.ndarray, ...], statistic: Callable[..., np.ndarray], n_resamples: int, seed: int
) -> tuple[np.ndarray, np.ndarray]:
    """Percentile bounds of the mean over seeds of `statistic` (of arrays (..., n_items), giving
    (k, ...)): each resample draws the seeds with replacement and, independently, the item indices
    with replacement, the same for every drawn seed and every array of `data` ((n_seeds, n_items)
    each)."""
    n_seeds, n_items = data[0].shape
    rng = np.random.default_rng(seed)
    batch = max(1, _BATCH_VALUES // (n_seeds * n_items))
    draws = []
    for start in range(0, n_resamples, batch):
        size = min(batch, n_resamples - start)
        seeds = rng.integers(0, n_seeds, (size, n_seeds))[:, :, None]
        items = rng.integers(0, n_items, (size, n_items))[:, None, :]
        # (size, n_seeds, n_items): resampled seeds, each on the same resampled items
        draws.append(statistic(*(a[seeds, items] for a in data)).mean(axis=-1))
    distribution = np.concatenate(draws, axis=-1)
    alpha = (1 - CONFIDENCE) / 2
    lo, hi = np.percentile(distribution, [100 * alpha, 100 * (1 - alpha)], axis=-1)
    return lo, hi


def _per_seed(free_norm: ArrayLike, free_fz: ArrayLike, shape: tuple[int, ...]) -> tuple[np.ndarray, np.ndarray]:
    """The free fall's arrays in the policy's shape (n_seeds, n_falls): a shared row is repeated."""
    return np.broadcast_to(np.asarray(free_norm, float), shape), np.broadcast_to(np.asarray(free_fz, float), shape)


def _statistics(
    free_norm: np.ndarray, free_fz: np.ndarray, policy_norm: np.ndarray, policy_fz: np.ndarray
) -> np.ndarray:
    """The five metrics of the policy, then the five reductions, over the last axis (falls):
    shape (10, ...) from inputs of shape (..., n_falls)."""
    ours, free = metric_arrays(policy_norm, policy_fz), metric_arrays(free_norm, free_fz)
    # A free fall with a zero metric (no contact above the threshold) has no reduction: NaN, not inf.
    with np.errstate(divide="ignore", invalid="ignore"):
        reductions = [np.where(free[m] == 0, np.nan, reduction(free[m], ours[m])) for m in METRICS]
    return np.stack([*(ours[m] for m in METRICS), *reductions])


def _intervals(
    observed: np.ndarray, lo: np.ndarray, hi: np.ndarray, n_falls: int, n_seeds: int
) -> dict[str, MetricIntervals]:
    k = len(METRICS)

    def interval(j: int) -> Interval:
        return Interval(float(observed[j]), float(lo[j]), float(hi[j]), n_falls, n_seeds)

    return {m: MetricIntervals(interval(j), interval(k + j)) for j, m in enumerate(METRICS)}
