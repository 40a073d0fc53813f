"""The chapter 5 balancing ballbot (thesis Fig. 5.1, a cylinder trunk on a sphere) in five paradigms.

Each paradigm is one MJCF file, ``ballbot_lab/assets/balance_<paradigm>.xml``, built on the shared
``balance_common.xml`` (options, floor, the trunk and ball geom classes). Everything about the
models, their numbers and the measured kinematic errors is in ``docs/balance_model.md``.

- ``planar``: the thesis' linear model as it builds it, one virtual actuator per plane (desired
  ball roll, pitch and yaw rates), three hinges in series between the trunk and the ball, so the
  pitch and yaw actuation frames rotate with the ball.
- ``sphere_rollers``: omniwheel hubs carrying ten fixed spherical rollers, plus ball arresters.
- ``aniso_capsules``: omniwheels as capsules with anisotropic friction; needs the contact-frame
  shim ``ballbot_lab.balance.aniso``, which `load_balance_model` installs.
- ``ideal_omni`` (ours): spheres on ball joints driven only about their axle, exact omniwheel
  kinematics with stock MuJoCo.
- ``planar_fixed`` (ours): the linear model with trunk-fixed actuation frames (the ball's rate
  relative to the trunk about trunk x, y, z), decoupled at any ball rotation; the ``planar`` of
  runs stored before the thesis' hinge chain (`balance.spec.upgrade_stored_balance`).

Frames: the trunk body frame has its origin at the ball centre of the upright pose and z along the
cylinder axis; the robot faces +x. Every actuator is a ``<velocity>`` actuator whose ctrl is in
rad/s, and ``data.actuator_velocity[bm.actuators]`` is the measured value in the same units.
"""

from __future__ import annotations

import pathlib
from dataclasses import dataclass
from functools import cache
from importlib.resources import files
from types import MappingProxyType

import mujoco
import numpy as np

PARADIGMS = ("planar", "sphere_rollers", "aniso_capsules", "ideal_omni", "planar_fixed")
WHEEL_PARADIGMS = ("sphere_rollers", "aniso_capsules", "ideal_omni")
PLANAR_PARADIGMS = ("planar", "planar_fixed")
"""The linear models: three virtual actuators between the trunk and the ball, no wheels."""

TRUNK_BODY = "trunk"
TRUNK_JOINT = "trunk_root"
TRUNK_GEOM = "trunk_geom"
BALL_BODY = "ball"
BALL_GEOM = "ball_geom"
FLOOR_GEOM = "floor"
WHEEL_BODIES = ("wheel_0", "wheel_1", "wheel_2")
PLANAR_ACTUATORS = ("ball_roll", "ball_pitch", "ball_yaw")
PLANAR_HINGES = ("ball_roll_joint", "ball_pitch_joint", "ball_yaw_joint")
"""The hinge chain of ``planar``, trunk side first (MuJoCo composes a body's joints in order)."""
# Actuator names in action order (read-only mapping: paradigm -> names).
ACTION_NAMES = MappingProxyType(
    {
        "planar": PLANAR_ACTUATORS,
        "sphere_rollers": WHEEL_BODIES,
        "aniso_capsules": WHEEL_BODIES,
        "ideal_omni": WHEEL_BODIES,
        "planar_fixed": PLANAR_ACTUATORS,
    }
)
# The upright rig's slide joints, replacing the trunk's free joint (trunk translates, never turns).
RIG_JOINTS = ("trunk_x", "trunk_y", "trunk_z")

# Settling of qpos0: the upright rig (trunk on slides, so it cannot tip) with zero ctrl, long
# enough for the soft contacts (time constant 0.02 s) to come to rest under the robot's weight.
SETTLE_TIME = 1.0

_QPOS_WIDTH = {int(mujoco.mjtJoint.mjJNT_FREE): 7, int(mujoco.mjtJoint.mjJNT_BALL): 4}


@dataclass(frozen=True, eq=False)
class BalanceModel:
    """One compiled balancing model and the indices a task needs."""

    paradigm: str
    model: mujoco.MjModel
    """Shared and read-only: callers make their own MjData (`make_data`). ``model.qpos0`` stays the
    nominal XML pose (MuJoCo measures hinge and slide angles from it), so ``mj_resetData`` gives
    the unsettled pose; reset to `qpos0` below instead."""
    trunk_body: int
    """Body id of the trunk: origin at the ball centre (upright), z along the cylinder axis."""
    ball_body: int
    actuators: tuple[int, int, int]
    """Actuator ids in action order; all ``<velocity>`` actuators, ctrl in rad/s."""
    action_limit: float
    """rad/s: a policy action a in [-1, 1] maps to ctrl = a * action_limit (the actuators' ctrlrange)."""
    qpos0: np.ndarray
    """Upright rest pose (ball on the floor, trunk vertical, wheels in contact, settled); read-only."""
    action_names: tuple[str, str, str]


