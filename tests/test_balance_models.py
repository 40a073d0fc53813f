"""The chapter 5 balancing models (ballbot_lab.balance.model): real MuJoCo physics, small budgets.

Numbers measured with MuJoCo 4.0.1 at dt = 0.005 (docs/balance_model.md, "Measured kinematics"),
upright rig, 0.5 m/s commanded, ramp 0.25 s + hold 0.25 s, then 1 s measured (direction error, speed):

    paradigm         0 deg (x)            90 deg (y)            45 deg
    aniso_capsules   -0.00 deg 0.488 m/s  +0.34 deg 0.489 m/s   -0.40 deg 0.490 m/s
    ideal_omni       +0.00 deg 0.493 m/s  +0.32 deg 0.495 m/s   -0.14 deg 0.495 m/s
    sphere_rollers   +0.00 deg 0.115 m/s  -14.5 deg 0.119 m/s   +15.8 deg 0.141 m/s

(the 1-2.5 % speed deficit of the good models is the ball's 2.35 mm floor penetration: it rolls on
a radius of 0.1127 m, not 0.115 m). The sphere-roller ball moves at a quarter of the commanded
speed, up to 22 deg off (at a 200 deg heading): fixed rollers cannot roll sideways, so every
wheel drags across the ball.
"""

from __future__ import annotations

import itertools
import math

import mujoco
import numpy as np
import pytest

from ballbot_lab.balance import model as bal

GRAVITY = 9.81


def _geom(m: mujoco.MjModel, name: str) -> int:
    return mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, name)


def _ball_floor_force(m: mujoco.MjModel, d: mujoco.MjData) -> float:
    """Sum of the normal forces of the ball-floor contacts (N)."""
    pair = {_geom(m, bal.FLOOR_GEOM), _geom(m, bal.BALL_GEOM)}
    force = np.zeros(6)
    total = 0.0
    for i in range(d.ncon):
        if set(d.contact[i].geom) == pair:
            mujoco.mj_contactForce(m, d, i, force)
            total += force[0]
    return total


def _tilt_deg(d: mujoco.MjData, trunk: int) -> float:
    return math.degrees(math.acos(np.clip(d.xmat[trunk][8], -1.0, 1.0)))


def _warnings(d: mujoco.MjData) -> list[int]:
    return [w.number for w in d.warning]


def _rig_run(paradigm: str, heading_deg: float, speed: float = 0.5) -> tuple[float, float]:
    """Direction error (deg) and speed (m/s) of the ball on the upright rig.

    The command ramps up over 0.25 s (a step would have to drag the held trunk sideways through
    the wheel contacts at once), is held 0.25 s, then the ball displacement is measured over 1 s.
    """
    bm = bal.load_balance_model(paradigm, upright_rig=True)
    m = bm.model
    d = bal.make_data(bm)
    heading = math.radians(heading_deg)
    target = bal.wheel_speeds_for_ball_velocity(bm, speed * np.array([math.cos(heading), math.sin(heading)]))
    act = list(bm.actuators)
    ramp, hold, measure = (round(t / m.opt.timestep) for t in (0.25, 0.25, 1.0))
    for i in range(ramp + hold):
        d.ctrl[act] = target * min(1.0, (i + 1) / ramp)
        mujoco.mj_step(m, d)
    start = d.xpos[bm.ball_body, :2].copy()
    for _ in range(measure):
        mujoco.mj_step(m, d)
    assert np.all(np.isfinite(d.qpos)) and _warnings(d) == [0] * len(d.warning)
    moved = d.xpos[bm.ball_body, :2] - start
    error = math.degrees(math.atan2(moved[1], moved[0])) - heading_deg
    error = (error + 180.0) % 360.0 - 180.0
    return error, float(np.linalg.norm(moved)) / (measure * m.opt.timestep)


# --- loading and shared structure -------------------------------------------------------------


