"""`render`: a stored run's fall (or balancing test) drawn offscreen, as an MP4 and a PNG film strip."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated

import mujoco
import numpy as np
import typer

from ballbot_lab.cli.common import Db, RunRoot, open_db, run_root_for, user_errors
from ballbot_lab.core.errors import UserError
from ballbot_lab.kinds import spec_from_json
from ballbot_lab.store import DEFAULT_URL
from ballbot_lab.store import results as store_results
from ballbot_lab.store import runs as store_runs

FPS = 30.0


@user_errors
def render(
    run: Annotated[str, typer.Argument(help="Id (or unique prefix) of a freefall, policy or balance run.")],
    out: Annotated[Path, typer.Option("--out", help="MP4 to write; the film strip goes beside it as .png.")] = Path(
        "fall.mp4"
    ),
    episode: Annotated[
        int, typer.Option(min=0, help="Which episode (test fall, or balancing test episode) of the run.")
    ] = 0,
    test_arms: Annotated[
        str | None, typer.Option("--test-arms", help="Policy runs: the test configuration (default: the first).")
    ] = None,
    free: Annotated[
        bool, typer.Option("--free", help="Policy runs: draw the free fall from the same state instead.")
    ] = False,
    run_root: RunRoot = None,
    db: Db = DEFAULT_URL,
) -> None:
    """Draw one fall (or balancing test episode) of a stored run offscreen (MuJoCo's renderer on
    EGL): MP4 and PNG film strip.

    Example: ballbot-lab render 3f2a --out fall.mp4
    """
    if out.suffix.lower() != ".mp4":
        raise UserError(f"--out {out}: give a .mp4 path (the film strip is written beside it as .png)")
    store = open_db(db, create=False)
    with store.session() as s:
        record = store_runs.resolve_run(s, run)
    spec = spec_from_json(json.dumps(record.spec))
    trunk_body = None
    if record.kind == "balance":
        if record.status != "done":
            raise UserError(f"run {record.id} is {record.status}: no stored test episode to draw")
        from ballbot_lab.balance.trace import TRACE_ARTIFACT

        with store.session() as s:
            stored = {a.name: a.path for a in store_results.list_artifacts(s, record.id)}
        if TRACE_ARTIFACT not in stored:
            raise UserError(f"run {record.id} has no stored test trace; `ballbot-lab evaluate {record.id}` writes one")
        model, qpos, trunk_body = _balance_qpos(spec, run_root_for(db, run_root) / stored[TRACE_ARTIFACT], episode)
    elif record.kind == "freefall":
        model, qpos = _freefall_qpos(spec, episode)
    elif record.kind == "policy":
        if record.status != "done" and not free:
            raise UserError(f"run {record.id} is {record.status}: no trained policy to draw (try --free)")
        run_dir = Path(record.run_dir) if record.run_dir else run_root_for(db, run_root) / record.id
        model, qpos = _policy_qpos(spec, run_dir, episode, test_arms, free)
    else:
        raise UserError(f"run {record.id} is a {record.kind} run; render takes freefall, policy and balance runs")
    from ballbot_lab.render import render_rollout

    frame_dt = model.opt.timestep if trunk_body is None else 1.0 / spec.sim.control_hz
    stride = max(1, round(1.0 / (FPS * frame_dt)))
    extra = {} if trunk_body is None else {"trunk_body": trunk_body}
    mp4, png = render_rollout(model, qpos[::stride], out, fps=1.0 / (stride * frame_dt), **extra)
    typer.echo(f"wrote {mp4} and {png} ({len(qpos[::stride])} frames)")


def _balance_qpos(spec, trace: Path, episode: int) -> tuple[mujoco.MjModel, np.ndarray, int]:
    """A stored balancing test episode's states at the control rate (its `eval_trace` file)."""
    from ballbot_lab.balance.model import load_balance_model
    from ballbot_lab.balance.trace import load as load_trace

    if not trace.is_file():
        raise UserError(f"the run's test trace {trace} is missing; `ballbot-lab evaluate` writes it again")
    stored = load_trace(trace)
    qpos, length = stored.qpos, stored.length
    if episode >= len(qpos):
        raise UserError(f"--episode {episode}: the run has test episodes 0..{len(qpos) - 1}")
    bm = load_balance_model(spec.paradigm)
    return bm.model, qpos[episode, : int(length[episode]) + 1], bm.trunk_body


def _freefall_qpos(spec, episode: int) -> tuple[mujoco.MjModel, np.ndarray]:
    from ballbot_lab.jobs.freefall import initial_states
    from ballbot_lab.sim.model import load_fall_model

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
    return fm.model, np.array(frames)


def _policy_qpos(
    spec, run_dir: Path, episode: int, test_arms: str | None, free: bool
) -> tuple[mujoco.MjModel, np.ndarray]:
    from ballbot_lab.envs.fall_task import ACT_DIM, FallTask, run_episodes
    from ballbot_lab.jobs.policy import controller_for, eval_starts

    test = test_arms or spec.test_arms[0]
    if test not in spec.test_arms:
        raise UserError(f"--test-arms {test!r}: the run was tested on {', '.join(spec.test_arms)}")
    if episode >= spec.eval.episodes:
        raise UserError(f"--episode {episode}: the run has test falls 0..{spec.eval.episodes - 1}")
    task = FallTask(spec, 1, nthread=1)
    state = eval_starts(task, spec, test)[episode]
    policy = (lambda obs: np.zeros((len(obs), ACT_DIM))) if free else controller_for(spec, run_dir)(task)
    task.qpos_log = []
    run_episodes(task, [state], policy)
    first = state[0]
    steps = np.concatenate([chunk[0] for chunk in task.qpos_log], axis=0)
    return task.fm.model, np.concatenate([first[None], steps], axis=0)
