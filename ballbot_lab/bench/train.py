"""Chapter 3 training throughput: env steps/s with the policy in the loop against the bare batch
engine on the same model, and the split of a PPO iteration into simulation and learning.

"Env step" = one control step of one robot (at 12.5 Hz on a 200 Hz simulator: 16 simulator steps).
The bare engine steps the same number of robots, `decimation` simulator steps per env step, with
`Batch.step` and nothing else; the loop with the policy runs rsl-rl's actor (inference) on the
observations, the VecEnv's action integration, damage statistics, rewards and resets.

The two are timed in lockstep (`lockstep`): one env step of the bare engine, then one of the loop,
from the same falls, so that both see the machine at the same speed. A shared host's speed drifts
by 10-30 % within seconds; timed one after the other, 9 s apart, the ratio moved by as much.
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
    bare_s_in_parts: float = 0.0
    """The bare engine's seconds per env step in that repetition's lockstep, beside parts["physics"]:
    what the loop's own physics costs more (the policy's arm motion, recording, caches)."""
    replay_env_steps_per_s: float = 0.0
    """A twin simulator on its own, given exactly the loop's simulator calls of each env step (its
    resets, arm targets and rollouts, without recording): the loop's own physics, no loop."""
    policy_seed: int = 0
    """torch's seed for the untrained policy: its arm motions, and so the physics, depend on it."""

    @property
    def ratio(self) -> float:
        return self.policy_env_steps_per_s / self.bare_env_steps_per_s

    @property
    def ratio_same_physics(self) -> float:
        """The loop against its own physics on the twin: what is lost between control steps."""
        return self.policy_env_steps_per_s / self.replay_env_steps_per_s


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


def profile_parts(
    env: Any, policy: Callable[[Any], Any], states: list, steps: int, bare: Callable[[], None] | None = None
) -> dict[str, float]:
    """Seconds per env step of each of `PARTS`, the loop with the policy instrumented. The resets'
    own observation is counted under resets' caller, `observation` (as in an uninstrumented loop).
    With `bare` (one env step of the bare engine), it runs in lockstep with the loop, and its
    seconds per env step are returned as "bare" beside the parts."""
    spent = dict.fromkeys(PARTS, 0.0)
    with _instrumented(env, spent):
        bare_s, total, _ = lockstep(env, _timed(policy, "policy", spent), states, steps, bare)
    spent["other"] = total - sum(v for k, v in spent.items() if k != "other")
    per_step = {k: v / (steps * env.num_envs) for k, v in spent.items()}
    return per_step if bare is None else {**per_step, "bare": bare_s / (steps * env.num_envs)}


def lockstep(
    env: Any,
    policy: Callable[[Any], Any],
    states: list,
    steps: int,
    bare: Callable[[], None] | None = None,
    twin: Any = None,
) -> tuple[float, float, float]:
    """(seconds of the bare engine, of the loop, of the twin) over `steps` env steps of `env` from
    `states` with `policy`: each env step of the loop right after one of `bare`, and right before
    the twin simulator (`engines.cpu.BatchSimulator`) replays that step's simulator calls (0 for
    each left out)."""
    task = env.task
    mirror = _Mirror(task.sim) if twin is not None else None
    if mirror is not None:
        task.sim = mirror
    try:
        task.reset(states=states)
        obs = env.get_observations()
        if mirror is not None:
            mirror.replay(twin)
        bare_s = loop_s = twin_s = 0.0
        with torch.inference_mode():
            for _ in range(steps):
                t0 = time.perf_counter()
                if bare is not None:
                    bare()
                t1 = time.perf_counter()
                obs, _, _, _ = env.step(policy(obs))
                t2 = time.perf_counter()
                if mirror is not None:
                    mirror.replay(twin)
                t3 = time.perf_counter()
                bare_s, loop_s, twin_s = bare_s + t1 - t0, loop_s + t2 - t1, twin_s + t3 - t2
    finally:
        if mirror is not None:
            task.sim = mirror.inner
    return bare_s, loop_s, twin_s


