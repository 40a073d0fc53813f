"""Chapter 3 training throughput: env steps/s with the policy in the loop against the bare batch
engine on the same model, and the split of a PPO iteration into simulation and learning.

"Env step" = one control step of one robot (at 12.5 Hz on a 200 Hz simulator: 16 simulator steps).
The bare engine steps the same number of robots, `decimation` simulator steps per env step, with
`Batch.step` and nothing else; the loop with the policy runs rsl-rl's actor (inference) on the
observations, the VecEnv's action integration, damage statistics, rewards and resets.
"""

from __future__ import annotations

import contextlib
import copy
import io
import tempfile
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import torch
from mujoco import batch as mjbatch

from ballbot_lab.core.spec import SimSpec
from ballbot_lab.falls.spec import PolicySpec
from ballbot_lab.falls.task import FallTask
from ballbot_lab.rl.spec import PPOSpec


@dataclass(frozen=True)
class TrainBench:
    num_envs: int
    decimation: int
    """Physics steps per env step."""
    physics_hz: float
    bare_env_steps_per_s: float
    policy_env_steps_per_s: float
    iterations: int
    collection_s_per_iteration: float
    learning_s_per_iteration: float
    update_s: dict[str, float] = field(default_factory=dict)
    """Seconds of one PPO update (all epochs and mini-batches) on the same collected batch, "fp32"
    and "bf16" (`ppo.bf16`), each the best of 2."""
    parts: dict[str, float] = field(default_factory=dict)
    """Seconds per env step of each part of the loop with the policy (`PARTS`), from one extra,
    instrumented repetition; "other" is what the named parts leave (VecEnv bookkeeping, tensors)."""

    @property
    def ratio(self) -> float:
        return self.policy_env_steps_per_s / self.bare_env_steps_per_s


PARTS = ("physics", "damage", "rewards", "observation", "resets", "policy", "other")
"""The parts of one env step: MuJoCo's rollout of the control step, folding its contact forces into
the damage statistics, the reward terms, the observation, episode resets, the policy's inference,
and the rest (action clipping and target schedule, numpy/torch conversions, the VecEnv's
bookkeeping)."""


class _Timed:
    """A stand-in for an object whose named methods are timed into `spent[part]`."""

    def __init__(self, inner: Any, methods: dict[str, str], spent: dict[str, float]):
        self._inner, self._methods, self._spent = inner, methods, spent

    def __getattr__(self, name: str) -> Any:
        value = getattr(self._inner, name)
        return _timed(value, self._methods[name], self._spent) if name in self._methods else value


def _timed(fn: Callable[..., Any], part: str, spent: dict[str, float]) -> Callable[..., Any]:
    def call(*args: Any, **kwargs: Any) -> Any:
        t0 = time.perf_counter()
        try:
            return fn(*args, **kwargs)
        finally:
            spent[part] += time.perf_counter() - t0

    return call


@contextlib.contextmanager
def _instrumented(env: Any, spent: dict[str, float]) -> Iterator[None]:
    """Time the parts of `env`'s step (module functions of the fall task, the task's and the batch's
    methods) for the duration of the block; everything is put back after."""
    from ballbot_lab.falls import task as task_module

    task = env.task
    saved = (task_module.fold_chunk, task_module.reward_terms, task.sim, task.observe, task.reset)
    task_module.fold_chunk = _timed(task_module.fold_chunk, "damage", spent)
    task_module.reward_terms = _timed(task_module.reward_terms, "rewards", spent)
    task.sim = _Timed(task.sim, {"rollout": "physics"}, spent)
    task.observe = _timed(task.observe, "observation", spent)
    task.reset = _timed(task.reset, "resets", spent)
    try:
        yield
    finally:
        task_module.fold_chunk, task_module.reward_terms, task.sim, task.observe, task.reset = saved


def profile_parts(env: Any, policy: Callable[[Any], Any], states: list, steps: int) -> dict[str, float]:
    """Seconds per env step of each of `PARTS`, the loop with the policy instrumented. The resets'
    own observation is counted under resets' caller, `observation` (as in an uninstrumented loop)."""
    spent = dict.fromkeys(PARTS, 0.0)
    timed_policy = _timed(policy, "policy", spent)
    env.task.reset(states=states)
    obs = env.get_observations()
    with _instrumented(env, spent), torch.inference_mode():
        t0 = time.perf_counter()
        for _ in range(steps):
            obs, _, _, _ = env.step(timed_policy(obs))
        total = time.perf_counter() - t0
    spent["other"] = total - sum(v for k, v in spent.items() if k != "other")
    return {k: v / (steps * env.num_envs) for k, v in spent.items()}


def collect_batch(runner: Any) -> None:
    """Fill `runner`'s rollout storage as one iteration of `learn` does (no update)."""
    alg, env = runner.alg, runner.env
    obs = env.get_observations()
    with torch.inference_mode():
        for _ in range(runner.cfg["num_steps_per_env"]):
            obs, rewards, dones, extras = env.step(alg.act(obs))
            alg.process_env_step(obs, rewards, dones, extras)
        alg.compute_returns(obs)


