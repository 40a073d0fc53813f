"""The free-fall job: N seeded falls with the arms held in one pose and no policy.

Runs in a worker process and touches no database: it returns a `JobResult` that the coordinating
process stores. The worst episode's per-step, per-body F_z trace is written under the run directory.
"""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np

from ballbot_lab.core.results import Artifact, EpisodeRow, JobResult
from ballbot_lab.core.seeding import episode_seed
from ballbot_lab.falls.spec import FreeFallSpec
from ballbot_lab.humanoid.engine import arm_targets, free_falls, tilt_state
from ballbot_lab.humanoid.metrics import five_metrics
from ballbot_lab.humanoid.model import load_fall_model

BATCH_SIMS = 64
"""Falls stepped together; bounds the memory of the per-step traces (64 x 1000 steps x 35 bodies)."""


def initial_states(spec: FreeFallSpec, episodes: range) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(qpos, qvel, ctrl) for the given episodes of `spec`: each drawn from its own seed."""
    fm = load_fall_model(spec.physics)
    pose = arm_targets(spec.arms, spec.init)
    qpos, qvel = [], []
    for ep in episodes:
        q, v = tilt_state(fm, np.random.default_rng(episode_seed(spec.seed, ep)), spec.init)
        q[fm.arm_qpos_adr] = pose
        qpos.append(q)
        qvel.append(v)
    ctrl = np.zeros((len(episodes), fm.model.nu))
    ctrl[:, fm.arm_actuator_ids] = pose
    return np.array(qpos), np.array(qvel), ctrl


def simulate(spec: FreeFallSpec, nthread: int = 0) -> tuple[list[EpisodeRow], np.ndarray, int]:
    """Run every episode of `spec`; returns the rows, the worst episode's F_z trace and sim steps."""
    fm = load_fall_model(spec.physics)
    dt = fm.model.opt.timestep
    max_steps = spec.physics.max_steps(spec.sim)
    rows: list[EpisodeRow] = []
    worst_trace, worst_fz, steps = np.zeros((0, fm.nbody)), -np.inf, 0
    for start in range(0, spec.episodes, BATCH_SIMS):
        eps = range(start, min(spec.episodes, start + BATCH_SIMS))
        falls = free_falls(
            fm,
            *initial_states(spec, eps),
            max_steps,
            spec.ground,
            count_ball=spec.count_ball,
            nthread=nthread,
            trace_steps=max_steps,
            engine=spec.sim.engine,
        )
        steps += falls.sim_steps
        a = falls.acc
        for i, (ep, out) in enumerate(zip(eps, falls.outcomes)):
            rows.append(
                EpisodeRow(
                    episode=ep,
                    seed=episode_seed(spec.seed, ep),
                    arms=spec.arms,
                    duration=out.steps * dt,
                    on_ground=out.on_ground,
                    flagged=out.flagged,
                    flag_reason=out.flag_reason,
                    max_force_norm=float(a.max_norm[i]),
                    max_fz=float(a.max_fz[i]),
                    max_fz_body=fm.body_names[a.max_fz_body[i]],
                    max_fz_body_id=int(fm.body_ids[a.max_fz_body[i]]),
                    max_fz_time=float(a.max_fz_step[i] * dt),
                    max_joint_yank=float(a.max_sy[i]),
                    max_momentum_change=float(a.max_sm[i]),
                    ball_max_fz=float(a.body_max_fz[i, fm.ball_index]),
                    impact_time=float(a.impact_step[i] * dt) if a.impact_step[i] >= 0 else None,
                    body_max_fz={b: float(v) for b, v in zip(fm.body_names, a.body_max_fz[i])},
                )
            )
            if not out.flagged and a.max_fz[i] > worst_fz:
                worst_fz, worst_trace = a.max_fz[i], a.trace_of(i, out.steps)
    return rows, worst_trace, steps


def run_freefall(spec: FreeFallSpec, run_dir: Path, nthread: int = 0) -> JobResult:
    """The job: simulate, summarise, write the worst episode's trace."""
    fm = load_fall_model(spec.physics)
    rows, trace, steps = simulate(spec, nthread)
    run_dir.mkdir(parents=True, exist_ok=True)
    artifacts = []
    good = [r for r in rows if not r.flagged]
    if good:
        worst = max(good, key=lambda r: r.max_fz)
        path = run_dir / "worst_episode_fz.npz"
        np.savez_compressed(
            path, fz=trace, bodies=np.array(fm.body_names), dt=fm.model.opt.timestep, episode=worst.episode
        )
        data = path.read_bytes()
        artifacts.append(Artifact("worst_episode_fz", path, hashlib.sha256(data).hexdigest(), len(data)))
    return JobResult(metrics=summary_metrics(rows), episodes=rows, artifacts=artifacts, sim_steps=steps)


def summary_metrics(rows: list[EpisodeRow]) -> list[tuple[str, int, float]]:
    """The five chapter 3 metrics over a run's unflagged episodes, plus counts, as metric rows."""
    good = [r for r in rows if not r.flagged]
    metrics = [("episodes", 0, float(len(rows))), ("flagged_episodes", 0, float(len(rows) - len(good)))]
    if good:
        for key, value in five_metrics([r.max_force_norm for r in good], [r.max_fz for r in good]).items():
            metrics.append((key, 0, value))
    return metrics