def test_unknown_paradigm_names_the_choices():
    with pytest.raises(ValueError) as err:
        bal.load_balance_model("mecanum")
    for name in bal.PARADIGMS:
        assert name in str(err.value)


@pytest.mark.parametrize("paradigm", bal.PARADIGMS)
def test_every_paradigm_has_three_velocity_actuators_at_the_action_limit(paradigm):
    bm = bal.load_balance_model(paradigm)
    m = bm.model
    assert bm.paradigm == paradigm and len(bm.actuators) == 3 and m.nu == 3
    assert bm.action_names == bal.ACTION_NAMES[paradigm]
    assert tuple(m.actuator(a).name for a in bm.actuators) == bm.action_names
    for a in bm.actuators:
        kv = m.actuator_gainprm[a, 0]
        # <velocity kv=...>: force = kv * ctrl - kv * velocity
        assert kv > 0 and m.actuator_biastype[a] == mujoco.mjtBias.mjBIAS_AFFINE
        assert m.actuator_biasprm[a, :3].tolist() == [0.0, 0.0, -kv]
        assert m.actuator_dyntype[a] == mujoco.mjtDyn.mjDYN_NONE
        assert m.actuator_ctrllimited[a]
        assert m.actuator_ctrlrange[a].tolist() == [-bm.action_limit, bm.action_limit]
    assert m.opt.timestep == 0.005 and m.opt.integrator == mujoco.mjtIntegrator.mjINT_IMPLICITFAST


def test_trunk_and_ball_are_identical_across_paradigms():
    seen = set()
    for paradigm in bal.PARADIGMS:
        for rig in (False, True):
            bm = bal.load_balance_model(paradigm, upright_rig=rig)
            m = bm.model
            trunk_geom, ball_geom = _geom(m, bal.TRUNK_GEOM), _geom(m, bal.BALL_GEOM)
            seen.add(
                (
                    round(float(m.body_mass[bm.trunk_body]), 9),
                    round(float(m.body_mass[bm.ball_body]), 9),
                    round(float(np.sum(m.body_mass)), 9),
                    tuple(np.round(m.geom_size[trunk_geom], 9)),
                    tuple(np.round(m.geom_pos[trunk_geom], 9)),
                    tuple(np.round(m.geom_size[ball_geom], 9)),
                    m.geom_type[trunk_geom],
                    m.geom_type[ball_geom],
                )
            )
    assert len(seen) == 1
    trunk_mass, ball_mass, total, trunk_size, _, ball_size, _, _ = seen.pop()
    assert trunk_mass == pytest.approx(26.3) and ball_mass == pytest.approx(2.5)
    assert total == pytest.approx(30.0)
    assert ball_size[0] == pytest.approx(0.115) and trunk_size[:2] == pytest.approx((0.17, 0.5))


def test_models_are_cached_and_rest_pose_is_read_only():
    bm = bal.load_balance_model("ideal_omni")
    assert bal.load_balance_model("ideal_omni") is bm
    assert bal.load_balance_model("ideal_omni", upright_rig=True) is not bm
    with pytest.raises(ValueError):
        bm.qpos0[0] = 1.0


# --- rest pose ------------------------------------------------------------------------------


@pytest.mark.parametrize("paradigm", bal.WHEEL_PARADIGMS)
def test_rest_pose_has_every_wheel_in_shallow_contact(paradigm):
    bm = bal.load_balance_model(paradigm)
    m = bm.model
    d = bal.make_data(bm)
    ball = _geom(m, bal.BALL_GEOM)
    touching = {}
    for i in range(d.ncon):
        c = d.contact[i]
        other = c.geom[0] if c.geom[1] == ball else c.geom[1]
        body = m.body(m.geom_bodyid[other]).name
        if body in bal.WHEEL_BODIES:
            touching[body] = min(touching.get(body, 0.0), c.dist)
    assert set(touching) == set(bal.WHEEL_BODIES)
    assert all(-0.002 < depth < 0.0 for depth in touching.values())


