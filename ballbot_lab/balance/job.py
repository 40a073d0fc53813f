"""The chapter 5 job: train a balancing policy (PPO) or take the LQR, then test it.

Test (thesis section 5.3): `eval.episodes` seeded episodes of `eval.duration_s` seconds each with
the deterministic controller; episode e starts from the perturbation drawn from
(eval.seed, e). Stored: the metric rows of `balance/metrics.py` (`eval/...`), the training curves
(`train/...`), and one `eval_trace` .npz holding every control step of every test episode (the
figures' and `render`'s source; its format is `balance/trace.py`'s).
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from ballbot_lab.balance import trace
from ballbot_lab.balance.metrics import episode_metrics, summary_rows
from ballbot_lab.balance.spec import BalanceSpec
from ballbot_lab.balance.trace import TRACE_ARTIFACT, BalanceTrace
from ballbot_lab.core.results import Artifact, JobResult, Stage, job_result
from ballbot_lab.core.seeding import episode_seed

if TYPE_CHECKING:
    from ballbot_lab.balance.task import BalanceTask


def run_balance(
    spec: BalanceSpec, run_dir: Path, nthread: int = 0, *, train: bool = True, evaluate: bool = True
) -> JobResult:
    """Train (controller "ppo") and test; returns the rows and files to store."""
    run_dir.mkdir(parents=True, exist_ok=True)

    def training() -> Stage:
        from ballbot_lab.rl.train import train as train_ppo
        from ballbot_lab.rl.train import training_rows

        return training_rows(train_ppo(spec, run_dir / "train", nthread=nthread, env_factory=balance_env))

    return job_result(
        training if spec.controller == "ppo" and train else None,
        (lambda: evaluate_balance(spec, run_dir, nthread=nthread)) if evaluate else None,
    )


def balance_env(spec: BalanceSpec, num_envs: int, *, nthread: int = 0, seed: int = 0):
    """The rsl-rl environment a balancing policy trains on."""
    from ballbot_lab.balance.task import BalanceTask
    from ballbot_lab.balance.vecenv import BalanceVecEnv

    return BalanceVecEnv(BalanceTask(spec, num_envs, nthread=nthread, seed=seed))


def eval_task(spec: BalanceSpec, nthread: int = 0):
    """The task of a run's test episodes: one robot per episode, `eval.duration_s` long."""
    from ballbot_lab.balance.task import BalanceTask

    sim = dataclasses.replace(spec.sim, episode_s=spec.eval.duration_s)
    return BalanceTask(dataclasses.replace(spec, sim=sim), spec.eval.episodes, nthread=nthread, seed=spec.eval.seed)


def eval_starts(task, spec: BalanceSpec) -> list[tuple[np.ndarray, np.ndarray]]:
    """The seeded starts of the test episodes: episode e draws from (eval.seed, e)."""
    return [task.draw_state(np.random.default_rng(episode_seed(spec.eval.seed, e))) for e in range(spec.eval.episodes)]


def controller_for(spec: BalanceSpec, run_dir: Path) -> Callable[[BalanceTask], Callable[[np.ndarray], np.ndarray]]:
    """The deterministic controller of a run, bound to a task (the LQR reads the task's state); with
    `eval.symmetry = "c3"` the trained policy averaged over the three-fold symmetry (`balance/symmetry.py`)."""
    if spec.controller == "lqr":
        from ballbot_lab.balance.lqr import lqr_controller

        return lqr_controller
    from ballbot_lab.rl.train import load_policy

    policy = load_policy(run_dir / "train")
    if spec.eval.symmetry == "c3":
        from ballbot_lab.balance.symmetry import symmetrised

        policy = symmetrised(policy)
    return lambda task: policy


def evaluate_balance(
    spec: BalanceSpec, run_dir: Path, nthread: int = 0
) -> tuple[list[tuple[str, int, float]], list[Artifact]]:
    from ballbot_lab.balance.task import run_balance_episodes

    start = time.perf_counter()
    task = eval_task(spec, nthread)
    steps = math.ceil(spec.eval.duration_s * spec.sim.control_hz - 1e-9)
    traces = run_balance_episodes(task, eval_starts(task, spec), controller_for(spec, run_dir)(task), steps)
    control_dt = 1.0 / spec.sim.control_hz
    per_episode = [
        episode_metrics(
            traces.t,
            traces.tilt_deg[e],
            traces.ball_xy[e],
            traces.actions[e],
            int(traces.length[e]),
            control_dt,
            spec.eval.settle_s,
            traces.speed_xy[e],
        )
        for e in range(spec.eval.episodes)
    ]
    rows = summary_rows(per_episode, list(traces.ended), spec.eval.duration_s)
    path = run_dir / f"{TRACE_ARTIFACT}.npz"
    trace.save(
        path,
        BalanceTrace.of(
            traces, action_names=task.physics.bm.action_names, paradigm=spec.paradigm, control_dt=control_dt
        ),
    )
    rows.append(("eval/wall_s", 0, time.perf_counter() - start))
    return rows, [Artifact.of(TRACE_ARTIFACT, path)]
