"""One robot of a batched task as a gymnasium environment: the reset / step skeleton shared by
`BallbotFall-v0` (`falls/gym_env.py`) and `BallbotBalance-v0` (`balance/gym_env.py`).

Each env documents itself in its class docstring and builds its task from its own typed
constructor arguments; this base keeps the rest in one place: the spaces, the refusal of a render
mode, seeding through `np_random`, a reset before the first step (and after an episode ends), NaN
observations at reset zeroed, and `info` carrying every reward term under its name (the reward is
their sum).
"""

from __future__ import annotations

from typing import Any, ClassVar, Protocol

import gymnasium
import numpy as np
from gymnasium import spaces


class BatchTask(Protocol):
    """The batched task a single-robot env drives (`FallTask`, `BalanceTask`) with one robot."""

    def observe(self, ids: np.ndarray | None = None) -> np.ndarray: ...

    def step(self, actions: np.ndarray, ids: np.ndarray | None = None) -> Any: ...


class SingleRobotEnv(gymnasium.Env[np.ndarray, np.ndarray]):
    """Robot 0 of `self.task` (built by the subclass's constructor after `super().__init__`).

    A subclass sets the class attributes and implements `_start_episode` (reset robot 0 from a
    state drawn with `self.np_random`; the reset's `info`) and `_step_info` (what `info` holds
    besides the reward terms)."""

    metadata = {"render_modes": []}
    env_id: ClassVar[str]
    """The registered id, named in errors."""
    obs_dim: ClassVar[int]
    act_dim: ClassVar[int]
    terms: ClassVar[tuple[str, ...]]
    """The reward terms, each in a step's `info`; the reward is their sum."""
    task: BatchTask

    def __init__(self, render_mode: str | None = None):
        if render_mode is not None:
            raise ValueError(f"{self.env_id} does not render (render_mode={render_mode!r})")
        self.observation_space = spaces.Box(-np.inf, np.inf, (self.obs_dim,), np.float64)
        self.action_space = spaces.Box(-1.0, 1.0, (self.act_dim,), np.float32)
        self.render_mode = None
        self._running = False

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        info = self._start_episode()
        self._running = True
        return np.nan_to_num(self.task.observe())[0], info

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        if not self._running:
            raise RuntimeError(f"{self.env_id}: call reset() before step() (and after an episode ends)")
        result = self.task.step(np.asarray(action, dtype=np.float64).reshape(1, self.act_dim))
        done, time_out = bool(result.done[0]), bool(result.time_out[0])
        self._running = not done
        info: dict[str, Any] = {name: float(result.terms[name][0]) for name in self.terms}
        info.update(self._step_info(result))
        return result.obs[0], float(result.reward[0]), done and not time_out, time_out, info

    def _start_episode(self) -> dict[str, Any]:
        """Reset robot 0 to a state drawn from `self.np_random`; the reset's `info`."""
        raise NotImplementedError

    def _step_info(self, result: Any) -> dict[str, Any]:
        """`info` entries of a step besides the reward terms (robot 0 of `result`)."""
        raise NotImplementedError
