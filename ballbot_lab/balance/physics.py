"""The physics of N chapter 5 ballbots on one `mujoco.batch.Batch`: state accessors and stepping.

`BalancePhysics` owns the model, the batch and its bound state arrays, and answers physical
questions by name (trunk orientation, tilt, heading, projected gravity, trunk and ball velocities in
the world or the trunk frame, actuator velocities, the ctrl being held); it applies actuator
velocities, steps, and reports a robot whose simulation failed. It knows nothing of observations,
rewards or episodes: that is `balance/task.py`'s `BalanceTask`, as in dm_control's split of
`Physics` from `Task`.

Every accessor takes `ids` (robot indices, all robots by default) and returns per-robot arrays of
len(ids) rows, read from the state after the last `step` or `set_state` (positions, velocities and
kinematics up to `mjSTAGE_VEL`).
"""

from __future__ import annotations

import copy
import math

import mujoco
import numpy as np
from mujoco import batch as mjbatch

from ballbot_lab.balance.model import BALL_GEOM, BalanceModel, load_balance_model

_VEL = mujoco.mjtStage.mjSTAGE_VEL.value


class BalancePhysics:
    """`num_envs` ballbots of `paradigm` on one `Batch`, simulated at `timestep` seconds.

    `bm` is the paradigm's shared `BalanceModel`; `model` is its MjModel, copied when `timestep`
    differs from the file's (the shared model stays read-only). `actuators` are the three velocity
    actuators in action order, `action_limit` (rad/s) their command bound.
    """

    def __init__(self, paradigm: str, num_envs: int, *, timestep: float, nthread: int = 0):
        self.n = num_envs
        self.bm: BalanceModel = load_balance_model(paradigm)
        model = self.bm.model
        if model.opt.timestep != timestep:
            model = copy.copy(model)
            model.opt.timestep = timestep
        self.model = model
        self.batch = mjbatch.Batch(model, num_envs, nthread=nthread)
        self.actuators = np.array(self.bm.actuators)
        self.action_limit = self.bm.action_limit
        self._warnings0 = np.zeros((num_envs, mujoco.mjtWarning.mjNWARNING.value))
        """Per robot: MuJoCo's warning counters at its last `set_state` (a step raising one fails)."""
        self._qpos, self._qvel, self._ctrl = (self.batch.bind(f) for f in ("qpos", "qvel", "ctrl"))
        self._xmat, self._xpos, self._xipos, self._cvel, self._com, self._act_vel = (
            self.batch.bind(f) for f in ("xmat", "xpos", "xipos", "cvel", "subtree_com", "actuator_velocity")
        )
        self._rest_geometry()

    # ------------------------------------------------------------------ states
    def _rest_geometry(self) -> None:
        """The rest pose's ball centre and lowest point, and the free joints `tilted_state` moves."""
        m, bm = self.model, self.bm
        data = mujoco.MjData(m)
        data.qpos[:] = bm.qpos0
        mujoco.mj_kinematics(m, data)
        radius = float(m.geom_size[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, BALL_GEOM), 0])
        self._centre0 = data.xpos[bm.ball_body].copy()
        self._contact0 = self._centre0 - np.array([0.0, 0.0, radius])
        free = np.flatnonzero(m.jnt_type == mujoco.mjtJoint.mjJNT_FREE)
        self._free = [(int(m.jnt_qposadr[j]), int(m.jnt_dofadr[j])) for j in free]

    def tilted_state(
        self, tilt_deg: float, heading_deg: float = 0.0, rate_deg_s: float = 0.0
    ) -> tuple[np.ndarray, np.ndarray]:
        """(qpos, qvel): the rest pose with the trunk's top tilted by `tilt_deg` towards world
        heading `heading_deg` (0 = +x, 90 = +y), rotating at `rate_deg_s` further that way.

        The pose rotates the whole robot rigidly about the ball centre (the ball, a sphere, stays
        where it was on the floor, and every wheel keeps its contact with it); the velocity is a
        rigid rotation about the ball's lowest point, so the ball rolls without slipping and no
        wheel slides on it. Only free joints change (trunk, and the ball in the wheel paradigms);
        the internal joints (the planar models' ball joint or hinges, the wheels) keep their rest values and
        zero velocity.
        """
        heading = math.radians(heading_deg)
        axis = np.array([-math.sin(heading), math.cos(heading), 0.0])  # tilts the top towards heading
        rot_quat = np.zeros(4)
        mujoco.mju_axisAngle2Quat(rot_quat, axis, math.radians(tilt_deg))
        rot_flat = np.zeros(9)
        mujoco.mju_quat2Mat(rot_flat, rot_quat)
        rot = rot_flat.reshape(3, 3)
        omega = math.radians(rate_deg_s) * axis
        qpos, qvel = np.array(self.bm.qpos0), np.zeros(self.model.nv)
        c, p = self._centre0, self._contact0
        for a, d in self._free:
            qpos[a : a + 3] = c + rot @ (qpos[a : a + 3] - c)
            quat = np.zeros(4)
            mujoco.mju_mulQuat(quat, rot_quat, qpos[a + 3 : a + 7].copy())
            qpos[a + 3 : a + 7] = quat
            mat = np.zeros(9)
            mujoco.mju_quat2Mat(mat, quat)
            qvel[d : d + 3] = np.cross(omega, qpos[a : a + 3] - p)
            qvel[d + 3 : d + 6] = mat.reshape(3, 3).T @ omega  # a free joint's rotation is in its body frame
        return qpos, qvel

    def set_state(self, idx: np.ndarray, states: list[tuple[np.ndarray, np.ndarray]]) -> None:
        """Put the robots `idx` (ints) in `states`, one (qpos, qvel) each, with zero ctrl and a
        fresh MuJoCo state (time, warnings); their kinematics and velocities computed."""
        b = self.batch
        b.reset(idx, stage=mujoco.mjtStage.mjSTAGE_NONE)
        for i, (qpos, qvel) in zip(idx, states):
            self._qpos[i] = qpos
            self._qvel[i] = qvel
        self._ctrl[idx] = 0.0
        b.forward(idx, stage=_VEL)
        self._warnings0[idx] = b.warning[idx, :, 1]

    # ------------------------------------------------------------------ acting and stepping
    def apply(self, velocities: np.ndarray, ids: np.ndarray | None = None) -> None:
        """Hold the actuator velocities (len(ids), 3) rad/s, action order, on the robots `ids`."""
        ids = self._all(ids)
        ctrl = self._ctrl[ids]
        ctrl[:, self.actuators] = velocities
        self._ctrl[ids] = ctrl

    def step(self, nstep: int, ids: np.ndarray | None = None) -> list[str | None]:
        """Advance the robots `ids` by `nstep` simulator steps; per robot, why its simulation failed
        during them (a MuJoCo error, a new MuJoCo warning, a non-finite state) or None. A robot
        whose MuJoCo step raised keeps its state at the error; the others run to completion."""
        ids = self._all(ids)
        errors = self._advance(nstep, ids)
        finite = np.isfinite(self._qpos[ids]).all(axis=1) & np.isfinite(self._qvel[ids]).all(axis=1)
        warned = (self.batch.warning[ids, :, 1] > self._warnings0[ids]).any(axis=1)
        failed: list[str | None] = list(errors)
        for i in np.flatnonzero((warned | ~finite) & np.array([e is None for e in errors], bool)):
            delta = self.batch.warning[ids[i], :, 1] - self._warnings0[ids[i]]
            failed[i] = "; ".join(
                (["non-finite values in the simulation"] if not finite[i] else [])
                + [f"MuJoCo warning {mujoco.mjtWarning(int(w)).name}" for w in np.flatnonzero(delta)]
            )
        return failed

    def _advance(self, nstep: int, ids: np.ndarray) -> list[str | None]:
        """`Batch.step` of `ids` up to their velocities; per robot, the MuJoCo error it raised or None."""
        b = self.batch
        errors: list[str | None] = [None] * len(ids)
        try:
            b.step(ids, nstep=nstep, stage=_VEL)
        except mjbatch.SimulationError as err:  # the others ran to completion
            raised = np.isin(ids, err.ids)
            for i in np.flatnonzero(raised):
                errors[i] = f"MuJoCo error: {b.error(int(ids[i]))}"
            ok = ids[~raised]
            if len(ok):
                b.forward(ok, stage=_VEL)
        return errors

    # ------------------------------------------------------------------ accessors
    def trunk_rotation(self, ids: np.ndarray | None = None) -> np.ndarray:
        """(n, 3, 3) trunk orientation, columns the trunk axes in the world frame."""
        ids = self._all(ids)
        return self._xmat[ids, self.bm.trunk_body].reshape(len(ids), 3, 3)

    def gravity(self, ids: np.ndarray | None = None) -> np.ndarray:
        """(n, 3) projected gravity: the unit vector -z_world in the trunk frame."""
        return -self.trunk_rotation(ids)[:, 2, :]

    def tilt_deg(self, ids: np.ndarray | None = None) -> np.ndarray:
        """(n,) angle between the trunk's z axis and world z, degrees."""
        return np.degrees(np.arccos(np.clip(self.trunk_rotation(ids)[:, 2, 2], -1.0, 1.0)))

    def yaw(self, ids: np.ndarray | None = None) -> np.ndarray:
        """(n,) trunk heading: the angle of its x axis projected on the floor, radians."""
        rot = self.trunk_rotation(ids)
        return np.arctan2(rot[:, 1, 0], rot[:, 0, 0])

    def body_velocity(
        self, body: int, point: np.ndarray, ids: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """(angular, linear) world-frame velocity of `body` at world `point` (n, 3), each (n, 3)."""
        ids = self._all(ids)
        cvel = self._cvel[ids, body]
        origin = self._com[ids, int(self.model.body_rootid[body])]
        return cvel[:, :3], cvel[:, 3:] + np.cross(cvel[:, :3], point - origin)

    def trunk_velocity(self, ids: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """(angular, linear) world-frame velocity of the trunk, linear at its centre of mass."""
        ids = self._all(ids)
        return self.body_velocity(self.bm.trunk_body, self._xipos[ids, self.bm.trunk_body], ids)

    def trunk_velocity_local(self, ids: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """(angular, linear) velocity of the trunk in the trunk frame, linear at its centre of mass:
        `trunk_velocity` seen from the trunk (independent of the heading)."""
        ids = self._all(ids)
        rot = self.trunk_rotation(ids)
        omega, v = self.trunk_velocity(ids)
        v_trunk, omega_trunk = (np.einsum("nji,nj->ni", rot, w) for w in (v, omega))  # rot.T @ w per robot
        return omega_trunk, v_trunk

    def ball_position(self, ids: np.ndarray | None = None) -> np.ndarray:
        """(n, 3) ball centre, world frame."""
        return self._xpos[self._all(ids), self.bm.ball_body]

    def ball_velocity(self, ids: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """(angular, linear) world-frame velocity of the ball, linear at its centre."""
        ids = self._all(ids)
        return self.body_velocity(self.bm.ball_body, self.ball_position(ids), ids)

    def qpos(self, ids: np.ndarray | None = None) -> np.ndarray:
        """(n, nq) joint positions (a copy)."""
        return self._qpos[self._all(ids)]

    def actuator_velocity(self, ids: np.ndarray | None = None) -> np.ndarray:
        """(n, 3) measured actuator velocities in action order, rad/s."""
        return self._act_vel[self._all(ids)][:, self.actuators]

    def commanded(self, ids: np.ndarray | None = None) -> np.ndarray:
        """(n, 3) actuator velocities being held (the ctrl of the three actuators, action order), rad/s."""
        return self._ctrl[self._all(ids)][:, self.actuators]

    def _all(self, ids: np.ndarray | None) -> np.ndarray:
        return np.arange(self.n) if ids is None else np.asarray(ids, dtype=int)