@pytest.mark.parametrize("paradigm", bal.PARADIGMS)
def test_rest_pose_carries_the_weight_on_the_floor(paradigm):
    bm = bal.load_balance_model(paradigm)
    m = bm.model
    d = bal.make_data(bm)
    assert _tilt_deg(d, bm.trunk_body) == 0.0
    for _ in range(round(0.5 / m.opt.timestep)):
        mujoco.mj_step(m, d)
        assert _tilt_deg(d, bm.trunk_body) < 0.5
    assert np.all(np.isfinite(d.qpos)) and np.all(np.isfinite(d.qvel))
    assert _warnings(d) == [0] * len(d.warning)
    weight = float(np.sum(m.body_mass)) * GRAVITY
    assert _ball_floor_force(m, d) == pytest.approx(weight, rel=0.05)
    assert d.xpos[bm.ball_body, 2] == pytest.approx(0.115, abs=0.003)


# --- kinematics -----------------------------------------------------------------------------


@pytest.mark.parametrize("paradigm", bal.PLANAR_PARADIGMS)
def test_planar_ball_rate_matrix_is_the_identity(paradigm):
    bm = bal.load_balance_model(paradigm)
    assert np.array_equal(bal.ball_rate_to_actions(bm), np.eye(3))
    assert bal.wheel_speeds_for_ball_velocity(bm, np.array([0.23, 0.0])) == pytest.approx([0.0, 2.0, 0.0])


@pytest.mark.parametrize("paradigm", bal.WHEEL_PARADIGMS)
def test_wheel_kinematic_matrix_is_well_conditioned_and_signed(paradigm):
    bm = bal.load_balance_model(paradigm)
    matrix = bal.ball_rate_to_actions(bm)
    # rows (R / r) e_theta_k: singular values (R / r) * (sqrt(3/4), sqrt(3/4), sqrt(3/2))
    assert np.linalg.cond(matrix) == pytest.approx(math.sqrt(2.0), rel=1e-4)
    ratio = 0.115 / 0.045
    assert np.linalg.svd(matrix, compute_uv=False) == pytest.approx(ratio * np.sqrt([1.5, 0.75, 0.75]), rel=1e-4)
    # a +z trunk yaw is the same positive speed on all three wheels (up to the XML's 6 digits)
    yaw = bal.wheel_speeds_for_ball_velocity(bm, np.zeros(2), yaw_rate=1.0)
    assert yaw == pytest.approx(np.full(3, yaw[0]), rel=1e-4) and yaw[0] > 0
    # along +x wheel 0 (at azimuth 0) is idle: it only rolls passively
    forward = bal.wheel_speeds_for_ball_velocity(bm, np.array([0.5, 0.0]))
    assert forward[0] == pytest.approx(0.0, abs=1e-12) and forward[1] == pytest.approx(-forward[2], rel=1e-4)


@pytest.mark.parametrize("paradigm", ["aniso_capsules", "ideal_omni"])
@pytest.mark.parametrize("heading", [0.0, 90.0, 45.0])
def test_rig_rolls_the_ball_where_commanded(paradigm, heading):
    error, speed = _rig_run(paradigm, heading)
    assert abs(error) < 2.0
    assert speed == pytest.approx(0.5, rel=0.2)


@pytest.mark.parametrize("heading", [0.0, 90.0, 45.0])
def test_sphere_rollers_rig_moves_the_ball_only_roughly(heading):
    # Measured: direction off by up to 16 deg here (22 deg at a 200 deg heading) and a quarter
    # of the commanded speed (module docstring): the thesis' finding that this model is hard to
    # control, recorded here rather than fixed.
    error, speed = _rig_run("sphere_rollers", heading)
    assert abs(error) < 30.0
    assert 0.05 < speed < 0.3


