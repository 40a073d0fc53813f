"""The chapter 3 job: train a controller (PPO) on one arm configuration, then evaluate it.

Evaluation (thesis section 3.3): `eval.episodes` test falls per test configuration with the
deterministic policy, and the free fall (arms held, no policy) from the very same initial states;
the five metrics of both and the reductions P = (free - policy) / free x 100. Stored as metric rows:
`eval/<test>/<metric>`, `free/<test>/<metric>`, `reduction/<test>/<metric>`, the per-episode values
`eval/<test>/episode_max_fz` (step = episode) and their free-fall twins, and one `.npz` artifact per
test configuration with both worst episodes' per-step, per-body F_z traces (Appendix A figures).
For `diagnose`, also per episode the body and time of the peak F_z (`.../episode_max_fz_body`,
`.../episode_max_fz_time`, policy and free fall) and the policy's action saturation on the test
falls (`eval/<test>/saturation`, `eval/<test>/saturation_joint`); docs/metrics.md lists every key.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from ballbot_lab.core.arrays import host
from ballbot_lab.core.results import Artifact, JobResult, Stage, job_result
from ballbot_lab.core.seeding import episode_seed
from ballbot_lab.falls.spec import PolicySpec
from ballbot_lab.falls.task import ACT_DIM, FallTask, run_episodes, scripted_reflex
from ballbot_lab.humanoid.damage import DamageAccumulator
from ballbot_lab.humanoid.engine import free_falls
from ballbot_lab.humanoid.metrics import METRICS, five_metrics, reduction
from ballbot_lab.humanoid.model import FallModel

if TYPE_CHECKING:
    pass

Policy = Callable[[np.ndarray], np.ndarray]


@dataclasses.dataclass(frozen=True)
class Rollouts:
    """Per-episode outcomes of one controller on a batch of test falls."""

    max_force_norm: np.ndarray
    max_fz: np.ndarray
    flagged: np.ndarray
    worst_trace: np.ndarray
    max_fz_body: np.ndarray
    """MuJoCo body id of each episode's peak F_z (the body of `max_fz`)."""
    max_fz_time: np.ndarray
    """Seconds from the episode's start to its peak F_z."""
    saturated: np.ndarray | None = None
    """(episodes, 14): control steps at which each action component had |a| >= 1 before clipping;
    None for the free fall, which has no actions."""
    control_steps: np.ndarray | None = None
    """(episodes,): control steps of each episode (the policy's decisions)."""

    def saturation(self) -> tuple[float, np.ndarray]:
        """Over the unflagged episodes: the fraction of all action components with |a| >= 1 before
        clipping, and that fraction per arm joint (14, `ARM_JOINTS` order); NaN without one."""
        if self.saturated is None or self.control_steps is None:
            raise ValueError("the free fall has no actions")
        good = ~self.flagged
        steps = int(self.control_steps[good].sum())
        if steps == 0:
            return float("nan"), np.full(ACT_DIM, np.nan)
        per_joint = self.saturated[good].sum(axis=0) / steps
        return float(per_joint.mean()), per_joint


TRAIN_DIR = "train"
"""A run's training directory, under its run directory (`rl.train`'s layout; `tune` writes its
pruning rule there)."""


def run_policy(
    spec: PolicySpec, run_dir: Path, nthread: int = 0, *, train: bool = True, evaluate: bool = True
) -> JobResult:
    """Train (for `controller = "ppo"`) and evaluate; returns the rows and files to store."""
    run_dir.mkdir(parents=True, exist_ok=True)

    def training() -> Stage:
        from ballbot_lab.falls.validation import fall_validation
        from ballbot_lab.falls.vecenv import fall_env
        from ballbot_lab.rl.train import train as train_ppo
        from ballbot_lab.rl.train import training_rows

        validation = fall_validation(spec, nthread)
        return training_rows(
            train_ppo(spec, run_dir / TRAIN_DIR, nthread=nthread, env_factory=fall_env, validation=validation)
        )

    return job_result(
        training if spec.controller == "ppo" and train else None,
        (lambda: evaluate_controller(spec, run_dir, nthread=nthread)) if evaluate else None,
    )


def controller_for(spec: PolicySpec, run_dir: Path) -> Callable[[FallTask], Policy]:
    """The deterministic controller of a run, bound to a task (the reflex needs its time step)."""
    if spec.controller == "reflex":
        return lambda task: lambda obs: scripted_reflex(task, obs, spec.reflex_shoulder)
    from ballbot_lab.rl.train import load_policy

    policy = load_policy(run_dir / TRAIN_DIR, spec.eval.checkpoint)
    return lambda task: policy


