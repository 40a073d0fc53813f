"""rsl-rl's `VecEnv` over the batched balancing task: every robot always active, reset by the env.

As `rl/vecenv.py`'s `FallVecEnv`: rsl-rl 5.5 never calls a reset, so `step` restarts finished robots
and returns, for them, the first observation of their new episode. Observations are one float32
group shared by actor and critic (`{"policy": obs, "critic": obs}`, the thesis' symmetric
actor-critic); `dones` are int64 (0/1).

Unlike the fall task, the 40 s limit here is a truncation, not a terminal state: a robot still
balancing at 40 s would go on earning r_o, so `extras["time_outs"]` is True for the robots that
timed out with this step and rsl-rl bootstraps their value. Falling, saturating and flagged
episodes are terminal.
"""

from __future__ import annotations

import numpy as np
import torch
from rsl_rl.env import VecEnv
from tensordict import TensorDict

from ballbot_lab.balance.task import ACT_DIM, TERMS, BalanceTask
from ballbot_lab.spec import spec_to_dict

ENDS = ("time_outs", "fell", "saturated", "flagged")


class BalanceVecEnv(VecEnv):
    """`task.n` balancing robots as one rsl-rl environment (CPU tensors). Construction starts every
    robot's first episode (`task.reset()`, perturbations drawn from the task's rng).

    `extras["log"]` of every step holds the mean of each reward term over the robots
    (`/reward/<term>`) and, when robots finished with this step, their returns and lengths
    (`/episode/return`, `/episode/length`); rsl-rl's logger averages each key over the iteration.
    The same numbers, summed exactly, are kept for `pop_stats()`, which the trainer reads once per
    iteration.

    `episode_length_buf` is the task's per-robot control-step counter. rsl-rl's
    `learn(init_at_random_ep_len=True)` assigns it random values in [0, max_episode_length): a
    balancing episode has no special start (every robot starts from a small perturbation), so the
    assignment is honoured. It moves each robot's time-out closer (its current episode ends that
    many steps early), which spreads the first wave of time-outs over the first 40 s instead of
    having all robots time out together. The episode's own statistics (length) count the assigned
    offset.
    """

    def __init__(self, task: BalanceTask):
        self.task = task
        self.num_envs = task.n
        self.num_actions = ACT_DIM
        self.device = "cpu"
        self.cfg = {"num_envs": task.n, **spec_to_dict(task.spec)}
        self.max_episode_length = task.max_control_steps
        self._return = np.zeros(task.n)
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
        steps = torch.as_tensor(value).to("cpu", torch.long).numpy().reshape(self.num_envs)
        self.task.control_steps[:] = np.clip(steps, 0, self.max_episode_length - 1)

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
            returns = self._return[done]
            lengths = task.control_steps[done]
            log["/episode/return"] = torch.as_tensor(returns, dtype=torch.float32)
            log["/episode/length"] = torch.as_tensor(lengths, dtype=torch.float32)
            s["episodes"] += len(done)
            s["return"] += float(returns.sum())
            s["length"] += int(lengths.sum())
            for key, flags in zip(ENDS, (result.time_out, result.fell, result.saturated, result.flagged)):
                s[key] += int(flags[done].sum())
            task.reset(done)
            self._return[done] = 0.0
            obs = obs.copy()
            obs[done] = np.nan_to_num(task.observe(done))

        self._obs = self._wrap(obs)
        rewards = torch.as_tensor(result.reward, dtype=torch.float32)
        dones = torch.as_tensor(result.done, dtype=torch.long)
        extras = {"time_outs": torch.as_tensor(result.time_out, dtype=torch.bool), "log": log}
        return self._obs, rewards, dones, extras

    # ------------------------------------------------------------------ statistics
    def pop_stats(self) -> dict[str, float]:
        """Means since the last call: reward per robot-step (`reward/mean`), each term
        (`reward/<term>`) and, if episodes finished, `episode/return` and `episode/length` (control
        steps); plus the counts `episode/count`, `episode/time_outs`, `episode/fell`,
        `episode/saturated`, `episode/flagged` (each finished episode in exactly one of the last four)."""
        s = self._stats
        out: dict[str, float] = {}
        if s["steps"]:
            out["reward/mean"] = s["reward"] / s["steps"]
            out.update({f"reward/{name}": s[name] / s["steps"] for name in TERMS})
        out["episode/count"] = float(s["episodes"])
        for key in ENDS:
            out[f"episode/{key}"] = float(s[key])
        if s["episodes"]:
            out["episode/return"] = s["return"] / s["episodes"]
            out["episode/length"] = s["length"] / s["episodes"]
        self._clear_stats()
        return out

    def _clear_stats(self) -> None:
        self._stats = dict.fromkeys(("steps", "reward", *TERMS, "episodes", "return", "length", *ENDS), 0)

    def _wrap(self, obs: np.ndarray) -> TensorDict:
        t = torch.as_tensor(obs, dtype=torch.float32)
        return TensorDict({"policy": t, "critic": t}, batch_size=[self.num_envs])