@pytest.mark.parametrize("paradigm", bal.WHEEL_PARADIGMS)
def test_only_the_sphere_rollers_bounce_off_the_ball(paradigm):
    # Steady 0.5 m/s on the rig: a wheel out of contact in 137 of 200 steps for sphere_rollers
    # (the gaps between its rollers, thesis 5.2.1), in none for the two smooth models.
    bm = bal.load_balance_model(paradigm, upright_rig=True)
    m = bm.model
    d = bal.make_data(bm)
    target = bal.wheel_speeds_for_ball_velocity(bm, np.array([0.35, 0.35]))
    lost = 0
    for i in range(300):
        d.ctrl[list(bm.actuators)] = target * min(1.0, (i + 1) / 50)
        mujoco.mj_step(m, d)
        if i >= 100:
            touching = {m.body(m.geom_bodyid[g]).name for c in d.contact[: d.ncon] if c.dist < 0 for g in c.geom}
            lost += not set(bal.WHEEL_BODIES) <= touching
    if paradigm == "sphere_rollers":
        assert lost > 50
    else:
        assert lost == 0


def test_aniso_capsule_contact_frames_follow_the_capsule_axis():
    bm = bal.load_balance_model("aniso_capsules", upright_rig=True)
    m = bm.model
    d = bal.make_data(bm)
    capsules = {_geom(m, f"{w}_geom") for w in bal.WHEEL_BODIES}
    target = bal.wheel_speeds_for_ball_velocity(bm, np.array([0.3, 0.4]))
    checked = 0
    for i in range(120):
        d.ctrl[list(bm.actuators)] = target * min(1.0, (i + 1) / 50)
        mujoco.mj_step(m, d)
        for j in range(d.ncon):
            c = d.contact[j]
            for g in set(c.geom) & capsules:
                axis = d.geom_xmat[g].reshape(3, 3)[:, 2]
                assert abs(float(c.frame[3:6] @ axis)) > 0.999
                checked += 1
    # the rig drags the trunk through the contacts, so a wheel lifts briefly during the ramp
    assert checked >= 250


def test_ideal_omni_actuator_velocity_is_the_wheel_rate_about_its_axle():
    bm = bal.load_balance_model("ideal_omni", upright_rig=True)
    m = bm.model
    d = bal.make_data(bm)
    target = bal.wheel_speeds_for_ball_velocity(bm, np.array([0.4, -0.3]), yaw_rate=0.5)
    w_wheel, w_trunk = np.zeros(6), np.zeros(6)
    for i in range(100):
        d.ctrl[list(bm.actuators)] = target * min(1.0, (i + 1) / 40)
        mujoco.mj_step(m, d)
        mujoco.mj_objectVelocity(m, d, mujoco.mjtObj.mjOBJ_BODY, bm.trunk_body, w_trunk, 0)
        for k, wheel in enumerate(bal.WHEEL_BODIES):
            mujoco.mj_objectVelocity(m, d, mujoco.mjtObj.mjOBJ_BODY, m.body(wheel).id, w_wheel, 0)
            axle = d.site_xmat[m.site(f"{wheel}_axle").id].reshape(3, 3)[:, 2]
            expected = float((w_wheel[:3] - w_trunk[:3]) @ axle)
            assert d.actuator_velocity[bm.actuators[k]] == pytest.approx(expected, abs=1e-9)
    # the passive directions do move: the wheels are not hinges in disguise
    wheel_dofs = [m.jnt_dofadr[m.joint(f"{w}_joint").id] for w in bal.WHEEL_BODIES]
    assert max(np.linalg.norm(d.qvel[a : a + 2]) for a in wheel_dofs) > 1.0