class _Mirror:
    """Stands in for the task's simulator: every call passes through, and those that change the
    simulations (resets, writes, forward passes, rollouts) are kept to be replayed on a twin."""

    CALLS = ("reset", "set", "forward", "rollout")

    def __init__(self, inner: Any):
        self.inner = inner
        self.calls: list[tuple[str, tuple, dict]] = []

    def __getattr__(self, name: str) -> Any:
        value = getattr(self.inner, name)
        if name not in self.CALLS:
            return value

        def call(*args: Any, **kwargs: Any) -> Any:
            self.calls.append((name, args, kwargs))
            return value(*args, **kwargs)

        return call

    def replay(self, twin: Any) -> None:
        """The kept calls on `twin`, in order (rollouts without records), then forgotten. The
        arrays are the loop's own (its buffers hold them until its next step): no copies."""
        for name, args, kwargs in self.calls:
            if name == "rollout":
                twin.rollout(*args, control=kwargs.get("control"), record=())
            else:
                getattr(twin, name)(*args, **kwargs)
        self.calls.clear()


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
    from ballbot_lab.rl.train import bf16_update, update_threads, with_threads

    alg = copy.deepcopy(runner.alg)
    update = with_threads(bf16_update(alg.update) if bf16 else alg.update, update_threads())  # as a training's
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
    policy_seed: int = 0,
) -> TrainBench:
    from ballbot_lab.engines.cpu import BatchSimulator
    from ballbot_lab.falls.vecenv import FallVecEnv
    from ballbot_lab.rl.train import COLLECTION_THREADS, make_runner, torch_threads

    spec = bench_spec(num_envs, horizon, control_hz)
    env = FallVecEnv(FallTask(spec, num_envs, nthread=nthread, seed=0))
    with contextlib.redirect_stdout(io.StringIO()), torch.random.fork_rng():  # rsl-rl prints its model summary
        torch.manual_seed(policy_seed)
        policy = make_runner(spec, env).get_inference_policy()
    bare = mjbatch.Batch(env.task.fm.model, num_envs, nthread=nthread)
    twin = BatchSimulator(env.task.fm.model, num_envs, nthread=nthread)
    dec = env.task.decimation
    # the bare engine steps the same kind of falls (same initial states, arms held), so that both
    # loops pay for the same contacts
    rng = np.random.default_rng(0)
    states = [env.task.draw_state(rng, spec.arms) for _ in range(num_envs)]
    qpos = np.array([q for q, _, _ in states])
    ctrl = np.zeros((num_envs, env.task.fm.model.nu))
    ctrl[:, env.task.fm.arm_actuator_ids] = qpos[:, env.task.fm.arm_qpos_adr]
    qvel = np.array([v for _, v, _ in states])

    def bare_step() -> None:
        bare.step(nstep=dec)

    def bare_from_the_falls() -> Callable[[], None]:
        bare.reset()
        bare.bind("qpos")[:], bare.bind("qvel")[:], bare.bind("ctrl")[:] = qpos, qvel, ctrl
        bare.forward()
        return bare_step

    bare_s = policy_s = twin_s = 0.0
    with torch_threads(COLLECTION_THREADS):  # as a training steps its robots
        for _ in range(repeats):
            b, p, t = lockstep(env, policy, states, steps, bare_from_the_falls(), twin)
            bare_s, policy_s, twin_s = bare_s + b, policy_s + p, twin_s + t
        parts = profile_parts(env, policy, states, steps, bare_from_the_falls())
    env_steps = num_envs * steps * repeats
    bare_in_parts = parts.pop("bare")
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
        env_steps / bare_s,
        env_steps / policy_s,
        result.iterations,
        result.sim_s / result.iterations,
        result.learn_s / result.iterations,
        update_s,
        parts,
        bare_in_parts,
        env_steps / twin_s,
        policy_seed,
    )
