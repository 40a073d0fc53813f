"""Batched free falls on a `Simulator` (`engines/`): C MuJoCo's `mujoco.batch` or MuJoCo Warp.

The engine advances the active simulations in chunks with `Simulator.rollout`, which records the
damage sensors after every simulator step (in native code, or on the device); `fold_chunk` then
folds each chunk into the episode statistics (`damage.DamageAccumulator`), one implementation in the
array API: numpy for the free falls here, and the training task's own namespace (torch on the warp
engine's device, `falls/task.py`). Python runs once per chunk, not once per step.
"""

from __future__ import annotations

import math
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import mujoco
import numpy as np

from ballbot_lab.core.arrays import cummax, device_of, host, namespace
from ballbot_lab.engines import make_simulator
from ballbot_lab.engines.base import RECORD
from ballbot_lab.humanoid import constants as C
from ballbot_lab.humanoid.damage import DamageAccumulator
from ballbot_lab.humanoid.model import FallModel
from ballbot_lab.humanoid.spec import FallInit, GroundRule

__all__ = ["RECORD", "FallEngine", "fold_chunk", "free_falls", "tilt_state", "arm_targets"]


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
    base_quat = qpos[a + 3 : a + 7].copy()
    base_mat = np.zeros(9)
    mujoco.mju_quat2Mat(base_mat, base_quat)
    centre = qpos[a : a + 3] + base_mat.reshape(3, 3) @ fm.ball_offset
    rot_flat = np.zeros(9)
    mujoco.mju_quat2Mat(rot_flat, quat)
    rot = rot_flat.reshape(3, 3)
    new_quat = np.zeros(4)
    mujoco.mju_mulQuat(new_quat, quat, base_quat)
    qpos[a : a + 3] = centre + rot @ (qpos[a : a + 3] - centre)
    qpos[a + 3 : a + 7] = new_quat
    omega_world = rate * axis
    d = fm.root_dof_adr
    qvel[d : d + 3] = np.cross(omega_world, qpos[a : a + 3] - centre)
    # a free joint's angular velocity is expressed in the body frame
    new_mat = np.zeros(9)
    mujoco.mju_quat2Mat(new_mat, new_quat)
    qvel[d + 3 : d + 6] = new_mat.reshape(3, 3).T @ omega_world
    return qpos, qvel