def test_planar_fixed_actuators_track_the_ball_rate_relative_to_the_trunk():
    bm = bal.load_balance_model("planar_fixed", upright_rig=True)
    m = bm.model
    d = bal.make_data(bm)
    command = np.array([2.0, -3.0, 1.0])
    d.ctrl[list(bm.actuators)] = command
    w_ball, w_trunk = np.zeros(6), np.zeros(6)
    for _ in range(40):
        mujoco.mj_step(m, d)
    measured = d.actuator_velocity[list(bm.actuators)]
    assert measured == pytest.approx(command, abs=0.1)
    mujoco.mj_objectVelocity(m, d, mujoco.mjtObj.mjOBJ_BODY, bm.ball_body, w_ball, 0)
    mujoco.mj_objectVelocity(m, d, mujoco.mjtObj.mjOBJ_BODY, bm.trunk_body, w_trunk, 0)
    relative = d.xmat[bm.trunk_body].reshape(3, 3).T @ (w_ball[:3] - w_trunk[:3])
    assert measured == pytest.approx(relative, abs=1e-9)


def _relative_ball_rate(bm: bal.BalanceModel, d: mujoco.MjData) -> np.ndarray:
    """The ball's angular velocity relative to the trunk, trunk frame (after mj_forward)."""
    w_ball, w_trunk = np.zeros(6), np.zeros(6)
    mujoco.mj_objectVelocity(bm.model, d, mujoco.mjtObj.mjOBJ_BODY, bm.ball_body, w_ball, 0)
    mujoco.mj_objectVelocity(bm.model, d, mujoco.mjtObj.mjOBJ_BODY, bm.trunk_body, w_trunk, 0)
    return d.xmat[bm.trunk_body].reshape(3, 3).T @ (w_ball[:3] - w_trunk[:3])


def _rotation(axis, angle_deg: float) -> np.ndarray:
    quat, mat = np.zeros(4), np.zeros(9)
    mujoco.mju_axisAngle2Quat(quat, np.asarray(axis, float), math.radians(angle_deg))
    mujoco.mju_quat2Mat(mat, quat)
    return mat.reshape(3, 3)


def _turn_ball(bm: bal.BalanceModel, d: mujoco.MjData, hinge_deg: tuple[float, float, float]) -> np.ndarray:
    """Turn the ball relative to the trunk by roll, then pitch, then yaw `hinge_deg` (each about the
    axis as the earlier turns left it: the hinge chain's convention), in either planar model; the
    relative rotation (trunk frame)."""
    m = bm.model
    rot = np.eye(3)
    for axis, angle in zip(np.eye(3), hinge_deg):
        rot = rot @ _rotation(axis, angle)
    if bm.paradigm == "planar":
        for name, angle in zip(bal.PLANAR_HINGES, hinge_deg):
            d.qpos[m.jnt_qposadr[m.joint(name).id]] = math.radians(angle)
    else:
        quat = np.zeros(4)
        mujoco.mju_mat2Quat(quat, rot.flatten())
        adr = m.jnt_qposadr[m.joint("ball_joint").id]
        d.qpos[adr : adr + 4] = quat
    mujoco.mj_forward(m, d)
    return rot


def _actuator_axes(bm: bal.BalanceModel, d: mujoco.MjData) -> np.ndarray:
    """Measured: per actuator (rows), the relative ball rate (trunk frame) of a motion that moves that
    actuator alone at 1 rad/s with the trunk at rest."""
    m = bm.model
    trunk_dofs = m.jnt_dofadr[m.joint(bal.TRUNK_JOINT).id] + np.arange(6)
    ball_dofs = [i for i in range(m.nv) if i not in trunk_dofs]  # the ball joint's 3 or the 3 hinges
    jac = np.zeros((3, len(ball_dofs)))  # d(actuator velocity) / d(ball dof velocity)
    for i, dof in enumerate(ball_dofs):
        d.qvel[:] = 0.0
        d.qvel[dof] = 1.0
        mujoco.mj_forward(m, d)
        jac[:, i] = d.actuator_velocity[list(bm.actuators)]
    rows = []
    for k in range(3):
        d.qvel[:] = 0.0
        d.qvel[ball_dofs] = np.linalg.solve(jac, np.eye(3)[k])
        mujoco.mj_forward(m, d)
        assert d.actuator_velocity[list(bm.actuators)] == pytest.approx(np.eye(3)[k], abs=1e-9)
        rows.append(_relative_ball_rate(bm, d))
    return np.array(rows)


