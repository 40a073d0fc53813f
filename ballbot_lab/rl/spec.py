"""The PPO section every trained kind shares (rsl-rl's OnPolicyRunner)."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, ClassVar

from ballbot_lab.core.errors import UserError, closest
from ballbot_lab.core.spec import MAX_ENVS, check_count, robots_bytes

MAX_EPOCHS = 1000
"""Most passes over one batch (the thesis: 4)."""
MAX_LAYERS = 16
MAX_UNITS = 16_384
"""Largest hidden layer: a 16384 x 16384 layer alone holds 1 GiB of float32 weights (the thesis: 512)."""
SAMPLE_BYTES = 4 * 8
"""Bytes per float of a rollout sample in rsl-rl's storage, with its copies (observations for actor
and critic, actions, their mean and std, log-prob, value, return, advantage): float32 x 8, rounded up."""


SCHEDULES = ("adaptive", "fixed", "linear")
"""The learning-rate schedules (`PPOSpec.schedule`)."""


@dataclass(frozen=True)
class PPOSpec:
    """PPO on rsl-rl's OnPolicyRunner. The defaults of num_envs, horizon, minibatch_size, epochs,
    kl_target, hidden and total_steps are the thesis' Table 3.1 (chapter 4's Table 4.1 in
    `Ch4PPOSpec`); the thesis gives none of the others (activation, learning_rate, gamma, lam, clip,
    entropy_coef, init_noise_std): those defaults are ours, rsl-rl's usual values, and marked so."""

    LEGACY: ClassVar[dict[str, Any]] = {"bf16": False, "schedule": "adaptive"}
    """Fields added after runs were stored, at the value those runs had (`core.spec.LEGACY`)."""

    num_envs: int = 8192
    """Robots simulated in parallel."""
    horizon: int = 32
    """Control steps per environment per update (rsl-rl num_steps_per_env)."""
    minibatch_size: int = 131072
    """Samples per mini-batch; num_envs * horizon must be a multiple of it."""
    epochs: int = 4
    """Passes over each batch (num_learning_epochs)."""
    kl_target: float = 0.016
    """Desired KL of the adaptive learning-rate schedule."""
    schedule: str = "adaptive"
    """Ours: the learning rate, "adaptive" (rsl-rl's KL-driven schedule, from `learning_rate`,
    aiming at `kl_target`), "fixed" (`learning_rate` throughout) or "linear" (from `learning_rate`
    at the first iteration down to `learning_rate` / iterations at the last, set by the trainer)."""
    hidden: tuple[int, ...] = (256, 128, 64)
    """Hidden units of the actor and the critic MLPs."""
    activation: str = "elu"
    """Ours for chapter 3 (the thesis names ELU only for chapter 4's network, section 4.3.1)."""
    total_steps: int = 786_000_000
    """Environment (control) steps over the whole training."""
    learning_rate: float = 1e-3
    """Ours (rsl-rl's default), not in Table 3.1."""
    gamma: float = 0.99
    """Ours (rsl-rl's default), not in Table 3.1."""
    lam: float = 0.95
    """Ours (rsl-rl's default GAE lambda), not in Table 3.1."""
    clip: float = 0.2
    """Ours (rsl-rl's default), not in Table 3.1."""
    entropy_coef: float = 0.005
    """Ours, not in Table 3.1."""
    init_noise_std: float = 1.0
    """Ours (rsl-rl's default initial action std), not in Table 3.1."""
    save_interval: int = 50
    """Iterations between checkpoints (an interrupted training resumes from the last)."""
    bf16: bool = False
    """Ours: run the PPO update's forward passes under bfloat16 autocast (CPU or CUDA; the weights,
    the optimizer and the rollouts stay float32). Off by default: on the first 2-core development
    CPU (no bf16 instructions) it made the update 2.5x slower, on its newer one (AVX-512 bf16) 1.33x
    faster, and the stored runs are float32 (docs/training.md); `bench train` measures both on the
    machine at hand."""

    @property
    def iterations(self) -> int:
        return max(1, math.ceil(self.total_steps / (self.num_envs * self.horizon)))

    @property
    def num_mini_batches(self) -> int:
        return (self.num_envs * self.horizon) // self.minibatch_size

    def memory_bytes(self, obs_dim: int, act_dim: int) -> int:
        """Memory of a training: the robots, rsl-rl's rollout storage and the two MLPs with their
        gradients and Adam moments."""
        sizes = (obs_dim, *self.hidden)
        params = sum((a + 1) * b for a, b in zip(sizes, sizes[1:])) + (self.hidden[-1] + 1) * act_dim
        rollout = self.num_envs * self.horizon * (obs_dim + act_dim) * SAMPLE_BYTES
        return robots_bytes(self.num_envs) + rollout + 2 * 4 * 4 * params

    def validate(self, where: str) -> None:
        if self.schedule not in SCHEDULES:
            raise UserError(
                f"{where}.schedule = {self.schedule!r}: choose one of {', '.join(SCHEDULES)}"
                f"{closest(self.schedule, SCHEDULES)}"
            )
        for name in ("num_envs", "horizon", "minibatch_size", "epochs", "total_steps", "save_interval"):
            if getattr(self, name) < 1:
                raise UserError(f"{where}.{name} must be at least 1, got {getattr(self, name)}")
        check_count(f"{where}.num_envs", self.num_envs, MAX_ENVS, "robots", "the thesis trains 8192")
        check_count(f"{where}.epochs", self.epochs, MAX_EPOCHS, "passes per batch", "the thesis makes 4")
        if (self.num_envs * self.horizon) % self.minibatch_size:
            raise UserError(
                f"{where}: num_envs * horizon = {self.num_envs * self.horizon} is not a multiple of "
                f"minibatch_size = {self.minibatch_size}"
            )
        if not self.hidden or any(h < 1 for h in self.hidden):
            raise UserError(f"{where}.hidden must list positive layer sizes, got {list(self.hidden)}")
        if len(self.hidden) > MAX_LAYERS or max(self.hidden) > MAX_UNITS:
            raise UserError(
                f"{where}.hidden = {list(self.hidden)} is above the limit of {MAX_LAYERS} layers of at most "
                f"{MAX_UNITS} units (the thesis: [512, 256, 128])"
            )
        if not 0 < self.learning_rate <= 1:
            raise UserError(f"{where}.learning_rate must be in (0, 1], got {self.learning_rate:g}")
        for name in ("kl_target", "clip", "init_noise_std"):
            if not getattr(self, name) > 0:
                raise UserError(f"{where}.{name} must be > 0, got {getattr(self, name):g}")
        if not 0 < self.gamma <= 1 or not 0 <= self.lam <= 1:
            raise UserError(f"{where}: need 0 < gamma <= 1 and 0 <= lam <= 1, got {self.gamma:g}, {self.lam:g}")
        if self.entropy_coef < 0:
            raise UserError(f"{where}.entropy_coef must be >= 0, got {self.entropy_coef:g}")
        if self.activation not in ("elu", "relu", "tanh"):
            raise UserError(f"{where}.activation = {self.activation!r}: choose elu, relu or tanh")