class FallEngine:
    """`nsim` robots on one `Simulator` of `engine`; reset them to initial states, then `run` until
    each lies down."""

    def __init__(
        self,
        fm: FallModel,
        nsim: int,
        nthread: int = 0,
        chunk_steps: int = 25,
        count_ball: bool = False,
        trace_steps: int | None = None,
        engine: str = "mujoco",
    ):
        self.fm, self.nsim, self.chunk_steps = fm, nsim, chunk_steps
        self.sim = make_simulator(fm.model, nsim, engine, nthread=nthread)
        mask = np.ones(fm.nbody, bool)
        mask[fm.ball_index] = count_ball
        self.acc = DamageAccumulator(nsim, mask, fm.body_mass, fm.model.opt.timestep, trace_steps)
        self.steps_run = 0
        self._record_sizes = {"sensordata": fm.model.nsensordata, "actuator_force": fm.model.nu}
        self._out: dict[tuple[int, int, int], dict[str, np.ndarray]] = {}

    def _buffers(self, slot: int, n: int, k: int) -> dict[str, np.ndarray]:
        """Record arrays reused across chunks, two slots (one being filled, one being read): fresh
        multi-megabyte arrays every call would cost page faults inside the native loop."""
        key = (slot, n, k)
        if key not in self._out:
            self._out = {kk: v for kk, v in self._out.items() if kk[0] != slot}
            self._out[key] = {name: np.empty((n, k, size)) for name, size in self._record_sizes.items()}
        return self._out[key]

    def reset(self, qpos: np.ndarray, qvel: np.ndarray, ctrl: np.ndarray) -> None:
        """Start every simulation from the given (nsim, ...) states and arm targets."""
        sim, ids = self.sim, np.arange(self.nsim)
        sim.reset(ids)
        # before forward(): a state MuJoCo rejects warns (and is auto-reset) already there
        self._warnings0 = sim.warnings(ids).copy()
        sim.set("qpos", ids, qpos)
        sim.set("qvel", ids, qvel)
        sim.set("ctrl", ids, ctrl)
        sim.forward(ids)
        self.acc.reset(ids)

    def run(self, max_steps: int, ground: GroundRule) -> list[EpisodeOutcome]:
        """Step all simulations until each lies on the ground, is flagged, or reaches `max_steps`.

        Pipelined: while numpy folds chunk i into the statistics, MuJoCo's threads already step
        chunk i+1 of every simulation that was active when chunk i was recorded. A simulation that
        ended in chunk i is thus stepped one chunk too far; those records are dropped unread. The
        statistics are the same as without the overlap, which only hides numpy's serial time.
        """
        n = self.nsim
        st = _RunState(n, max(1, round(ground.settle_s / self.fm.model.opt.timestep)))
        warnings_before = self._warnings0
        launched = np.zeros(n, int)
        with ThreadPoolExecutor(max_workers=1, thread_name_prefix="engine") as pool:
            pending: tuple | None = self._launch(pool, np.arange(n), launched, max_steps, slot=0)
            while pending is not None:
                future, ids, k, slot = pending
                rec = future.result()
                deltas = self.sim.warnings(ids) - warnings_before[ids]
                warned = (deltas > 0).any(axis=1)
                nxt = ids[st.active[ids] & (launched[ids] < max_steps)]
                pending = self._launch(pool, nxt, launched, max_steps, 1 - slot) if len(nxt) else None
                keep = st.active[ids]
                if keep.all():
                    self._fold(st, ids, rec, k, ground, max_steps, warned, deltas)
                elif keep.any():
                    self._fold(
                        st,
                        ids[keep],
                        {f: a[keep] for f, a in rec.items()},
                        k,
                        ground,
                        max_steps,
                        warned[keep],
                        deltas[keep],
                    )
        return [
            EpisodeOutcome(int(st.step[i]), bool(st.on_ground[i]), st.reasons[i] is not None, st.reasons[i])
            for i in range(n)
        ]

    def _launch(
        self, pool: ThreadPoolExecutor, ids: np.ndarray, launched: np.ndarray, max_steps: int, slot: int
    ) -> tuple:
        k = int(min(self.chunk_steps, max_steps - launched[ids].max()))
        launched[ids] += k
        future = pool.submit(self._rollout, k, ids, slot)
        return future, ids, k, slot

    def _rollout(self, k: int, ids: np.ndarray, slot: int) -> dict[str, np.ndarray]:
        """One chunk's records on the host: free falls fold in numpy on either engine (the warp
        engine's device arrays are copied once per chunk; only the training task folds on the device)."""
        rec = self.sim.rollout(k, ids, record=RECORD, out=self._buffers(slot, len(ids), k))
        return {f: host(a) for f, a in rec.items()}

    def _fold(
        self,
        st: _RunState,
        ids: np.ndarray,
        rec: dict[str, np.ndarray],
        k: int,
        ground: GroundRule,
        max_steps: int,
        warned: np.ndarray,
        warning_delta: np.ndarray,
    ) -> None:
        """One chunk of the still-running simulations `ids` into the episode statistics."""
        self.steps_run += k * len(ids)
        chunk = fold_chunk(self.fm, self.acc, ids, st.step[ids], rec, st.settled, st.settle_needed, ground, max_steps)
        st.on_ground[ids[chunk.landed]] = True
        st.step[ids] += chunk.valid.sum(axis=1)
        broken = warned | ~chunk.finite
        for i in np.flatnonzero(broken):
            st.reasons[ids[i]] = _flag_reason(warning_delta[i], bool(chunk.finite[i]))
        stopped = chunk.landed | broken | (st.step[ids] >= max_steps)
        st.active[ids[stopped]] = False


@dataclass(frozen=True)
class Chunk:
    """What `fold_chunk` found in K recorded steps of n simulations."""

    valid: np.ndarray
    """(n, K): the records that belong to the episode: finite, inside `max_steps`, and not after the
    step on which the robot came to lie on the ground."""
    landed: np.ndarray
    """(n,): the robot came to lie on the ground in this chunk."""
    finite: np.ndarray
    """(n,): every record of the chunk is finite."""
    sums: dict[str, np.ndarray]
    """Per-step S_c, S_y, S_m, each (n, K) (`DamageAccumulator.update`)."""