@pytest.mark.parametrize("turn", [(90.0, 0.0, 0.0), (0.0, 60.0, 0.0), (30.0, -50.0, 120.0)])
def test_planar_drive_axes_turn_with_the_ball_planar_fixed_axes_do_not(turn):
    # The thesis' reading (section 5.4): the roll, pitch and yaw frames change with the rotation of
    # the ball. In the hinge chain roll stays trunk x, pitch is y turned by the roll angle, yaw is
    # the ball's own z; in planar_fixed every actuator stays on its trunk axis.
    chain, fixed = bal.load_balance_model("planar"), bal.load_balance_model("planar_fixed")
    d_chain, d_fixed = bal.make_data(chain), bal.make_data(fixed)
    rot = _turn_ball(chain, d_chain, turn)
    assert _turn_ball(fixed, d_fixed, turn) == pytest.approx(rot)
    # the ball really turned the same way in both models
    for bm, d in ((chain, d_chain), (fixed, d_fixed)):
        relative = d.xmat[bm.trunk_body].reshape(3, 3).T @ d.xmat[bm.ball_body].reshape(3, 3)
        assert relative == pytest.approx(rot, abs=1e-9)

    expected = np.array([[1.0, 0.0, 0.0], _rotation([1, 0, 0], turn[0]) @ [0.0, 1.0, 0.0], rot[:, 2]])
    assert _actuator_axes(chain, d_chain) == pytest.approx(expected, abs=1e-9)
    assert bal.planar_drive_axes(chain, d_chain) == pytest.approx(expected, abs=1e-9)
    assert _actuator_axes(fixed, d_fixed) == pytest.approx(np.eye(3), abs=1e-9)
    assert np.array_equal(bal.planar_drive_axes(fixed, d_fixed), np.eye(3))


def test_planar_rolled_sideways_pitch_spins_the_ball_about_the_vertical():
    # 90 deg of roll (the ball rolled 0.18 m sideways): the "pitch" hinge now turns the ball about
    # trunk z and the "yaw" hinge about -y, so a pitch command yaws and a yaw command rolls along x.
    bm = bal.load_balance_model("planar")
    d = bal.make_data(bm)
    _turn_ball(bm, d, (90.0, 0.0, 0.0))
    assert bal.planar_drive_axes(bm, d) == pytest.approx(np.array([[1, 0, 0], [0, 0, 1], [0, -1, 0]]), abs=1e-12)
    with pytest.raises(ValueError, match="not a planar model"):
        bal.planar_drive_axes(bal.load_balance_model("ideal_omni"), d)


def test_planar_steps_through_gimbal_lock_without_warnings():
    # At 90 deg of pitch the roll and yaw hinges coincide; the hinges' armature keeps the mass matrix
    # regular there (without it MuJoCo warns of a singular inertia matrix and the step blows up).
    bm = bal.load_balance_model("planar", upright_rig=True)
    m = bm.model
    d = bal.make_data(bm)
    _turn_ball(bm, d, (0.0, 90.0, 0.0))
    axes = bal.planar_drive_axes(bm, d)
    assert abs(axes[0] @ axes[2]) == pytest.approx(1.0)
    rng = np.random.default_rng(0)
    for i in range(200):
        if i % 4 == 0:
            d.ctrl[list(bm.actuators)] = rng.uniform(-0.5, 0.5, 3) * bm.action_limit
        mujoco.mj_step(m, d)
    assert np.all(np.isfinite(d.qpos)) and _warnings(d) == [0] * len(d.warning)