def evaluate_controller(
    spec: PolicySpec, run_dir: Path, nthread: int = 0
) -> tuple[list[tuple[str, int, float]], list[Artifact]]:
    """Policy and free fall on the same seeded test falls, for every test configuration."""
    make_policy = controller_for(spec, run_dir)
    rows: list[tuple[str, int, float]] = []
    files: list[Artifact] = []
    start = time.perf_counter()
    for test in spec.test_arms:
        task = FallTask(spec, spec.eval.episodes, nthread=nthread, trace_steps=spec.sim.max_steps)
        states = eval_starts(task, spec, test)
        policy = rollout(task, states, make_policy(task))
        free = free_fall(task, states, nthread)
        for prefix, r in (("eval", policy), ("free", free)):
            good = ~r.flagged
            rows.append((f"{prefix}/{test}/episodes", 0, float(good.sum())))
            rows.append((f"{prefix}/{test}/flagged", 0, float(r.flagged.sum())))
            rows += [(f"{prefix}/{test}/episode_max_fz", i, float(v)) for i, v in enumerate(r.max_fz) if good[i]]
            rows += [
                (f"{prefix}/{test}/episode_max_force_norm", i, float(v))
                for i, v in enumerate(r.max_force_norm)
                if good[i]
            ]
            rows += [
                (f"{prefix}/{test}/episode_max_fz_body", i, float(v)) for i, v in enumerate(r.max_fz_body) if good[i]
            ]
            rows += [
                (f"{prefix}/{test}/episode_max_fz_time", i, float(v)) for i, v in enumerate(r.max_fz_time) if good[i]
            ]
        rate, per_joint = policy.saturation()
        rows.append((f"eval/{test}/saturation", 0, rate))
        rows += [(f"eval/{test}/saturation_joint", j, float(v)) for j, v in enumerate(per_joint)]
        if (~policy.flagged).any() and (~free.flagged).any():
            ours = five_metrics(policy.max_force_norm[~policy.flagged], policy.max_fz[~policy.flagged])
            base = five_metrics(free.max_force_norm[~free.flagged], free.max_fz[~free.flagged])
            for m in METRICS:
                rows += [
                    (f"eval/{test}/{m}", 0, ours[m]),
                    (f"free/{test}/{m}", 0, base[m]),
                    (f"reduction/{test}/{m}", 0, reduction(base[m], ours[m])),
                ]
        path = run_dir / f"eval_{test}.npz"
        np.savez_compressed(
            path,
            policy_fz=policy.worst_trace,
            free_fz=free.worst_trace,
            bodies=np.array(task.fm.body_names),
            dt=task.fm.model.opt.timestep,
        )
        files.append(Artifact.of(f"eval_traces/{test}", path))
    rows.append(("eval/wall_s", 0, time.perf_counter() - start))
    return rows, files


def eval_starts(task: FallTask, spec: PolicySpec, test: str) -> list[tuple[np.ndarray, np.ndarray, str]]:
    """The seeded test falls of one configuration: episode i draws from (eval.seed, i)."""
    return [
        task.draw_state(np.random.default_rng(episode_seed(spec.eval.seed, i)), test) for i in range(spec.eval.episodes)
    ]


def rollout(task: FallTask, states: list, policy: Policy) -> Rollouts:
    """Run every robot of `task` from `states` until its episode ends (no auto-reset)."""
    saturated = np.zeros((task.n, ACT_DIM), int)

    def count(ids: np.ndarray, actions: np.ndarray) -> None:
        # NaN compares False: counted as not saturated (the task turns it into 0)
        saturated[ids] += np.abs(np.asarray(actions, float)) >= 1.0

    flagged = run_episodes(task, states, policy, on_actions=count)
    steps, control_steps = (host(a).copy() for a in (task.sim_steps, task.control_steps))
    return _rollouts(task.fm, task.acc.on_host(), flagged, steps, saturated, control_steps)


def free_fall(task: FallTask, states: list, nthread: int = 0) -> Rollouts:
    """The free fall from `states` (arms held in their initial pose): `sim.engine.free_falls`, the
    function behind the free-fall job, on the task's physics and engine."""
    fm = task.fm
    qpos = np.array([q for q, _, _ in states])
    qvel = np.array([v for _, v, _ in states])
    ctrl = np.zeros((len(states), fm.model.nu))
    ctrl[:, fm.arm_actuator_ids] = qpos[:, fm.arm_qpos_adr]
    falls = free_falls(
        fm,
        qpos,
        qvel,
        ctrl,
        task.max_steps,
        task.spec.ground,
        count_ball=task.spec.count_ball,
        nthread=nthread,
        trace_steps=task.max_steps,
        engine=task.spec.sim.engine,
    )
    flagged = np.array([o.flagged for o in falls.outcomes], bool)
    steps = np.array([o.steps for o in falls.outcomes])
    return _rollouts(fm, falls.acc, flagged, steps)


def _rollouts(
    fm: FallModel,
    acc: DamageAccumulator,
    flagged: np.ndarray,
    steps: np.ndarray,
    saturated: np.ndarray | None = None,
    control_steps: np.ndarray | None = None,
) -> Rollouts:
    """The outcomes of a batch of falls from their damage statistics: per fall its maxima, the body
    and time of its peak F_z, and the force trace of the worst unflagged fall (`steps`: physics
    steps each fall ran)."""
    good = np.flatnonzero(~flagged)
    worst = good[np.argmax(acc.max_fz[good])] if len(good) else 0
    return Rollouts(
        acc.max_norm.copy(),
        acc.max_fz.copy(),
        flagged,
        acc.trace_of(worst, int(steps[worst])),
        fm.body_ids[acc.max_fz_body].copy(),
        acc.max_fz_step * fm.model.opt.timestep,
        saturated,
        control_steps,
    )
