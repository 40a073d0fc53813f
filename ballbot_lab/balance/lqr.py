"""The classical baseline: an LQR designed on the linearised planar model, run on any paradigm.

Design (`lqr_design`): `mujoco.mjd_transitionFD` linearises `load_balance_model("planar_fixed")`
(the trunk-fixed planes; at the rest pose the thesis' hinge chain `planar` has the same axes) at its
upright rest pose with zero ctrl, one simulator step at a time; holding ctrl for the `decimation`
steps of a control step gives the control-rate system A_c = A^k, B_c = (I + A + ... + A^(k-1)) B.
That system is projected onto 13 physical coordinates (`STATE`), read the same way on every
paradigm, and the discrete Riccati equation is solved for the documented `Q` and `R`.

State (13), in the trunk's heading frame (world rotated about z by the trunk's yaw), so the law does
not depend on where the robot faces:
    tilt_x, tilt_y (rad): the trunk z axis' lean, -z_y and z_x (the small-angle rotations about x, y);
    yaw (rad): heading minus the heading at reset;
    ball_x, ball_y (m): ball centre minus its position at reset (balancing on the spot);
    rate_x, rate_y, rate_z (rad/s): trunk angular velocity;
    ball_vx, ball_vy (m/s): ball centre velocity;
    w_x, w_y, w_z (rad/s): ball angular velocity relative to the trunk, trunk frame, as the drive
    reports it: M^-1 times the measured actuator velocities, M = `ball_rate_to_actions(bm)` (the
    encoders through the omniwheel kinematics; for planar_fixed, M = I and the actuators measure
    exactly that rate; for planar, M = I reads the three hinge rates as that rate, right only while
    the hinge angles are zero). Why not the ball's true relative rate: in the wheel paradigms it
    overshoots the wheels' (the wheel-ball contact is compliant, about 1.6x for a step), and the
    planar gain on w (about +0.9 of it fed back, the planar model's w being nearly the last
    command) then turns into a growing oscillation; through the encoders the planar law balances
    planar_fixed and both good wheel models.
The left-out directions of the planar state (the ball's orientation, which a sphere's dynamics do
not see, and the ball's height, the floor contact's stiff, decoupled bounce) are dropped by the
projection; `lqr_design` reports how much of the dynamics the projection misses (`residual`).

On `planar` the law is the thesis' independent planes applied to its hinge chain: it commands
and reads each hinge as if it were the trunk-fixed plane of the same name, and knows nothing of
the hinge angles. That is right at the rest pose and while the ball turns about one hinge only;
once it has turned about two, the later hinges no longer point along their planes and a push in
two planes at once (3 deg towards 45 deg) fells it within seconds (docs/balance_model.md,
"planar"): the difficulty the thesis puts down to the rotating frames (section 5.4).

Input: u = the desired ball angular velocity relative to the trunk about trunk x, y, z (rad/s),
the planar_fixed model's ctrl. `lqr_controller` maps it to each paradigm's ctrl through
`ball_rate_to_actions(bm)` (the omniwheel kinematics; the identity for both planar models),
divides by `action_limit` and clips to `saturation - ACTION_MARGIN`: an action at the saturation threshold
ends the episode, and a designed controller must not end its own test by saturating, so it runs
just inside the limit (a saturating LQR shows up as actions pinned at the margin instead).
"""

from __future__ import annotations

import copy
from collections.abc import Callable
from dataclasses import dataclass
from functools import lru_cache

import mujoco
import numpy as np
import scipy.linalg

from ballbot_lab.balance.model import BalanceModel, ball_rate_to_actions, load_balance_model
from ballbot_lab.balance.spec import BalanceSimSpec
from ballbot_lab.balance.task import BalanceTask