def test_planar_actuators_measure_the_hinge_rates():
    bm = bal.load_balance_model("planar", upright_rig=True)
    m = bm.model
    d = bal.make_data(bm)
    d.ctrl[list(bm.actuators)] = [2.0, -3.0, 1.0]
    for _ in range(40):
        mujoco.mj_step(m, d)
    mujoco.mj_forward(m, d)
    dofs = [m.jnt_dofadr[m.joint(name).id] for name in bal.PLANAR_HINGES]
    assert d.actuator_velocity[list(bm.actuators)] == pytest.approx(d.qvel[dofs], abs=1e-12)
    # the ball turns about the chain's current axes at those rates
    assert _relative_ball_rate(bm, d) == pytest.approx(d.qvel[dofs] @ bal.planar_drive_axes(bm, d), abs=1e-9)


@pytest.mark.parametrize("paradigm", ["planar", "aniso_capsules", "ideal_omni", "planar_fixed"])
def test_yaw_command_turns_the_free_trunk_about_plus_z(paradigm):
    bm = bal.load_balance_model(paradigm)
    m = bm.model
    d = bal.make_data(bm)
    d.ctrl[list(bm.actuators)] = bal.wheel_speeds_for_ball_velocity(bm, np.zeros(2), yaw_rate=1.0)
    for _ in range(round(0.5 / m.opt.timestep)):
        mujoco.mj_step(m, d)
    velocity = np.zeros(6)
    mujoco.mj_objectVelocity(m, d, mujoco.mjtObj.mjOBJ_BODY, bm.trunk_body, velocity, 0)
    assert velocity[2] == pytest.approx(1.0, rel=0.1)
    assert _tilt_deg(d, bm.trunk_body) < 1.0


# --- balance dynamics -----------------------------------------------------------------------


@pytest.mark.parametrize("paradigm", bal.WHEEL_PARADIGMS)
def test_random_full_range_actions_keep_the_ball_caged(paradigm):
    # A fresh policy's worst case: uniform actions in [-1, 1] at 50 Hz. The wheels' 10 N m force
    # limit keeps the ball under the trunk (measured at most 22 mm off-centre while the tilt is
    # below 10 deg; without the limit every run threw the ball out).
    bm = bal.load_balance_model(paradigm)
    m = bm.model
    for seed in range(3):
        rng = np.random.default_rng(seed)
        d = bal.make_data(bm)
        while d.time < 2.0 and _tilt_deg(d, bm.trunk_body) < 10.0:
            if round(d.time / m.opt.timestep) % 4 == 0:
                d.ctrl[list(bm.actuators)] = rng.uniform(-1.0, 1.0, 3) * bm.action_limit
            mujoco.mj_step(m, d)
            offset = d.xmat[bm.trunk_body].reshape(3, 3).T @ (d.xpos[bm.ball_body] - d.xpos[bm.trunk_body])
            assert np.linalg.norm(offset) < 0.03
        assert np.all(np.isfinite(d.qpos)) and _warnings(d) == [0] * len(d.warning)


@pytest.mark.parametrize("paradigm", bal.PLANAR_PARADIGMS)
def test_planar_trunk_falls_from_a_small_tilt_with_zero_ctrl(paradigm):
    bm = bal.load_balance_model(paradigm)
    m = bm.model
    d = bal.make_data(bm)
    adr = m.jnt_qposadr[m.joint(bal.TRUNK_JOINT).id]
    quat = np.zeros(4)
    mujoco.mju_axisAngle2Quat(quat, np.array([1.0, 0.0, 0.0]), math.radians(2.0))
    d.qpos[adr + 3 : adr + 7] = quat
    mujoco.mj_forward(m, d)
    tilts = []
    while d.time < 2.0 and _tilt_deg(d, bm.trunk_body) < 20.0:
        mujoco.mj_step(m, d)
        tilts.append(_tilt_deg(d, bm.trunk_body))
    # an inverted pendulum: the tilt only grows, past 20 deg within ~1 s (measured 0.96 s)
    assert tilts[-1] >= 20.0 and d.time < 1.5
    assert all(b >= a - 1e-6 for a, b in itertools.pairwise(tilts))
