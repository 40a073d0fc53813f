"""rsl-rl's `VecEnv` over the batched fall task: every robot always active, reset by the env itself.

rsl-rl 5.5 never calls a reset: `step` must restart finished robots and return, for them, the first
observation of their new episode. `extras["time_outs"]` is all False: the 5 s limit ends the task
(the end reward settles the episode's damage there), so it is a terminal state, not a truncation;
a bootstrap past it would count the damage twice. Time-outs are still counted in the statistics. Observations are one float32 group shared by actor and critic
(`{"policy": obs, "critic": obs}`); `dones` are int64 (0/1), as rsl-rl's storage and logger expect.
"""

from __future__ import annotations

import warnings

import numpy as np
import torch
from rsl_rl.env import VecEnv
from tensordict import TensorDict

from ballbot_lab.envs.fall_task import ACT_DIM, FallTask
from ballbot_lab.envs.rewards import TERMS
from ballbot_lab.spec import spec_to_dict


class FallVecEnv(VecEnv):
    """`task.n` falling robots as one rsl-rl environment (CPU tensors). Construction starts every
    robot's first episode (`task.reset()`, falls drawn from the task's rng).

    `extras["log"]` of every step holds the mean of each reward term over the robots
    (`/reward/<term>`) and, when some robots finished with this step, per finished robot: the
    episode's largest floor F_z on a counted body (`/episode/max_fz`, newtons; flagged episodes
    left out) and its return (`/episode/return`). rsl-rl's logger averages each key over the
    iteration and writes it to TensorBoard. The same numbers, summed exactly, are kept for
    `pop_stats()`, which the trainer reads once per iteration.

    `episode_length_buf` is the task's per-robot control-step counter. rsl-rl's
    `learn(init_at_random_ep_len=True)` assigns it random values to stagger episodes; a fall cannot
    be started half-way through, so the assignment is ignored (with a warning) and the buffer keeps
    reporting the true lengths. Falls end at different times anyway (landing and settling vary), so
    the robots' episodes drift apart after the first one.
    """

    def __init__(self, task: FallTask):
        self.task = task
        self.num_envs = task.n
        self.num_actions = ACT_DIM
        self.device = "cpu"
        self.cfg = {"num_envs": task.n, **spec_to_dict(task.spec)}
        self.max_episode_length = task.max_control_steps
        self._return = np.zeros(task.n)
        self._warned_random_len = False
        task.reset()
        self._obs = self._wrap(np.nan_to_num(task.observe()))
        self._clear_stats()

    # ------------------------------------------------------------------ rsl-rl interface
    @property
    def episode_length_buf(self) -> torch.Tensor:
        """Control steps taken in each robot's current episode (int64, a fresh copy at each read)."""
        return torch.tensor(self.task.control_steps, dtype=torch.long)

    @episode_length_buf.setter
    def episode_length_buf(self, value: torch.Tensor) -> None:
        if not self._warned_random_len:
            warnings.warn("FallVecEnv ignores init_at_random_ep_len: a fall always starts upright", stacklevel=2)
            self._warned_random_len = True

    def get_observations(self) -> TensorDict:
        return self._obs

    def step(self, actions: torch.Tensor) -> tuple[TensorDict, torch.Tensor, torch.Tensor, dict]:
        task = self.task
        result = task.step(actions.detach().to("cpu", torch.float64).numpy())
        self._return += result.reward
        log: dict[str, float | torch.Tensor] = {f"/reward/{name}": float(result.terms[name].mean()) for name in TERMS}

        s = self._stats
        s["steps"] += task.n
        s["reward"] += float(result.reward.sum())
        for name in TERMS:
            s[name] += float(result.terms[name].sum())

        obs = result.obs
        done = np.flatnonzero(result.done)
        if len(done):
            good = done[~result.flagged[done]]
            max_fz = task.acc.max_fz[good]
            returns = self._return[done]
            if len(good):
                log["/episode/max_fz"] = torch.as_tensor(max_fz, dtype=torch.float32)
            log["/episode/return"] = torch.as_tensor(returns, dtype=torch.float32)
            s["episodes"] += len(done)
            s["flagged"] += len(done) - len(good)
            s["time_outs"] += int(result.time_out[done].sum())
            s["return"] += float(returns.sum())
            s["length"] += int(task.control_steps[done].sum())
            s["max_fz"] += float(max_fz.sum())
            s["fz_episodes"] += len(good)
            task.reset(done)
            self._return[done] = 0.0
            obs = obs.copy()
            obs[done] = np.nan_to_num(task.observe(done))

        self._obs = self._wrap(obs)
        rewards = torch.as_tensor(result.reward, dtype=torch.float32)
        dones = torch.as_tensor(result.done, dtype=torch.long)
        # terminal, not truncated: see the module docstring
        extras = {"time_outs": torch.zeros(len(result.time_out), dtype=torch.bool), "log": log}
        return self._obs, rewards, dones, extras

    # ------------------------------------------------------------------ statistics
    def pop_stats(self) -> dict[str, float]:
        """Means since the last call: reward per robot-step (`reward/mean`), each term
        (`reward/<term>`) and, if episodes finished, `episode/return`, `episode/length` (control
        steps), `episode/max_fz` (unflagged ones), plus the counts `episode/count`,
        `episode/flagged`, `episode/time_outs`."""
        s = self._stats
        out: dict[str, float] = {}
        if s["steps"]:
            out["reward/mean"] = s["reward"] / s["steps"]
            out.update({f"reward/{name}": s[name] / s["steps"] for name in TERMS})
        out["episode/count"] = float(s["episodes"])
        out["episode/flagged"] = float(s["flagged"])
        out["episode/time_outs"] = float(s["time_outs"])
        if s["episodes"]:
            out["episode/return"] = s["return"] / s["episodes"]
            out["episode/length"] = s["length"] / s["episodes"]
        if s["fz_episodes"]:
            out["episode/max_fz"] = s["max_fz"] / s["fz_episodes"]
        self._clear_stats()
        return out

    def _clear_stats(self) -> None:
        self._stats = dict.fromkeys(("steps", "reward", *TERMS, "episodes", "flagged", "time_outs", "return",
                                     "length", "max_fz", "fz_episodes"), 0)

    def _wrap(self, obs: np.ndarray) -> TensorDict:
        t = torch.as_tensor(obs, dtype=torch.float32)
        return TensorDict({"policy": t, "critic": t}, batch_size=[self.num_envs])