STATE = (
    "tilt_x",
    "tilt_y",
    "yaw",
    "ball_x",
    "ball_y",
    "rate_x",
    "rate_y",
    "rate_z",
    "ball_vx",
    "ball_vy",
    "w_x",
    "w_y",
    "w_z",
)
STATE_SCALE = (0.02, 0.02, 0.2, 0.3, 0.3, 0.3, 0.3, 1.0, 0.3, 0.3, 10.0, 10.0, 10.0)
"""Bryson's rule, Q = diag(1 / scale^2): the deviation of each state that costs as much as one
unit of input deviation `INPUT_SCALE` (1.1 deg of tilt, 11 deg of yaw, 0.3 m of drift, 0.3 rad/s
or m/s of rates; the relative ball rates are nearly free, they are what the input sets)."""
INPUT_SCALE = (5.0, 5.0, 5.0)
"""R = diag(1 / scale^2), rad/s of desired relative ball rate: about 40 % of the planar limit
(13 rad/s) and about half of the ball rate the wheel paradigms' 25 rad/s wheels give (25 / 2.55)."""
ACTION_MARGIN = 1e-3
"""The LQR's actions stay within saturation - ACTION_MARGIN (see the module docstring)."""


@dataclass(frozen=True)
class LQRDesign:
    """The control-rate model and the gain: u = -K x, x in `STATE` order."""

    A: np.ndarray
    B: np.ndarray
    Q: np.ndarray
    R: np.ndarray
    K: np.ndarray
    P: np.ndarray
    closed_loop_radius: float
    """Largest |eigenvalue| of A - B K (below 1: stable at the control rate)."""
    residual: float
    """max |C A_c - A C| / max |C A_c|: how much the 13 coordinates miss of the planar_fixed dynamics."""


def state_vector(
    rot: np.ndarray,
    yaw_error: np.ndarray,
    ball_error: np.ndarray,
    omega_trunk: np.ndarray,
    v_ball: np.ndarray,
    drive_rate: np.ndarray,
) -> np.ndarray:
    """(n, 13) LQR state (`STATE`) from the trunk rotation (n, 3, 3), yaw minus its reference (n,),
    ball centre minus its reference (n, 2, world), trunk angular velocity (n, 3, world), ball
    centre velocity (n, 3, world) and the drive's relative ball rate (n, 3, trunk frame)."""
    yaw = np.arctan2(rot[:, 1, 0], rot[:, 0, 0])
    c, s = np.cos(yaw), np.sin(yaw)

    def heading(v: np.ndarray) -> np.ndarray:  # world xy -> heading frame xy
        return np.stack([c * v[:, 0] + s * v[:, 1], -s * v[:, 0] + c * v[:, 1]], axis=1)

    z = heading(rot[:, :2, 2])
    return np.concatenate(
        [
            np.stack([-z[:, 1], z[:, 0], yaw_error], axis=1),
            heading(ball_error),
            heading(omega_trunk[:, :2]),
            omega_trunk[:, 2:3],
            heading(v_ball[:, :2]),
            drive_rate,
        ],
        axis=1,
    )


def drive_rate(bm: BalanceModel, actuator_velocity: np.ndarray) -> np.ndarray:
    """(n, 3) relative ball rate (trunk frame) the drive reports: M^-1 times the measured actuator
    velocities (n, 3), M = `ball_rate_to_actions(bm)` (the identity for the planar models: exactly
    that rate for planar_fixed, the hinge rates for planar)."""
    return np.linalg.solve(ball_rate_to_actions(bm), np.asarray(actuator_velocity).T).T


def task_state(task: BalanceTask) -> np.ndarray:
    """(task.n, 13) LQR state of every robot of `task`, relative to its reset pose."""
    physics = task.physics
    omega_t, _ = physics.trunk_velocity()
    _, v_b = physics.ball_velocity()
    yaw_error = (physics.yaw() - task.yaw_start + np.pi) % (2 * np.pi) - np.pi
    return state_vector(
        physics.trunk_rotation(),
        yaw_error,
        physics.ball_position()[:, :2] - task.ball_start,
        omega_t,
        v_b,
        drive_rate(physics.bm, physics.actuator_velocity()),
    )


def _data_state(bm: BalanceModel, m: mujoco.MjModel, d: mujoco.MjData, ball0: np.ndarray) -> np.ndarray:
    """`state_vector` of one MjData (after mj_forward), its reference the upright rest pose."""
    vt, vb = np.zeros(6), np.zeros(6)
    mujoco.mj_objectVelocity(m, d, mujoco.mjtObj.mjOBJ_BODY, bm.trunk_body, vt, 0)
    mujoco.mj_objectVelocity(m, d, mujoco.mjtObj.mjOBJ_BODY, bm.ball_body, vb, 0)  # at the ball's centre of mass
    rot = d.xmat[bm.trunk_body].reshape(1, 3, 3)
    yaw = np.arctan2(rot[:, 1, 0], rot[:, 0, 0])
    rate = drive_rate(bm, d.actuator_velocity[list(bm.actuators)][None])
    return state_vector(rot, yaw, (d.xpos[bm.ball_body, :2] - ball0)[None], vt[None, :3], vb[None, 3:], rate)[0]


