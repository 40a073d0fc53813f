"""The chapter 3 fall task on a `Simulator` (`engines/`, `sim.engine`): N robots, arms under velocity
control, damage rewards.

Physics accessors (contact forces, accelerations, the ground rule) come from `humanoid/`; this module
holds the task logic: observations, actions, rewards, terminations and resets. Both the rsl-rl
`VecEnv` (`falls/vecenv.py`) and the gymnasium env (`falls/gym_env.py`) are thin layers over it.

Observation (52): 14 arm joint positions, 14 arm joint velocities, trunk orientation (base
quaternion, w x y z), trunk linear velocity (world), trunk angular velocity (base frame), the
previous action (14).
Action (14): joint velocities in units of `action.max_joint_velocity`, clipped to [-1, 1], integrated
into position targets over one control step and applied in equal increments at each nominal
simulator step (`sim.sim_hz`, thesis Fig. 3.2), each increment held for the physics steps
(`physics.hz`) it spans; the targets kept within the joint limits. At 50/50 Hz the target thus
moves once per control step, at 12.5/200 Hz in 16 increments.
An episode ends when the robot lies on the ground (`GroundRule`), at `sim.episode_s` (a time-out),
or when MuJoCo warns or the state turns non-finite (flagged; its rewards are zero).

Arrays: the task's state, its observations, rewards and damage statistics live in the simulator's
namespace (`Simulator.xp`): numpy float64 on the C MuJoCo engine, torch float32 tensors on the warp
engine's device, where they stay (one implementation, `core/arrays.py`). A reset draws its falls on
the host from the task's seeded numpy generator (the same falls on either engine) and writes only
the new states to the device. `run_episodes` hands the policy numpy observations.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol

import mujoco
import numpy as np

from ballbot_lab.core.arrays import device_of, host, namespace, nan_to_num
from ballbot_lab.core.spec import SimSpec
from ballbot_lab.engines import make_simulator
from ballbot_lab.falls.rewards import reward_terms, total
from ballbot_lab.falls.spec import ActionSpec, ObservationSpec, RewardSpec
from ballbot_lab.humanoid import constants as C
from ballbot_lab.humanoid.damage import DamageAccumulator
from ballbot_lab.humanoid.engine import RECORD, arm_targets, fold_chunk, tilt_state
from ballbot_lab.humanoid.model import FallModel, load_fall_model
from ballbot_lab.humanoid.spec import ARM_CONFIGURATIONS, FallInit, GroundRule, PhysicsSpec

OBS_DIM = 52
ACT_DIM = 14


@dataclass(frozen=True)
class StepResult:
    """One control step of the robots `ids` (arrays of the task's namespace, `FallTask.xp`)."""

    ids: Any
    obs: Any
    reward: Any
    terms: dict[str, Any]
    done: Any
    time_out: Any
    flagged: Any


class FallTaskSpec(Protocol):
    """What a fall task reads of its spec: chapter 3's `PolicySpec` and chapter 4's `Ch4PolicySpec`
    both have it."""

    @property
    def seed(self) -> int: ...
    @property
    def arms(self) -> str: ...
    @property
    def count_ball(self) -> bool: ...
    @property
    def sim(self) -> SimSpec: ...
    @property
    def physics(self) -> PhysicsSpec: ...
    @property
    def init(self) -> FallInit: ...
    @property
    def ground(self) -> GroundRule: ...
    @property
    def reward(self) -> RewardSpec: ...
    @property
    def action(self) -> ActionSpec: ...
    @property
    def observation(self) -> ObservationSpec: ...


class FallTask:
    """`num_envs` falling robots whose arms a controller moves."""

    def __init__(
        self,
        spec: FallTaskSpec,
        num_envs: int,
        *,
        nthread: int = 0,
        seed: int | None = None,
        trace_steps: int | None = None,
    ):
        self.spec, self.n = spec, num_envs
        self.fm: FallModel = load_fall_model(spec.physics)
        fm = self.fm
        self.sim = make_simulator(fm.model, num_envs, spec.sim.engine, nthread=nthread)
        self.xp, self.device = xp, dev = self.sim.xp, self.sim.device
        mask = np.ones(fm.nbody, bool)
        mask[fm.ball_index] = spec.count_ball
        self.acc = DamageAccumulator(
            num_envs,
            mask,
            fm.body_mass,
            fm.model.opt.timestep,
            trace_steps,
            xp=xp,
            device=dev,
            dtype=self.sim.dtype,
            threads=nthread or os.cpu_count() or 1,  # the simulator's threads wait while a step folds
        )
        ranges = np.array([fm.model.joint(int(j)).range for j in fm.model.actuator_trnid[fm.arm_actuator_ids, 0]])
        self.lo, self.hi = (self._array(ranges[:, i]) for i in (0, 1))
        self._index = {
            name: xp.asarray(getattr(fm, name), device=dev)
            for name in ("arm_qpos_adr", "arm_dof_adr", "arm_actuator_ids")
        }
        """The model's index arrays, on the task's device."""
        self.decimation = spec.physics.steps_per_control(spec.sim)
        """Physics steps per control step."""
        self.hold = spec.physics.hold(spec.sim)
        """Physics steps per move of the target."""
        self.control_dt = 1.0 / spec.sim.control_hz
        self.max_steps = spec.physics.max_steps(spec.sim)
        self.max_control_steps = -(-self.max_steps // self.decimation)
        self.settle_needed = max(1, round(spec.ground.settle_s / fm.model.opt.timestep))
        self.rng = np.random.default_rng(spec.seed if seed is None else seed)
        zeros = lambda *shape, dtype=None: xp.zeros(shape, dtype=dtype, device=dev)  # noqa: E731
        self.target = zeros(num_envs, ACT_DIM, dtype=self.sim.dtype)
        self.prev_action = zeros(num_envs, ACT_DIM, dtype=self.sim.dtype)
        self.sim_steps = zeros(num_envs, dtype=xp.int64)
        self.control_steps = zeros(num_envs, dtype=xp.int64)
        self.settled = zeros(num_envs, dtype=xp.int64)
        self.on_ground = zeros(num_envs, dtype=xp.bool)
        self.episode_arms = ["along"] * num_envs
        self.flag_reason: list[str | None] = [None] * num_envs
        self._warnings0 = np.zeros((num_envs, mujoco.mjtWarning.mjNWARNING.value))
        self._buffers: dict[str, Any] = {}
        """The control schedule and the records of a step of all robots, reused (25 MB a step at 512
        robots and 12.5 Hz, not allocated again); a step's records are read before the next step
        overwrites them."""
        self.qpos_log: list[np.ndarray] | None = None
        """Set to a list to collect (len(ids), decimation, nq) joint positions of every step (rendering)."""

    def _array(self, values: Any) -> Any:
        """`values` (numpy or the task's namespace) as an array of the task's namespace and device,
        floating values in the simulator's precision (`Simulator.dtype`)."""
        xp = self.xp
        values = xp.asarray(values, device=self.device)
        return xp.astype(values, self.sim.dtype) if xp.isdtype(values.dtype, "real floating") else values

    def _ids(self, ids: Any) -> Any:
        return self.xp.arange(self.n, device=self.device) if ids is None else self._array(ids)

    # ------------------------------------------------------------------ resets
    def draw_state(self, rng: np.random.Generator, arms: str) -> tuple[np.ndarray, np.ndarray, str]:
        """(qpos, qvel, configuration) of a new fall; `mixed` draws one of the four configurations."""
        if arms == "mixed":
            arms = ARM_CONFIGURATIONS[int(rng.integers(len(ARM_CONFIGURATIONS)))]
        qpos, qvel = tilt_state(self.fm, rng, self.spec.init)
        qpos[self.fm.arm_qpos_adr] = arm_targets(arms, self.spec.init)
        return qpos, qvel, arms

    def reset(self, ids: Any = None, states: list[tuple[np.ndarray, np.ndarray, str]] | None = None) -> None:
        """Start new episodes in `ids` (all by default): from `states`, else drawn from the task's rng."""
        on_host = np.arange(self.n) if ids is None else host(ids)
        ids = self._array(on_host)
        if states is None:
            states = [self.draw_state(self.rng, self.spec.arms) for _ in on_host]
        fm, sim = self.fm, self.sim
        sim.reset(ids)
        self._warnings0[on_host] = sim.warnings(ids)
        for i, (_, _, arms) in zip(on_host, states):
            self.episode_arms[i] = arms
            self.flag_reason[i] = None
        qpos = np.array([state[0] for state in states], float).reshape(len(on_host), fm.model.nq)
        sim.set("qpos", ids, qpos)
        sim.set("qvel", ids, np.array([state[1] for state in states], float).reshape(len(on_host), fm.model.nv))
        pose = qpos[:, fm.arm_qpos_adr]
        ctrl = np.zeros((len(on_host), fm.model.nu))
        ctrl[:, fm.arm_actuator_ids] = pose
        sim.set("ctrl", ids, ctrl)
        sim.forward(ids)
        self.target[ids] = self._array(pose)
        self.prev_action[ids] = 0.0
        self.sim_steps[ids] = 0
        self.control_steps[ids] = 0
        self.settled[ids] = 0
        self.on_ground[ids] = False
        self.acc.reset(ids)

    # ------------------------------------------------------------------ observation
    def observe(self, ids: Any = None) -> Any:
        fm, index = self.fm, self._index
        ids = self._ids(ids)
        qpos, qvel = self.sim.get("qpos", ids), self.sim.get("qvel", ids)
        a, d = fm.root_qpos_adr, fm.root_dof_adr
        quat, linear = qpos[:, a + 3 : a + 7], qvel[:, d : d + 3]
        if self.spec.observation.frame == "base":
            linear = into_frame(quat, linear)
        return self.xp.concat(
            [
                qpos[:, index["arm_qpos_adr"]],
                qvel[:, index["arm_dof_adr"]],
                quat,
                linear,
                qvel[:, d + 3 : d + 6],  # MuJoCo's free joint: the angular velocity in the trunk's frame
                self.prev_action[ids],
            ],
            axis=1,
        )

    # ------------------------------------------------------------------ step
    def step(self, actions: Any, ids: Any = None) -> StepResult:
        """Apply one control step of `actions` (len(ids), 14) to the robots `ids` (all by default)."""
        fm, sim, k, xp, index = self.fm, self.sim, self.decimation, self.xp, self._index
        ids = self._ids(ids)
        action = xp.clip(nan_to_num(self._array(actions)), -1.0, 1.0)
        start = self.target[ids]
        goal = xp.clip(start + action * self.spec.action.max_joint_velocity * self.control_dt, self.lo, self.hi)
        full = len(ids) == self.n
        ctrl = self._buffers.get("ctrl") if full else None
        if ctrl is None:
            ctrl = xp.empty((len(ids), k, fm.model.nu), dtype=sim.dtype, device=self.device)
        ctrl[...] = sim.get("ctrl", ids)[:, None, :]
        ctrl[:, :, index["arm_actuator_ids"]] = target_schedule(start, goal, k, self.hold)
        record = RECORD if self.qpos_log is None else RECORD + ("qpos",)
        out = {f: self._buffers[f] for f in RECORD if f in self._buffers} if full else None
        rec = sim.rollout(k, ids, control=ctrl, record=record, out=out)
        if full and not out:  # the whole batch steps every control step: record into the same arrays
            self._buffers.update({f: rec[f] for f in RECORD}, ctrl=ctrl)
        if self.qpos_log is not None:
            self.qpos_log.append(host(rec["qpos"]).copy())
        self.target[ids] = goal
        self.prev_action[ids] = action

        chunk = fold_chunk(
            fm,
            self.acc,
            ids,
            self.sim_steps[ids],
            rec,
            self.settled,
            self.settle_needed,
            self.spec.ground,
            self.max_steps,
        )
        landed, finite = chunk.landed, chunk.finite
        self.sim_steps[ids] += xp.sum(xp.astype(chunk.valid, xp.int64), axis=1)
        self.control_steps[ids] += 1
        self.on_ground[ids] = self.on_ground[ids] | landed

        deltas = sim.warnings(ids) - (self._warnings0 if full else self._warnings0[host(ids)])
        flagged = self._array(np.any(deltas > 0, axis=1)) | ~finite
        if bool(xp.any(flagged)):
            self._note_flags(host(ids), host(flagged), host(finite), deltas)
        time_out = (self.sim_steps[ids] >= self.max_steps) & ~landed & ~flagged
        done = landed | flagged | time_out

        joint_speed = xp.linalg.vector_norm(nan_to_num(sim.get("qvel", ids)[:, index["arm_dof_adr"]]), axis=1)
        a = self.acc
        terms = reward_terms(
            self.spec.reward,
            joint_speed=joint_speed,
            done=done,
            max_sc=a.max_sc[ids],
            max_sy=a.max_sy[ids],
            max_sm=a.max_sm[ids],
            top_sc=a.top_sc[ids],
            top_sy=a.top_sy[ids],
        )
        for name in terms:
            terms[name] = xp.where(flagged, 0.0, terms[name])
        obs = nan_to_num(self.observe(ids))
        return StepResult(ids, obs, total(terms), terms, done, time_out, flagged)

    def _note_flags(self, ids: np.ndarray, flagged: np.ndarray, finite: np.ndarray, deltas: np.ndarray) -> None:
        """Why the flagged robots' episodes cannot be trusted (host arrays of one step)."""
        for i in np.flatnonzero(flagged):
            self.flag_reason[ids[i]] = "; ".join(
                (["non-finite values in the simulation"] if not finite[i] else [])
                + [f"MuJoCo warning {mujoco.mjtWarning(int(w)).name}" for w in np.flatnonzero(deltas[i])]
            )


def into_frame(quat: Any, vectors: Any) -> Any:
    """World-frame `vectors` (n, 3) in the frames of the unit quaternions `quat` (n, 4, w x y z):
    R(q)^T v = v - 2 w (u x v) + 2 u x (u x v), u the quaternion's vector part."""
    xp = namespace(quat, vectors)
    w, u = quat[:, :1], quat[:, 1:]
    uv = xp.linalg.cross(u, vectors)
    return vectors - 2.0 * w * uv + 2.0 * xp.linalg.cross(u, uv)


def target_schedule(start: Any, goal: Any, steps: int, hold: int) -> Any:
    """The position targets of one control step at every physics step, (n, steps, 14): the way from
    `start` to `goal` in steps // hold equal increments, each held for `hold` physics steps (thesis
    Fig. 3.2; at 50/50 Hz a single increment: the target jumps to `goal` at the first step)."""
    xp = namespace(start, goal)
    moves = steps // hold
    increments = xp.arange(steps, device=device_of(start)) // hold + 1
    fractions = xp.astype(increments, start.dtype)[None, :, None] / moves
    return start[:, None, :] + fractions * (goal - start)[:, None, :]


def run_episodes(
    task: FallTask,
    states: list,
    policy: Callable[[np.ndarray], np.ndarray],
    on_actions: Callable[[np.ndarray, np.ndarray], None] | None = None,
) -> np.ndarray:
    """Reset every robot of `task` to `states` and step each with `policy` until its episode ends
    (no auto-reset); returns which episodes were flagged. The statistics are left in `task.acc`.
    `on_actions(ids, actions)`, where given, sees each control step's actions as the policy gave
    them, before the task clips them. The policy sees numpy observations, whatever the engine."""
    task.reset(states=states)
    active = np.arange(task.n)
    flagged = np.zeros(task.n, bool)
    while len(active):
        actions = policy(host(task.observe(active)))
        if on_actions is not None:
            on_actions(active, actions)
        result = task.step(actions, active)
        flagged[active[host(result.flagged)]] = True
        active = active[~host(result.done)]
    return flagged


def scripted_reflex(task: FallTask, obs: np.ndarray, shoulder: float) -> np.ndarray:
    """Our hand-made baseline: drive both shoulder sagittal joints to `shoulder` at full speed, hold
    every other joint. A proportional law saturated at |a| = 1, from the first control step."""
    target = obs[:, :ACT_DIM].copy()
    for side in C.ARM_SIDES:
        target[:, C.ARM_JOINTS.index(f"{side}_shoulder_sagittal")] = shoulder
    gain = 1.0 / (task.spec.action.max_joint_velocity * task.control_dt)
    return np.clip((target - obs[:, :ACT_DIM]) * gain, -1.0, 1.0)