def asset_path(paradigm: str) -> pathlib.Path:
    """The MJCF file of one paradigm, inside the installed package."""
    _check_paradigm(paradigm)
    return pathlib.Path(str(files("ballbot_lab") / "assets" / f"balance_{paradigm}.xml"))


def load_balance_model(paradigm: str, *, upright_rig: bool = False) -> BalanceModel:
    """The compiled model of `paradigm` (one of `PARADIGMS`), cached per (paradigm, rig).

    ``upright_rig=True`` replaces the trunk's free joint by three slides (x, y, z): the trunk
    stays vertical and never turns, the ball is free, so wheel commands move both horizontally.

    Example::

        bm = load_balance_model("ideal_omni")
        data = make_data(bm)                                   # at bm.qpos0
        data.ctrl[list(bm.actuators)] = action * bm.action_limit
        measured = data.actuator_velocity[list(bm.actuators)]  # rad/s, like ctrl
    """
    _check_paradigm(paradigm)
    if paradigm == "aniso_capsules":
        # The shim is process-wide and idempotent; install it on every call so a model taken from
        # the cache in a process that never installed it still gets capsule-aligned friction.
        from ballbot_lab.balance import aniso

        aniso.install()
    return _load(paradigm, bool(upright_rig))


def make_data(bm: BalanceModel) -> mujoco.MjData:
    """A fresh MjData at the rest pose `BalanceModel.qpos0`, zero velocity and ctrl, forward done."""
    data = mujoco.MjData(bm.model)
    data.qpos[:] = bm.qpos0
    mujoco.mj_forward(bm.model, data)
    return data


def ball_rate_to_actions(bm: BalanceModel) -> np.ndarray:
    """The (3, 3) matrix M with ctrl = M @ w, w = ball angular velocity relative to the trunk (trunk
    frame), in the rest pose.

    Planar models: the identity (ctrl = roll, pitch, yaw rates about trunk x, y, z). For
    ``planar_fixed`` that holds in every pose; for ``planar`` only while the hinge angles are zero:
    its pitch and yaw axes turn with the ball (`planar_drive_axes` gives them in any pose), and a
    controller that uses the identity anyway treats the planes as independent, as the thesis'
    linear model does. Wheel paradigms: row k is -(R / r) u_k, from no slip along wheel k's driven
    direction, where R is the ball radius, r the wheel radius (wheel centre distance minus R) and
    u_k the axle in the trunk frame: the rim speed r * ctrl_k equals the ball surface speed there.
    """
    if bm.paradigm in PLANAR_PARADIGMS:
        return np.eye(3)
    m = bm.model
    radius = _ball_radius(m)
    rows = []
    for name in WHEEL_BODIES:
        wid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, name)
        centre = np.array(m.body_pos[wid])
        axle = np.zeros(3)
        mujoco.mju_rotVecQuat(axle, np.array([0.0, 0.0, 1.0]), np.array(m.body_quat[wid]))
        wheel_radius = float(np.linalg.norm(centre)) - radius
        rows.append(-(radius / wheel_radius) * axle)
    return np.array(rows)


def wheel_speeds_for_ball_velocity(bm: BalanceModel, v_xy: np.ndarray, yaw_rate: float = 0.0) -> np.ndarray:
    """ctrl (3,) that rolls the ball at `v_xy` (m/s, trunk heading frame) with the trunk upright.

    Rolling without slip on the floor gives the ball rate (-v_y / R, v_x / R); `yaw_rate` is the
    trunk's desired yaw rate (rad/s, +z), which with a floor that grips the ball in torsion means
    a relative ball rate of -yaw_rate about z. For the planar models the result is those ball rates
    (for ``planar``, right only while its hinge angles are zero; `ball_rate_to_actions`).
    """
    v = np.asarray(v_xy, dtype=float)
    radius = _ball_radius(bm.model)
    w = np.array([-v[1] / radius, v[0] / radius, -float(yaw_rate)])
    return ball_rate_to_actions(bm) @ w