def lqr_design(
    sim: BalanceSimSpec | None = None,
    state_scale: tuple[float, ...] = STATE_SCALE,
    input_scale: tuple[float, ...] = INPUT_SCALE,
) -> LQRDesign:
    """Linearise the planar_fixed model at `sim`'s rates (the thesis' 200 / 50 Hz by default) and solve
    the discrete Riccati equation for Q = diag(1 / state_scale^2), R = diag(1 / input_scale^2)
    (cached: the episode length does not enter)."""
    sim = BalanceSimSpec() if sim is None else sim
    return _design(sim.timestep, sim.decimation, tuple(state_scale), tuple(input_scale))


@lru_cache(maxsize=8)
def _design(
    timestep: float, k: int, state_scale: tuple[float, ...], input_scale: tuple[float, ...], eps: float = 1e-6
) -> LQRDesign:
    bm = load_balance_model("planar_fixed")
    m = copy.copy(bm.model)
    m.opt.timestep = timestep
    d = mujoco.MjData(m)
    d.qpos[:] = bm.qpos0
    mujoco.mj_forward(m, d)
    nx = 2 * m.nv + m.na
    A, B = np.zeros((nx, nx)), np.zeros((nx, m.nu))
    mujoco.mjd_transitionFD(m, d, eps, True, A, B, None, None)
    # ctrl held for k simulator steps: x_k = A^k x_0 + (A^(k-1) + ... + A + I) B u
    Ac, Bc = np.eye(nx), np.zeros((nx, m.nu))
    for _ in range(k):
        Bc += Ac @ B
        Ac = A @ Ac
    Bc = Bc[:, list(bm.actuators)]

    # C: d(state) / d(tangent state), central differences about the rest pose
    ball0 = d.xpos[bm.ball_body, :2].copy()
    C = np.zeros((len(STATE), nx))
    for i in range(nx):
        column = []
        for sign in (1.0, -1.0):
            dd = mujoco.MjData(m)
            dd.qpos[:] = bm.qpos0
            if i < m.nv:
                dq = np.zeros(m.nv)
                dq[i] = sign * eps
                mujoco.mj_integratePos(m, dd.qpos, dq, 1.0)
            else:
                dd.qvel[i - m.nv] = sign * eps
            mujoco.mj_forward(m, dd)
            column.append(_data_state(bm, m, dd, ball0))
        C[:, i] = (column[0] - column[1]) / (2 * eps)
    pinv = np.linalg.pinv(C)
    Ar, Br = C @ Ac @ pinv, C @ Bc
    residual = float(np.abs(C @ Ac - Ar @ C).max() / np.abs(C @ Ac).max())

    Q = np.diag(1.0 / np.square(state_scale))
    R = np.diag(1.0 / np.square(input_scale))
    P = scipy.linalg.solve_discrete_are(Ar, Br, Q, R)
    K = np.linalg.solve(R + Br.T @ P @ Br, Br.T @ P @ Ar)
    radius = float(np.abs(np.linalg.eigvals(Ar - Br @ K)).max())
    for array in (Ar, Br, Q, R, K, P):
        array.setflags(write=False)  # shared through the cache
    return LQRDesign(A=Ar, B=Br, Q=Q, R=R, K=K, P=P, closed_loop_radius=radius, residual=residual)


def lqr_controller(task: BalanceTask, design: LQRDesign | None = None) -> Callable[[np.ndarray], np.ndarray]:
    """The LQR bound to `task`: a function obs -> actions (task.n, 3) that ignores obs and reads
    each robot's full state from the task (`task_state`). `design`: `lqr_design(task.spec.sim)`
    unless given."""
    design = lqr_design(task.spec.sim) if design is None else design
    to_ctrl = ball_rate_to_actions(task.physics.bm) / task.physics.action_limit
    limit = task.spec.saturation - ACTION_MARGIN

    def controller(obs: np.ndarray) -> np.ndarray:
        u = -task_state(task) @ design.K.T
        return np.clip(u @ to_ctrl.T, -limit, limit)

    return controller
