"""rsl-rl's `VecEnv` over the batched fall task (`rl/task_vecenv.py` holds the shared loop).

`extras["time_outs"]` is all False: the 5 s limit ends the task (the end reward settles the
episode's damage there), so it is a terminal state, not a truncation; a bootstrap past it would
count the damage twice. Time-outs are still counted in the statistics.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable

import numpy as np
import torch

from ballbot_lab.engines.base import learner_device
from ballbot_lab.falls.rewards import TERMS
from ballbot_lab.falls.task import ACT_DIM, FallTask
from ballbot_lab.rl.task_vecenv import TaskVecEnv


class FallVecEnv(TaskVecEnv):
    """`task.n` falling robots as one rsl-rl environment (CPU tensors). Construction starts every
    robot's first episode (`task.reset()`, falls drawn from the task's rng).

    Besides `TaskVecEnv`'s statistics, per finished robot: the episode's largest floor F_z on a
    counted body (`Episode/max_fz` in TensorBoard, newtons; flagged episodes left out), and the counts
    `episode/flagged`, `episode/time_outs` in `pop_stats()`.

    rsl-rl's `learn(init_at_random_ep_len=True)` assigns `episode_length_buf` random values to
    stagger episodes; a fall cannot be started half-way through, so the assignment is ignored (with
    a warning) and the buffer keeps reporting the true lengths. Falls end at different times anyway
    (landing and settling vary), so the robots' episodes drift apart after the first one.
    """

    counters = ("flagged", "time_outs", "max_fz", "fz_episodes")

    def __init__(self, task: FallTask):
        self._warned_random_len = False
        super().__init__(task, ACT_DIM, TERMS, device=learner_device(task.spec.sim.engine))

    def _set_episode_lengths(self, steps: np.ndarray) -> None:
        if not self._warned_random_len:
            warnings.warn("FallVecEnv ignores init_at_random_ep_len: a fall always starts upright", stacklevel=3)
            self._warned_random_len = True

    def _episodes_ended(self, result, done: np.ndarray, log: dict) -> None:
        s = self._stats
        good = done[~result.flagged[done]]
        max_fz = self.task.acc.max_fz[good]
        if len(good):
            log["Episode/max_fz"] = torch.as_tensor(max_fz, dtype=torch.float32)
        s["flagged"] += len(done) - len(good)
        s["time_outs"] += int(result.time_out[done].sum())
        s["max_fz"] += float(max_fz.sum())
        s["fz_episodes"] += len(good)

    def _time_outs(self, result) -> torch.Tensor:
        # terminal: see the module docstring
        return torch.zeros(len(result.time_out), dtype=torch.bool, device=self.device)

    def _extra_stats(self, s: dict[str, float]) -> dict[str, float]:
        out = {"episode/flagged": float(s["flagged"]), "episode/time_outs": float(s["time_outs"])}
        if s["fz_episodes"]:
            out["episode/max_fz"] = s["max_fz"] / s["fz_episodes"]
        return out


def fall_env(
    spec: object, num_envs: int, *, nthread: int = 0, seed: int = 0, task_factory: Callable[..., FallTask] = FallTask
) -> FallVecEnv:
    """`rl.train.train`'s env factory for falls: a `FallVecEnv` over `task_factory`'s task (chapter 3's
    `FallTask`, or chapter 4's curriculum task) of `num_envs` robots."""
    return FallVecEnv(task_factory(spec, num_envs, nthread=nthread, seed=seed))