def planar_drive_axes(bm: BalanceModel, data: mujoco.MjData) -> np.ndarray:
    """(3, 3) the axes, one row per actuator (action order), about which a planar model's actuators
    turn the ball relative to the trunk, in the trunk frame, at `data`'s pose (kinematics done).

    ``planar_fixed``: the trunk's x, y, z in every pose (its actuators' gear, in the trunk-fixed
    refsite's frame). ``planar``: the hinge chain's axes, roll = trunk x always, pitch = y turned by
    the roll angle, yaw = the ball's own z axis, so rotating the ball turns them.
    """
    if bm.paradigm == "planar_fixed":
        return np.eye(3)
    if bm.paradigm != "planar":
        raise ValueError(f"planar_drive_axes: {bm.paradigm} is not a planar model ({', '.join(PLANAR_PARADIGMS)})")
    m = bm.model
    trunk = data.xmat[bm.trunk_body].reshape(3, 3)
    joints = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, name) for name in PLANAR_HINGES]
    return data.xaxis[joints] @ trunk  # world axes -> trunk frame, row by row


def _check_paradigm(paradigm: str) -> None:
    if paradigm not in PARADIGMS:
        raise ValueError(f"unknown balancing paradigm {paradigm!r}; choose one of {', '.join(PARADIGMS)}")


def _ball_radius(m: mujoco.MjModel) -> float:
    return float(m.geom_size[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, BALL_GEOM), 0])


def _spec(paradigm: str, upright_rig: bool) -> mujoco.MjSpec:
    spec = mujoco.MjSpec.from_file(str(asset_path(paradigm)))
    if upright_rig:
        trunk = spec.body(TRUNK_BODY)
        spec.delete(trunk.first_joint())
        for name, axis in zip(RIG_JOINTS, np.eye(3)):
            trunk.add_joint(name=name, type=mujoco.mjtJoint.mjJNT_SLIDE, axis=list(axis))
    return spec


def _settled_rig_qpos(paradigm: str) -> tuple[mujoco.MjModel, np.ndarray]:
    """The rig compiled from the nominal XML pose and its qpos after `SETTLE_TIME` at zero ctrl."""
    rig = _spec(paradigm, True).compile()
    data = mujoco.MjData(rig)
    for _ in range(round(SETTLE_TIME / rig.opt.timestep)):
        mujoco.mj_step(rig, data)
    return rig, data.qpos.copy()


def _free_qpos_from_rig(m: mujoco.MjModel, rig: mujoco.MjModel, rig_qpos: np.ndarray) -> np.ndarray:
    """The free model's qpos matching a rig pose: trunk at the rig's position, upright, unturned."""
    qpos = m.qpos0.copy()
    trunk = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, TRUNK_BODY)
    for j in range(m.njnt):
        name = m.joint(j).name
        adr = m.jnt_qposadr[j]
        if name == TRUNK_JOINT:
            slides = [rig_qpos[rig.jnt_qposadr[rig.joint(s).id]] for s in RIG_JOINTS]
            qpos[adr : adr + 3] = m.body_pos[trunk] + np.array(slides)
            qpos[adr + 3 : adr + 7] = (1.0, 0.0, 0.0, 0.0)
        else:
            rj = rig.joint(name)
            width = _QPOS_WIDTH.get(int(m.jnt_type[j]), 1)
            qpos[adr : adr + width] = rig_qpos[rig.jnt_qposadr[rj.id] : rig.jnt_qposadr[rj.id] + width]
    return qpos


@cache
def _load(paradigm: str, upright_rig: bool) -> BalanceModel:
    rig, rig_qpos = _settled_rig_qpos(paradigm)
    if upright_rig:
        m, qpos0 = rig, rig_qpos
    else:
        m = _spec(paradigm, False).compile()
        qpos0 = _free_qpos_from_rig(m, rig, rig_qpos)
    qpos0.setflags(write=False)
    names = ACTION_NAMES[paradigm]
    actuators = tuple(mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_ACTUATOR, n) for n in names)
    limits = m.actuator_ctrlrange[list(actuators)]
    limit = float(limits[0, 1])
    if not np.allclose(limits, [[-limit, limit]] * 3):
        raise ValueError(f"balance_{paradigm}.xml: actuator ctrlranges {limits.tolist()} are not one symmetric limit")
    return BalanceModel(
        paradigm=paradigm,
        model=m,
        trunk_body=mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, TRUNK_BODY),
        ball_body=mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, BALL_BODY),
        actuators=actuators,
        action_limit=limit,
        qpos0=qpos0,
        action_names=names,
    )