def update_on_copy(runner: Any, *, bf16: bool, seed: int = 0) -> tuple[dict[str, float], float]:
    """One PPO update of a copy of `runner`'s algorithm on its filled storage, fp32 or under bf16
    autocast (the mini-batch order seeded): its losses and its seconds. The runner is unchanged."""
    from ballbot_lab.rl.train import bf16_update

    alg = copy.deepcopy(runner.alg)
    update = bf16_update(alg.update) if bf16 else alg.update
    torch.manual_seed(seed)
    t0 = time.perf_counter()
    losses = update()
    return {k: float(v) for k, v in losses.items()}, time.perf_counter() - t0


@dataclass(frozen=True)
class EngineTraining:
    """A short PPO training of the bench's task on one engine: its throughput and its time split."""

    engine: str
    device: str
    iterations: int
    env_steps_per_s: float
    """Env steps over simulation + learning time."""
    physics_steps_per_s: float
    collection_s_per_iteration: float
    learning_s_per_iteration: float


def engine_training(
    engine: str, num_envs: int, horizon: int, control_hz: float, iterations: int, nthread: int = 0
) -> EngineTraining:
    """`iterations` PPO iterations of the bench task with `sim.engine = engine` (PPO on the engine's
    learner device), timed by the trainer itself."""
    from ballbot_lab.engines.base import learner_device

    spec = bench_spec(num_envs, horizon, control_hz, engine)
    result = short_training(spec, iterations, nthread)
    seconds = result.sim_s + result.learn_s
    env_steps = num_envs * horizon * result.iterations
    return EngineTraining(
        engine,
        learner_device(engine),
        result.iterations,
        env_steps / seconds,
        env_steps * spec.physics.steps_per_control(spec.sim) / seconds,
        result.sim_s / result.iterations,
        result.learn_s / result.iterations,
    )


def short_training(spec: PolicySpec, iterations: int, nthread: int = 0) -> Any:
    """`iterations` PPO iterations of `spec` in a throwaway folder: the trainer's `TrainResult`, with
    its own collection and learning times."""
    from ballbot_lab.falls.vecenv import fall_env
    from ballbot_lab.rl.train import train

    run = replace(spec, ppo=replace(spec.ppo, total_steps=spec.ppo.num_envs * spec.ppo.horizon * iterations))
    with tempfile.TemporaryDirectory() as tmp:
        return train(run, Path(tmp), nthread=nthread, env_factory=fall_env)


def bench_spec(num_envs: int, horizon: int, control_hz: float, engine: str = "mujoco") -> PolicySpec:
    return PolicySpec(
        sim=SimSpec(sim_hz=200.0, control_hz=control_hz, engine=engine),
        ppo=PPOSpec(num_envs=num_envs, horizon=horizon, minibatch_size=num_envs * horizon // 4, hidden=(256, 128, 64)),
    )


def bench_train(
    num_envs: int = 512,
    horizon: int = 24,
    control_hz: float = 12.5,
    steps: int = 48,
    iterations: int = 3,
    nthread: int = 0,
    repeats: int = 2,
) -> TrainBench:
    from ballbot_lab.falls.vecenv import FallVecEnv
    from ballbot_lab.rl.train import make_runner

    spec = bench_spec(num_envs, horizon, control_hz)
    env = FallVecEnv(FallTask(spec, num_envs, nthread=nthread, seed=0))
    with contextlib.redirect_stdout(io.StringIO()):  # rsl-rl prints its model summary
        policy = make_runner(spec, env).get_inference_policy()
    bare = mjbatch.Batch(env.task.fm.model, num_envs, nthread=nthread)
    dec = env.task.decimation
    # the bare engine steps the same kind of falls (same initial states, arms held), so that both
    # loops pay for the same contacts
    rng = np.random.default_rng(0)
    states = [env.task.draw_state(rng, spec.arms) for _ in range(num_envs)]
    qpos = np.array([q for q, _, _ in states])
    ctrl = np.zeros((num_envs, env.task.fm.model.nu))
    ctrl[:, env.task.fm.arm_actuator_ids] = qpos[:, env.task.fm.arm_qpos_adr]
    best_policy = best_bare = 0.0
    for _ in range(repeats):
        env.task.reset(states=states)
        obs = env.get_observations()
        t0 = time.perf_counter()
        with torch.inference_mode():
            for _ in range(steps):
                obs, _, _, _ = env.step(policy(obs))
        best_policy = max(best_policy, num_envs * steps / (time.perf_counter() - t0))

        bare.reset()
        bare.bind("qpos")[:], bare.bind("qvel")[:], bare.bind("ctrl")[:] = qpos, [v for _, v, _ in states], ctrl
        bare.forward()
        t0 = time.perf_counter()
        for _ in range(steps):
            bare.step(nstep=dec)
        best_bare = max(best_bare, num_envs * steps / (time.perf_counter() - t0))

    parts = profile_parts(env, policy, states, steps)
    with contextlib.redirect_stdout(io.StringIO()):
        runner = make_runner(spec, env)
    collect_batch(runner)
    update_s = {
        name: min(update_on_copy(runner, bf16=bf16)[1] for _ in range(2))
        for name, bf16 in (("fp32", False), ("bf16", True))
    }
    result = short_training(spec, iterations, nthread)
    return TrainBench(
        num_envs,
        dec,
        spec.physics.hz,
        best_bare,
        best_policy,
        result.iterations,
        result.sim_s / result.iterations,
        result.learn_s / result.iterations,
        update_s,
        parts,
    )
