"""rsl-rl's `VecEnv` over the batched balancing task (`rl/task_vecenv.py` holds the shared loop).

Unlike the fall task, the 40 s limit here is a truncation, not a terminal state: a robot still
balancing at 40 s would go on earning r_o, so `extras["time_outs"]` is True for the robots that
timed out with this step and rsl-rl bootstraps their value. Falling, saturating and flagged
episodes are terminal.
"""

from __future__ import annotations

import numpy as np

from ballbot_lab.balance.task import ACT_DIM, TERMS, BalanceTask
from ballbot_lab.rl.task_vecenv import TaskVecEnv

ENDS = ("time_outs", "fell", "saturated", "flagged")


class BalanceVecEnv(TaskVecEnv):
    """`task.n` balancing robots as one rsl-rl environment (CPU tensors). Construction starts every
    robot's first episode (`task.reset()`, perturbations drawn from the task's rng).

    Besides `TaskVecEnv`'s statistics, `pop_stats()` counts how the finished episodes ended:
    `episode/time_outs`, `episode/fell`, `episode/saturated`, `episode/flagged` (each finished
    episode in exactly one).

    The trainer starts every robot at a random point of its first episode (`stagger_episodes`:
    rsl-rl's `learn(init_at_random_ep_len=True)` assigns `episode_length_buf` values in
    [0, max_episode_length)). A balancing episode has no special start (every robot starts from a
    small perturbation), so the assignment is honoured: it moves each robot's first time-out closer,
    which spreads the time-outs, and so the fresh starts, over every 40 s instead of having all
    robots time out together (without it, once a policy balances every robot, a batch could hold no
    fresh start for 40 s of training, 83 iterations at 24 steps). The episode's own statistics
    (length) count the assigned offset.
    """

    counters = ENDS
    stagger_episodes = True

    def __init__(self, task: BalanceTask):
        super().__init__(task, ACT_DIM, TERMS)

    def _episodes_ended(self, result, done: np.ndarray, log: dict) -> None:
        for key, flags in zip(ENDS, (result.time_out, result.fell, result.saturated, result.flagged)):
            self._stats[key] += int(flags[done].sum())

    def _extra_stats(self, s: dict[str, float]) -> dict[str, float]:
        return {f"episode/{key}": float(s[key]) for key in ENDS}
