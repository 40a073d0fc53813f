"""Chapter 3 replays for `render`: a free-fall run's episode and a policy run's test fall, stepped again
at the physics rate from their seeded starts (the runs store statistics, not states)."""

from __future__ import annotations

from pathlib import Path

import mujoco
import numpy as np

from ballbot_lab.core.errors import UserError
from ballbot_lab.core.results import Replay, ReplayRequest
from ballbot_lab.falls.freefall_job import initial_states
from ballbot_lab.falls.policy_job import controller_for, eval_starts
from ballbot_lab.falls.spec import FreeFallSpec, PolicySpec
from ballbot_lab.falls.task import ACT_DIM, FallTask, run_episodes
from ballbot_lab.humanoid.model import load_fall_model


def replay_freefall(spec: FreeFallSpec, run_dir: Path, request: ReplayRequest) -> Replay:
    """Episode `request.episode` of a free-fall run, every physics step."""
    if request.test_arms or request.free:
        raise UserError("--test-arms and --free are for policy runs; a free-fall run has one configuration")
    episode = request.episode
    if episode >= spec.episodes:
        raise UserError(f"--episode {episode}: the run has episodes 0..{spec.episodes - 1}")
    fm = load_fall_model(spec.physics)
    qpos0, qvel0, ctrl0 = initial_states(spec, range(episode, episode + 1))
    data = mujoco.MjData(fm.model)
    data.qpos[:], data.qvel[:], data.ctrl[:] = qpos0[0], qvel0[0], ctrl0[0]
    frames = [data.qpos.copy()]
    for _ in range(spec.physics.max_steps(spec.sim)):
        mujoco.mj_step(fm.model, data)
        frames.append(data.qpos.copy())
    return Replay(fm.model, np.array(frames), fm.model.opt.timestep)


def replay_policy(spec: PolicySpec, run_dir: Path, request: ReplayRequest) -> Replay:
    """Test fall `request.episode` of configuration `request.test_arms` (default the first) with the
    run's controller, or the free fall from the same state (`request.free`)."""
    if request.status != "done" and not request.free:
        raise UserError(f"run {request.run_id} is {request.status}: no trained policy to draw (try --free)")
    test = request.test_arms or spec.test_arms[0]
    if test not in spec.test_arms:
        raise UserError(f"--test-arms {test!r}: the run was tested on {', '.join(spec.test_arms)}")
    if request.episode >= spec.eval.episodes:
        raise UserError(f"--episode {request.episode}: the run has test falls 0..{spec.eval.episodes - 1}")
    task = FallTask(spec, 1, nthread=1)
    state = eval_starts(task, spec, test)[request.episode]
    policy = (lambda obs: np.zeros((len(obs), ACT_DIM))) if request.free else controller_for(spec, run_dir)(task)
    task.qpos_log = []
    run_episodes(task, [state], policy)
    steps = np.concatenate([chunk[0] for chunk in task.qpos_log], axis=0)
    return Replay(task.fm.model, np.concatenate([state[0][None], steps], axis=0), task.fm.model.opt.timestep)
