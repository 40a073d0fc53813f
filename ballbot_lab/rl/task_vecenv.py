"""rsl-rl's `VecEnv` over a batched task: every robot always active, reset by the env itself.

rsl-rl 5.5 never calls a reset: `step` must restart finished robots and return, for them, the first
observation of their new episode. Observations are one float32 group shared by actor and critic
(`{"policy": obs, "critic": obs}`, a symmetric actor-critic); `dones` are int64 (0/1), as rsl-rl's
storage and logger expect. `TaskVecEnv` holds that loop and the statistics every task keeps;
`falls/vecenv.py` (falls) and `balance/vecenv.py` (balancing) add what their tasks count and say
whether the episode limit is a truncation.

The task contract (`falls.task.FallTask`, `balance.task.BalanceTask`): `n`, `xp` and `device` (the
array namespace of its arrays and where they live: numpy, or torch on the warp engine's device), `control_steps`,
`max_control_steps`, `spec`, `reset(ids=None)`, `observe(ids=None)`, and `step(actions)` returning
a result with `obs`, `reward`, `terms` (name -> per-robot array), `done`, `time_out`, `flagged`.
A torch task's arrays go to rsl-rl without leaving its device; a numpy task's are copied in.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from rsl_rl.env import VecEnv
from tensordict import TensorDict

from ballbot_lab.core.arrays import is_numpy, nan_to_num
from ballbot_lab.core.spec import spec_to_dict


class TaskVecEnv(VecEnv):
    """`task.n` robots as one rsl-rl environment. Construction starts every robot's first episode
    (`task.reset()`, drawn from the task's rng). Its tensors live on `device`, where PPO learns:
    the CPU, or the CUDA device of the warp engine (`engines.base.learner_device`).

    `extras["log"]` of every step holds the mean of each reward term over the robots
    (`Reward/<term>`) and, when robots finished with this step, their returns and lengths
    (`Episode/return`, `Episode/length`) plus what `_episodes_ended` adds; rsl-rl's logger
    averages each key over the iteration and writes it as a TensorBoard tag of that name, so the
    keys are spelled like rsl-rl's own tags (`Loss/...`, `Train/...`) to group in TensorBoard's UI.
    The same numbers, summed exactly, are kept for `pop_stats()`, which the trainer reads once per
    iteration and the database stores as `train/reward/<term>`, `train/episode/return`, ...

    Subclasses set `counters` (the extra sums `_episodes_ended` adds to) and may override
    `_episodes_ended`, `_time_outs`, `_extra_stats` and `_set_episode_lengths`.
    """

    counters: tuple[str, ...] = ()
    stagger_episodes: bool = False
    """Whether the trainer asks rsl-rl to start every robot at a random point of its first episode
    (`learn(init_at_random_ep_len=True)`, through `_set_episode_lengths`)."""

    def __init__(self, task, num_actions: int, terms: tuple[str, ...], device: str = "cpu"):
        self.task = task
        self.terms = terms
        self.num_envs = task.n
        self.num_actions = num_actions
        self.device = device
        self.cfg = {"num_envs": task.n, **spec_to_dict(task.spec)}
        self.max_episode_length = task.max_control_steps
        self.xp = task.xp
        self._return = self.xp.zeros(task.n, device=task.device)
        task.reset()
        self._obs = self._wrap(nan_to_num(task.observe()))
        self._clear_stats()

    # ------------------------------------------------------------------ rsl-rl interface
    @property
    def episode_length_buf(self) -> torch.Tensor:
        """Control steps taken in each robot's current episode (int64, a fresh copy at each read)."""
        return torch.as_tensor(self.task.control_steps).to(self.device, torch.long, copy=True)

    @episode_length_buf.setter
    def episode_length_buf(self, value: torch.Tensor) -> None:
        self._set_episode_lengths(torch.as_tensor(value).to("cpu", torch.long).numpy().reshape(self.num_envs))

    def get_observations(self) -> TensorDict:
        return self._obs

    def step(self, actions: torch.Tensor) -> tuple[TensorDict, torch.Tensor, torch.Tensor, dict]:
        task, xp = self.task, self.xp
        result = task.step(self._to_task(actions.detach()))
        self._return += result.reward
        log: dict[str, float | torch.Tensor] = {
            f"Reward/{name}": float(xp.mean(result.terms[name])) for name in self.terms
        }
        s = self._stats
        s["steps"] += task.n
        s["reward"] += float(xp.sum(result.reward))
        for name in self.terms:
            s[name] += float(xp.sum(result.terms[name]))

        obs = result.obs
        done = xp.nonzero(result.done)[0]
        if len(done):
            returns, lengths = self._return[done], task.control_steps[done]
            log["Episode/return"] = torch.as_tensor(returns, dtype=torch.float32)
            log["Episode/length"] = torch.as_tensor(lengths, dtype=torch.float32)
            s["episodes"] += len(done)
            s["return"] += float(returns.sum())
            s["length"] += int(lengths.sum())
            self._episodes_ended(result, done, log)
            task.reset(done)
            self._return[done] = 0.0
            obs = xp.asarray(obs, copy=True)
            obs[done] = nan_to_num(task.observe(done))

        self._obs = self._wrap(obs)
        rewards = torch.as_tensor(result.reward, dtype=torch.float32).to(self.device)
        dones = torch.as_tensor(result.done, dtype=torch.long).to(self.device)
        extras = {"time_outs": self._time_outs(result), "log": log}
        return self._obs, rewards, dones, extras

    # ------------------------------------------------------------------ statistics
    def pop_stats(self) -> dict[str, float]:
        """Means since the last call: reward per robot-step (`reward/mean`), each term
        (`reward/<term>`), `episode/count` and, if episodes finished, `episode/return` and
        `episode/length` (control steps); plus what `_extra_stats` adds."""
        s = self._stats
        out: dict[str, float] = {}
        if s["steps"]:
            out["reward/mean"] = s["reward"] / s["steps"]
            out.update({f"reward/{name}": s[name] / s["steps"] for name in self.terms})
        out["episode/count"] = float(s["episodes"])
        if s["episodes"]:
            out["episode/return"] = s["return"] / s["episodes"]
            out["episode/length"] = s["length"] / s["episodes"]
        out.update(self._extra_stats(s))
        self._clear_stats()
        return out

    # ------------------------------------------------------------------ task-specific hooks
    def _episodes_ended(self, result, done: np.ndarray, log: dict) -> None:
        """Add to `self._stats[counter]` and `log` for the robots `done` (before they are reset)."""

    def _time_outs(self, result) -> torch.Tensor:
        """`extras["time_outs"]`: the robots rsl-rl bootstraps (truncated, not terminal)."""
        return torch.as_tensor(result.time_out, dtype=torch.bool).to(self.device)

    def _extra_stats(self, s: dict[str, float]) -> dict[str, float]:
        """What `pop_stats` adds from the counters."""
        return {}

    def _set_episode_lengths(self, steps: np.ndarray) -> None:
        """rsl-rl's `init_at_random_ep_len` assignment (see the subclasses)."""
        self.task.control_steps[:] = np.clip(steps, 0, self.max_episode_length - 1)

    def _clear_stats(self) -> None:
        self._stats: dict[str, float] = dict.fromkeys(
            ("steps", "reward", *self.terms, "episodes", "return", "length", *self.counters), 0
        )

    def _to_task(self, actions: torch.Tensor) -> Any:
        """rsl-rl's actions for the task: float64 numpy for a numpy task, else the tensor as it is."""
        return actions.to("cpu", torch.float64).numpy() if is_numpy(self.xp) else actions

    def _wrap(self, obs: Any) -> TensorDict:
        t = torch.as_tensor(obs, dtype=torch.float32).to(self.device)
        return TensorDict({"policy": t, "critic": t}, batch_size=[self.num_envs])
