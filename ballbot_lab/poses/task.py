"""The chapter 4 fall task: `FallTask` whose falls start from arm poses drawn per method (thesis 4.3.4).

Initial arm poses (both arms alike, wrists at 0; grid and intervals in `poses/grid.py`, of the
spec's `grid`):

| method      | pose at each episode start                                                        |
|-------------|-----------------------------------------------------------------------------------|
| multi       | a grid pose of the member's cluster, uniformly, plus noise inside its intervals    |
| single      | uniform over the shoulder / elbow joint ranges (over the poses in scope)           |
| cluster_obs | as single; the observation gains the one-hot cluster of the pose (52 + k)          |
| curriculum  | stage s of 4: joints 1..s uniform in their ranges, the others at 0 (`along`)       |

"In scope": the grid poses of `spec.clusters` (all the clustering's poses if empty). Uniform over a
scope smaller than the whole grid is uniform over the union of its poses' interval boxes (a pose
drawn with probability proportional to its box's volume, then uniform inside it).

The curriculum advances (`Curriculum`) when the mean end reward r_eb of a window of `ppo.num_envs`
finished episodes reaches the spec's threshold (`Ch4PolicySpec.threshold_reward`: the max S_c
threshold in N^2 times the reward's scale and w_b), or when the stage has run
`spec.curriculum_max_episodes` PPO iterations (`horizon` control steps of every robot; legacy:
finished episodes per robot). The rsl-rl VecEnv steps every robot once per control step and
restarts finished robots with `task.reset(done)` right after `task.step`, so `step` feeds the
curriculum and `reset` draws from the stage it is in then.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ballbot_lab.core.arrays import host
from ballbot_lab.core.errors import UserError
from ballbot_lab.falls.task import OBS_DIM, FallTask, StepResult
from ballbot_lab.humanoid.engine import tilt_state
from ballbot_lab.poses.grid import (
    GRID_SUFFIXES,
    GRID_VALUES,
    N_POSES,
    both_arms,
    get_pose,
    interval_bounds,
    joint_ranges,
    pose_of,
    sample_poses,
)
from ballbot_lab.poses.spec import Ch4PolicySpec

CURRICULUM_STAGES = len(GRID_SUFFIXES)
"""Stage s randomises the first s grid joints: shoulder sagittal, frontal, transversal, elbow."""


@dataclass
class StageLog:
    """What one curriculum stage did: how long it ran, how its threshold tests went, how it ended."""

    stage: int
    steps: int = 0
    """Control steps of the whole batch (an iteration is `horizon` of them)."""
    episodes: int = 0
    """Finished (unflagged) episodes of all robots."""
    windows: int = 0
    """Threshold tests: windows of `Curriculum.window` finished episodes."""
    met: int = 0
    """Windows whose mean r_eb met the threshold (the first one ends the stage, but the last stage's
    keep being counted)."""
    best: float = float("-inf")
    """The highest window mean of r_eb (the least damage), reward units; -inf before a window."""
    ended_by: str = ""
    """"threshold", "cap", or "" for the stage the training ended in."""


@dataclass
class Curriculum:
    """Stage bookkeeping of the curriculum method, fed once per control step of the batch with the
    r_eb of the episodes that finished in it."""

    threshold: float
    """Advance when the mean r_eb of a window reaches this (>=; r_eb is <= 0), reward units."""
    window: int
    """Finished episodes averaged for the threshold test."""
    max_steps: int = 0
    """Control steps of the batch after which a stage ends regardless (iterations x horizon); 0: no
    such cap."""
    max_episodes: int = 0
    """Finished episodes after which a stage ends regardless (the legacy cap, episodes per robot x
    robots); 0: no such cap."""
    stages: list[StageLog] = field(default_factory=lambda: [StageLog(1)])
    _sum: float = 0.0
    _count: int = 0

    @property
    def stage(self) -> int:
        return self.stages[-1].stage

    @property
    def advances(self) -> list[tuple[int, int, str]]:
        """(stage left, finished episodes it ran, "threshold" or "cap") for every advance."""
        return [(s.stage, s.episodes, s.ended_by) for s in self.stages if s.ended_by]

    def update(self, r_eb: np.ndarray, steps: int = 1) -> bool:
        """Count `steps` control steps and the end rewards of the episodes finished in them; True
        if the stage advanced."""
        log = self.stages[-1]
        log.steps += steps
        log.episodes += len(r_eb)
        self._sum += float(np.sum(r_eb))
        self._count += len(r_eb)
        reason = None
        if self._count >= self.window:
            mean = self._sum / self._count
            log.windows += 1
            log.best = max(log.best, mean)
            if mean >= self.threshold:
                log.met += 1
                reason = "threshold"
            self._sum, self._count = 0.0, 0
        if reason is None and (
            (self.max_steps and log.steps >= self.max_steps)
            or (self.max_episodes and log.episodes >= self.max_episodes)
        ):
            reason = "cap"
        if reason is None or self.stage >= CURRICULUM_STAGES:
            return False
        log.ended_by = reason
        self.stages.append(StageLog(self.stage + 1))
        self._sum, self._count = 0.0, 0
        return True


def curriculum_of(spec: Ch4PolicySpec, num_envs: int) -> Curriculum:
    """The curriculum of a spec trained with `num_envs` robots: its threshold in reward units, its
    cap in control steps (iterations) or finished episodes (legacy)."""
    iterations = spec.curriculum_cap_unit == "iterations"
    return Curriculum(
        threshold=spec.threshold_reward,
        window=num_envs,
        max_steps=spec.curriculum_max_episodes * spec.ppo.horizon if iterations else 0,
        max_episodes=0 if iterations else spec.curriculum_max_episodes * num_envs,
    )


def scope_poses(labels: dict[int, int], clusters: tuple[int, ...]) -> list[int]:
    """Grid poses of `clusters` (all labelled poses if empty), in id order; UserError if none."""
    known = sorted(set(labels.values()))
    missing = [c for c in clusters if c not in known]
    if missing:
        raise UserError(f"clusters {missing} are not in the clustering (its labels: {known})")
    poses = sorted(p for p, lab in labels.items() if not clusters or lab in clusters)
    return poses


def uniform_arms(rng: np.random.Generator, poses: list[int], grid: str, n: int = 1) -> np.ndarray:
    """(n, 14) symmetric arm poses uniform over the union of the interval boxes of `poses` of `grid`."""
    low, high = interval_bounds(grid)
    if len(poses) == N_POSES:
        r = joint_ranges()
        return both_arms(rng.uniform(r[:, 0], r[:, 1], size=(n, len(GRID_SUFFIXES))))
    idx = np.stack(np.unravel_index(np.asarray(poses), (GRID_VALUES,) * len(GRID_SUFFIXES)), axis=1)
    joints = np.arange(len(GRID_SUFFIXES))
    volume = np.prod(high[joints, idx] - low[joints, idx], axis=1)
    chosen = rng.choice(np.asarray(poses), size=n, p=volume / volume.sum())
    return sample_poses(rng, chosen, grid)


def curriculum_arms(rng: np.random.Generator, stage: int) -> np.ndarray:
    """(14,) the first `stage` grid joints uniform in their ranges, the others (and wrists) at 0."""
    r = joint_ranges()
    values = np.zeros(len(GRID_SUFFIXES))
    values[:stage] = rng.uniform(r[:stage, 0], r[:stage, 1])
    return both_arms(values)


class Ch4FallTask(FallTask):
    """`FallTask` for a `Ch4PolicySpec`: poses drawn per method; observation 52 (+ k for cluster_obs).

    labels: the clustering's {grid pose id: cluster}; k its number of clusters (the one-hot width).
    """

    spec: Ch4PolicySpec

    def __init__(
        self,
        spec: Ch4PolicySpec,
        num_envs: int,
        *,
        labels: dict[int, int],
        k: int,
        nthread: int = 0,
        seed: int | None = None,
        trace_steps: int | None = None,
    ):
        self.labels, self.k = dict(labels), k
        self.poses = scope_poses(self.labels, spec.clusters)
        if not self.poses:
            raise UserError("no grid pose in scope: the clustering has no labels")
        self._table = np.full(N_POSES, -1, int)
        for p, lab in self.labels.items():
            self._table[p] = lab
        self.with_cluster = spec.method == "cluster_obs"
        self.curriculum = curriculum_of(spec, num_envs) if spec.method == "curriculum" else None
        super().__init__(spec, num_envs, nthread=nthread, seed=seed, trace_steps=trace_steps)
        self.cluster_id = self.xp.zeros(num_envs, dtype=self.xp.int64, device=self.device)

    @property
    def obs_dim(self) -> int:
        return OBS_DIM + (self.k if self.with_cluster else 0)

    def draw_arms(self, rng: np.random.Generator) -> np.ndarray:
        """(14,) the arm pose of a new training fall, per method."""
        method = self.spec.method
        if method == "multi":
            return sample_poses(rng, np.array([self.poses[int(rng.integers(len(self.poses)))]]), self.spec.grid)[0]
        if method == "curriculum":
            assert self.curriculum is not None
            return curriculum_arms(rng, self.curriculum.stage)
        return uniform_arms(rng, self.poses, self.spec.grid)[0]

    def draw_state(self, rng: np.random.Generator, arms: str = "along") -> tuple[np.ndarray, np.ndarray, str]:
        qpos, qvel = tilt_state(self.fm, rng, self.spec.init)
        qpos[self.fm.arm_qpos_adr] = self.draw_arms(rng)
        return qpos, qvel, "ch4"

    def pose_state(self, pose: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, str]:
        """A fall from exactly grid pose `pose` (no noise), its tilt drawn from `rng`: the start of a
        test fall (`poses/job.py`) or a learning-curve fall (`poses/curve.py`)."""
        qpos, qvel = tilt_state(self.fm, rng, self.spec.init)
        qpos[self.fm.arm_qpos_adr] = get_pose(pose, self.spec.grid).qpos14()
        return qpos, qvel, "ch4"

    def reset(self, ids: Any = None, states: list | None = None) -> None:
        super().reset(ids, states)
        ids = self._ids(ids)
        if len(ids):
            arms = host(self.sim.get("qpos", ids)[:, self._index["arm_qpos_adr"]])
            grid = np.atleast_1d(pose_of(arms, self.spec.grid))
            # a curriculum pose may fall on a grid pose a subset clustering lacks: cluster 0 (unused there)
            self.cluster_id[ids] = self._array(np.maximum(self._table[grid], 0))

    def observe(self, ids: Any = None) -> Any:
        base = super().observe(ids)
        if not self.with_cluster:
            return base
        xp, ids = self.xp, self._ids(ids)
        onehot = xp.zeros((len(base), self.k), dtype=base.dtype, device=self.device)
        onehot[xp.arange(len(base), device=self.device), self.cluster_id[ids]] = 1.0
        return xp.concat([base, onehot], axis=1)

    def step(self, actions: Any, ids: Any = None) -> StepResult:
        result = super().step(actions, ids)
        if self.curriculum is not None:
            finished = result.done & ~result.flagged
            # a control step of the batch only when every robot stepped (training; tests step subsets)
            r_eb = host(result.terms["r_eb"][finished])
            self.curriculum.update(r_eb, steps=int(ids is None or len(ids) == self.n))
        return result
