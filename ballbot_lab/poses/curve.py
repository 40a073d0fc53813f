"""The learning curve of a chapter 4 training (`Ch4PolicySpec.curve_every`; ours, the thesis reports
the last policy only).

Every `curve_every` PPO iterations and after the last, the deterministic policy falls once from every
grid pose the training draws from (a multi-policy member: its cluster's poses), from exactly the grid
pose with the tilt drawn from (curve_seed, pose), and is scored by the mean over the poses of
Delta-M = (free - policy) / free (eq. 4.7, one fall per pose) in percent. The free falls from the
same starts are simulated once. A pose whose fall is flagged in either run is left out.

A method's curve (`curve_rows`): T-Delta-M against the environment steps of its whole training at
the iterations its members all measured; a multi-policy's is its members' means weighted by their
poses, which is the mean over all its poses, each scored by its own cluster's policy, as the test
does. Rows: `curve/t_delta_m` (percent) and `curve/env_steps`, step = the 0-based iteration.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING

import numpy as np

from ballbot_lab.core.seeding import episode_seed
from ballbot_lab.falls.task import ACT_DIM, run_episodes
from ballbot_lab.poses.spec import Ch4PolicySpec
from ballbot_lab.poses.task import Ch4FallTask

if TYPE_CHECKING:
    from ballbot_lab.rl.train import Validation

KEY = "validation/t_delta_m"
"""A training's own curve (stored as `train/validation/t_delta_m`, a member's as
`train/cluster_<c>/validation/t_delta_m`): percent, step = the 0-based iteration."""


class PoseCurve:
    """One fall from each of `poses` and its free fall; calling it scores a policy (percent)."""

    def __init__(self, spec: Ch4PolicySpec, poses: Sequence[int], labels: dict[int, int], k: int, nthread: int = 0):
        self.poses = list(poses)
        self.task = Ch4FallTask(spec, len(self.poses), labels=labels, k=k, nthread=nthread)
        self.states = [
            self.task.pose_state(p, np.random.default_rng(episode_seed(spec.curve_seed, p))) for p in self.poses
        ]
        self.free_flagged = run_episodes(self.task, self.states, lambda obs: np.zeros((len(obs), ACT_DIM)))
        self.free_mcf = self.task.acc.on_host().max_fz.copy()

    def __call__(self, policy: Callable[[np.ndarray], np.ndarray]) -> float:
        """Mean Delta-M of `policy` over the unflagged poses, percent (NaN if every one is flagged)."""
        ok = ~(run_episodes(self.task, self.states, policy) | self.free_flagged)
        if not ok.any():
            return float("nan")
        ours = self.task.acc.on_host().max_fz[ok]
        free = self.free_mcf[ok]
        return float(100.0 * np.mean((free - ours) / free))


def pose_curve(
    spec: Ch4PolicySpec, poses: Sequence[int], labels: dict[int, int], k: int, nthread: int = 0
) -> Validation | None:
    """`rl.train.train`'s validation for one training of a chapter 4 spec on `poses` (None when
    `curve_every` is 0)."""
    from ballbot_lab.rl.train import Validation  # torch: imported where a training needs it

    if not spec.curve_every:
        return None
    return Validation(spec.curve_every, PoseCurve(spec, poses, labels, k, nthread), key=KEY)


def curve_rows(
    curves: Sequence[tuple[int, dict[int, float]]], steps_per_iteration: int
) -> list[tuple[str, int, float]]:
    """The method's curve from its trainings' (poses, {iteration: percent}): at every iteration all
    measured, the pose-weighted mean (NaN values left out) and the environment steps all trainings
    together had run by then."""
    if not curves:
        return []
    common = sorted(set.intersection(*(set(c) for _, c in curves)))
    rows: list[tuple[str, int, float]] = []
    for it in common:
        pairs = [(w, c[it]) for w, c in curves if np.isfinite(c[it])]
        if not pairs:
            continue
        weights, values = np.array(pairs).T
        rows += [
            ("curve/t_delta_m", it, float(np.average(values, weights=weights))),
            ("curve/env_steps", it, float((it + 1) * steps_per_iteration * len(curves))),
        ]
    return rows
