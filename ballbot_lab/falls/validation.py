"""Validation during a chapter 3 training (`PolicySpec.validation`): the deterministic policy on fixed
falls, scored by the paired reduction of the mean max F_z against the free fall from the same starts.

The starts are drawn once from `validation.seed` (fall i from the stream (seed, i), the test
configurations taken in turn), apart from the training falls (the task's own stream) and the test
falls (`eval.seed`); the free falls (arms held) are simulated once. A fall flagged in either run drops the pair.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from ballbot_lab.core.seeding import episode_seed
from ballbot_lab.falls.spec import PolicySpec
from ballbot_lab.falls.task import ACT_DIM, FallTask, run_episodes
from ballbot_lab.rl.train import Validation

KEY = "validation/reduction"
"""The curve (stored as `train/validation/reduction`): percent, step = the 0-based iteration after
which it was measured."""


class FallValidation:
    """The validation falls of `spec` and their free falls; calling it scores a policy."""

    def __init__(self, spec: PolicySpec, nthread: int = 0):
        v = spec.validation
        tests = spec.test_arms
        self.task = FallTask(spec, v.falls, nthread=nthread)
        self.states = [
            self.task.draw_state(np.random.default_rng(episode_seed(v.seed, i)), tests[i % len(tests)])
            for i in range(v.falls)
        ]
        # arms held (zero joint velocity): the free fall, bit-identical to `humanoid.engine.free_falls`
        self.free_flagged = run_episodes(self.task, self.states, lambda obs: np.zeros((len(obs), ACT_DIM)))
        self.free_max_fz = self.task.acc.on_host().max_fz.copy()

    def __call__(self, policy: Callable[[np.ndarray], np.ndarray]) -> float:
        """Percent by which `policy` lowers the mean max F_z of the validation falls (NaN if every
        pair is flagged)."""
        flagged = run_episodes(self.task, self.states, policy) | self.free_flagged
        if flagged.all():
            return float("nan")
        ours = float(self.task.acc.on_host().max_fz[~flagged].mean())
        free = float(self.free_max_fz[~flagged].mean())
        return 100.0 * (free - ours) / free


def fall_validation(spec: PolicySpec, nthread: int = 0) -> Validation | None:
    """`rl.train.train`'s validation for a chapter 3 spec (None when `validation.every` is 0)."""
    if spec.validation.every == 0:
        return None
    return Validation(spec.validation.every, FallValidation(spec, nthread), key=KEY)