def fold_chunk(
    fm: FallModel,
    acc: DamageAccumulator,
    ids: np.ndarray,
    step0: np.ndarray,
    rec: dict[str, np.ndarray],
    settled: np.ndarray,
    settle_needed: int,
    ground: GroundRule,
    max_steps: int,
) -> Chunk:
    """The one damage accounting of a fall, for the free-fall engine and the policy task alike.

    `rec` holds K recorded steps ("sensordata", "actuator_force") of the simulations `ids`, whose
    episodes are at physics step `step0`; `settled` (per simulation, updated in place) carries the
    length of the current run of 'lying still' steps across chunks. Damage is counted up to and
    including the step on which the ground rule is met, never after it.
    """
    xp = acc.xp
    n, k = len(ids), rec["sensordata"].shape[1]
    sens = rec["sensordata"]
    # the sensor reports minus the floor's force on the body (DamageAccumulator flips F_z)
    force = sens[:, :, fm.force_slice].reshape(n, k, fm.nbody, 3)
    sensed_acc = sens[:, :, fm.acc_slice].reshape(n, k, fm.nbody, 3)  # views: no copy
    trunk_z = sens[:, :, fm.trunk_pos_slice.start + 2]
    trunk_v = sens[:, :, fm.trunk_vel_slice]
    joint_force = rec["actuator_force"][:, :, fm.arm_actuator_ids]

    cols = xp.arange(k, device=acc.device)[None, :]
    in_time = step0[:, None] + cols < max_steps
    speed2 = xp.sum(trunk_v * trunk_v, axis=2)
    still = (trunk_z < ground.trunk_height_m) & (speed2 < ground.max_speed_mps**2)
    run = run_length(still, settled[ids])
    settled[ids] = run[:, -1]
    # the ground rule as if every record were finite; the accumulator's pass then drops each step from
    # the first non-finite one on, which leaves exactly the steps of the rule on the finite prefix:
    # a landing before that step stands, one at or after it never happened
    reached = (run >= settle_needed) & in_time
    lands = xp.any(reached, axis=1)
    valid = in_time & (~lands[:, None] | (cols <= xp.argmax(xp.astype(reached, xp.int8), axis=1)[:, None]))
    sums = acc.update(ids, step0, force, joint_force, sensed_acc, valid, gravity=fm.gravity, records=sens)
    valid, finite = sums.pop("valid"), sums.pop("finite")
    landed = xp.any(reached & valid, axis=1)
    return Chunk(valid, landed, xp.all(finite, axis=1), sums)


@dataclass(frozen=True)
class FreeFalls:
    """A batch of free falls: per-episode outcomes and the statistics `DamageAccumulator` kept."""

    outcomes: list[EpisodeOutcome]
    acc: DamageAccumulator
    sim_steps: int


def free_falls(
    fm: FallModel,
    qpos: np.ndarray,
    qvel: np.ndarray,
    ctrl: np.ndarray,
    max_steps: int,
    ground: GroundRule,
    *,
    count_ball: bool = False,
    nthread: int = 0,
    trace_steps: int | None = None,
    engine: str = "mujoco",
) -> FreeFalls:
    """The free fall: the robots start from (qpos, qvel), the arm servos hold `ctrl`, no policy.

    The one function behind the free-fall job, the free fall every policy is compared with, the
    chapter 4 pose dataset and the calibration, so that they cannot disagree.
    """
    falls = FallEngine(fm, len(qpos), nthread=nthread, count_ball=count_ball, trace_steps=trace_steps, engine=engine)
    falls.reset(qpos, qvel, ctrl)
    outcomes = falls.run(max_steps, ground)
    return FreeFalls(outcomes, falls.acc, falls.steps_run)


class _RunState:
    """Per-simulation bookkeeping of one `FallEngine.run`."""

    def __init__(self, n: int, settle_needed: int):
        self.settle_needed = settle_needed
        self.step = np.zeros(n, int)
        self.settled = np.zeros(n, int)
        self.active = np.ones(n, bool)
        self.on_ground = np.zeros(n, bool)
        self.reasons: list[str | None] = [None] * n


def run_length(flags: np.ndarray, carry: np.ndarray) -> np.ndarray:
    """Per row, the length of the run of True ending at each column; `carry` continues a run
    from the previous chunk. (n, K) bool, (n,) int -> (n, K) int."""
    xp = namespace(flags)
    k = flags.shape[1]
    cols = xp.arange(k, device=device_of(flags))[None, :]
    last_false = cummax(xp.where(flags, -1, cols), axis=1)
    return xp.where(flags, cols - last_false + xp.where(last_false < 0, carry[:, None], 0), 0)


def _flag_reason(warning_delta: np.ndarray, finite: bool) -> str:
    parts = [] if finite else ["non-finite values in the simulation"]
    for w in np.flatnonzero(warning_delta):
        parts.append(f"MuJoCo warning {mujoco.mjtWarning(int(w)).name} x{int(warning_delta[w])}")
    return "; ".join(parts)


def arm_targets(pose: str, init: FallInit | None = None) -> np.ndarray:
    """The 14 arm joint angles of a named pose; a bent arm takes the shoulder and elbow angles of
    `init` (`FallInit.bent_shoulder_deg`, `bent_elbow_deg`), else the model's default bent pose."""
    angles = np.array(C.ARM_POSES[pose], dtype=float)
    if init is not None:
        for side in _BENT_SIDES[pose]:
            angles[C.ARM_JOINTS.index(f"{side}_shoulder_sagittal")] = math.radians(init.bent_shoulder_deg)
            angles[C.ARM_JOINTS.index(f"{side}_elbow")] = math.radians(init.bent_elbow_deg)
    return angles


_BENT_SIDES = {"along": (), "left_bent": ("left",), "right_bent": ("right",), "both_bent": C.ARM_SIDES}
