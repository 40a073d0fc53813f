"""Batched free falls on `mujoco.batch.Batch`: many robots stepped on MuJoCo's native thread pool.

The engine advances the active simulations in chunks with `Batch.rollout`, which records the damage
sensors after every simulator step in native code; numpy then folds each chunk into the episode
statistics (`damage.DamageAccumulator`). Python runs once per chunk, not once per step.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import mujoco
import numpy as np
from mujoco import batch as mjbatch

from ballbot_lab.sim import constants as C
from ballbot_lab.sim.damage import DamageAccumulator
from ballbot_lab.sim.model import FallModel
from ballbot_lab.spec import FallInit, GroundRule

RECORD = ("sensordata", "actuator_force")


@dataclass(frozen=True)
class EpisodeOutcome:
    """What one fall ended as: how long it lasted, why it stopped, whether it is to be trusted."""

    steps: int
    on_ground: bool
    flagged: bool
    flag_reason: str | None


def tilt_state(fm: FallModel, rng: np.random.Generator, init: FallInit) -> tuple[np.ndarray, np.ndarray]:
    """(qpos, qvel) of a robot tilted about its ball centre, as drawn from `init`.

    The whole robot rotates rigidly about the ball centre, so the ball stays on the floor; the tilt
    rate is an angular velocity about the same horizontal axis.
    """
    m = fm.model
    tilt = math.radians(rng.uniform(init.tilt_min_deg, init.tilt_max_deg))
    heading = math.radians(rng.uniform(init.heading_min_deg, init.heading_max_deg))
    rate = math.radians(rng.uniform(0.0, init.tilt_rate_max_dps))
    axis = np.array([-math.sin(heading), math.cos(heading), 0.0])
    quat = np.zeros(4)
    mujoco.mju_axisAngle2Quat(quat, axis, tilt)
    qpos, qvel = m.qpos0.copy(), np.zeros(m.nv)
    a = fm.root_qpos_adr
    base_quat = qpos[a + 3:a + 7].copy()
    base_mat = np.zeros(9)
    mujoco.mju_quat2Mat(base_mat, base_quat)
    centre = qpos[a:a + 3] + base_mat.reshape(3, 3) @ fm.ball_offset
    rot = np.zeros(9)
    mujoco.mju_quat2Mat(rot, quat)
    rot = rot.reshape(3, 3)
    new_quat = np.zeros(4)
    mujoco.mju_mulQuat(new_quat, quat, base_quat)
    qpos[a:a + 3] = centre + rot @ (qpos[a:a + 3] - centre)
    qpos[a + 3:a + 7] = new_quat
    omega_world = rate * axis
    d = fm.root_dof_adr
    qvel[d:d + 3] = np.cross(omega_world, qpos[a:a + 3] - centre)
    # a free joint's angular velocity is expressed in the body frame
    new_mat = np.zeros(9)
    mujoco.mju_quat2Mat(new_mat, new_quat)
    qvel[d + 3:d + 6] = new_mat.reshape(3, 3).T @ omega_world
    return qpos, qvel


class FallEngine:
    """`nsim` robots on one `Batch`; reset them to initial states, then `run` until each lies down."""

    def __init__(self, fm: FallModel, nsim: int, nthread: int = 0, chunk_steps: int = 25,
                 count_ball: bool = False, trace_steps: int | None = None):
        self.fm, self.nsim, self.chunk_steps = fm, nsim, chunk_steps
        self.batch = mjbatch.Batch(fm.model, nsim, nthread=nthread)
        mask = np.ones(fm.nbody, bool)
        mask[fm.ball_index] = count_ball
        self.acc = DamageAccumulator(nsim, mask, fm.model.opt.timestep, trace_steps)
        self.steps_run = 0

    def reset(self, qpos: np.ndarray, qvel: np.ndarray, ctrl: np.ndarray) -> None:
        """Start every simulation from the given (nsim, ...) states and arm targets."""
        b = self.batch
        b.reset()
        b.bind("qpos")[:] = qpos
        b.bind("qvel")[:] = qvel
        b.bind("ctrl")[:] = ctrl
        b.forward()
        self.acc.reset(np.arange(self.nsim))

    def run(self, max_steps: int, ground: GroundRule) -> list[EpisodeOutcome]:
        """Step all simulations until each lies on the ground, is flagged, or reaches `max_steps`."""
        fm, b, n = self.fm, self.batch, self.nsim
        dt = fm.model.opt.timestep
        settle_needed = max(1, round(ground.settle_s / dt))
        step = np.zeros(n, int)
        settled = np.zeros(n, int)
        active = np.ones(n, bool)
        on_ground = np.zeros(n, bool)
        reasons: list[str | None] = [None] * n
        warnings_before = b.warning[:, :, 1].copy()
        mass = fm.body_mass[None, None, :, None]
        gravity = fm.gravity
        trunk = fm.trunk_index
        while active.any():
            ids = np.flatnonzero(active)
            k = int(min(self.chunk_steps, max_steps - step[ids].max()))
            rec = b.rollout(k, record=RECORD, ids=ids)
            self.steps_run += k * len(ids)
            sens = rec["sensordata"]
            force = -sens[:, :, fm.force_slice].reshape(len(ids), k, fm.nbody, 3)
            acc = sens[:, :, fm.acc_slice].reshape(len(ids), k, fm.nbody, 3) + gravity
            vel = sens[:, :, fm.vel_slice].reshape(len(ids), k, fm.nbody, 3)
            trunk_z = sens[:, :, fm.pos_slice][..., 2]
            joint_force = rec["actuator_force"][:, :, fm.arm_actuator_ids]

            finite = np.isfinite(sens).all(axis=2) & np.isfinite(joint_force).all(axis=2)
            valid = np.cumprod(finite, axis=1).astype(bool)
            speed = np.sqrt((vel**2).sum(axis=3)).max(axis=2)
            still = (trunk_z < ground.trunk_height_m) & (speed < ground.max_speed_mps)
            end_at = np.full(len(ids), k)
            for j in range(k):
                settled[ids] = np.where(still[:, j], settled[ids] + 1, 0)
                done_now = (settled[ids] >= settle_needed) & (end_at == k) & valid[:, j]
                end_at[done_now] = j + 1
                on_ground[ids[done_now]] = True
            valid &= np.arange(k)[None, :] < end_at[:, None]
            self.acc.update(ids, step[ids], force, joint_force, mass * acc, valid)

            step[ids] += valid.sum(axis=1)
            warned = (b.warning[ids, :, 1] > warnings_before[ids]).any(axis=1)
            for i in np.flatnonzero(warned | ~finite.all(axis=1)):
                sim = ids[i]
                reasons[sim] = _flag_reason(b.warning[sim, :, 1] - warnings_before[sim], finite[i].all())
            stopped = on_ground[ids] | warned | ~finite.all(axis=1) | (step[ids] >= max_steps)
            active[ids[stopped]] = False
        return [EpisodeOutcome(int(step[i]), bool(on_ground[i]), reasons[i] is not None, reasons[i])
                for i in range(n)]


def _flag_reason(warning_delta: np.ndarray, finite: bool) -> str:
    parts = [] if finite else ["non-finite values in the simulation"]
    for w in np.flatnonzero(warning_delta):
        parts.append(f"MuJoCo warning {mujoco.mjtWarning(int(w)).name} x{int(warning_delta[w])}")
    return "; ".join(parts)


def arm_targets(pose: str) -> np.ndarray:
    """The 14 arm joint angles of a named pose."""
    return np.array(C.ARM_POSES[pose], dtype=float)
