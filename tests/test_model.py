"""Tests of the MJCF model ballbot_lab/assets/ballbot_humanoid.xml, with real MuJoCo.

They check the model against the thesis figures (1.15 m, 30 kg, 2 x 7 arm DOF, 3 neck + 2 ear
DOF held), the names in ballbot_lab.humanoid.constants, the contact filtering, the rest state, the
numerical stability of a fall at both simulator rates, the named arm poses and the servos.
"""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest

from ballbot_lab.humanoid import constants as C

G = 9.81
STABLE_TIMESTEPS = (0.02, 0.005)  # 50 Hz and 200 Hz simulators of the thesis


@pytest.fixture(scope="module")
def model() -> mujoco.MjModel:
    return mujoco.MjModel.from_xml_path(str(C.model_path()))


def _fresh(timestep: float | None = None) -> tuple[mujoco.MjModel, mujoco.MjData]:
    m = mujoco.MjModel.from_xml_path(str(C.model_path()))
    if timestep is not None:
        m.opt.timestep = timestep
    return m, mujoco.MjData(m)


def _geom_z_extent(m: mujoco.MjModel, d: mujoco.MjData, g: int) -> tuple[float, float]:
    """Exact lowest and highest world z of a primitive geom (after mj_kinematics)."""
    size = m.geom_size[g]
    zc = d.geom_xpos[g][2]
    rz = d.geom_xmat[g].reshape(3, 3)[2]  # world z component of each local axis
    t = m.geom_type[g]
    if t == mujoco.mjtGeom.mjGEOM_SPHERE:
        h = size[0]
    elif t == mujoco.mjtGeom.mjGEOM_CAPSULE:
        h = abs(rz[2]) * size[1] + size[0]
    elif t == mujoco.mjtGeom.mjGEOM_CYLINDER:
        h = abs(rz[2]) * size[1] + size[0] * math.sqrt(max(0.0, 1.0 - rz[2] ** 2))
    elif t == mujoco.mjtGeom.mjGEOM_BOX:
        h = float(np.abs(rz) @ size)
    elif t == mujoco.mjtGeom.mjGEOM_ELLIPSOID:
        h = float(np.linalg.norm(rz * size))
    else:  # pragma: no cover - the model uses primitives only (checked below)
        raise AssertionError(f"non-primitive geom type {t}")
    return zc - h, zc + h


def _robot_geoms(m: mujoco.MjModel) -> list[int]:
    return [g for g in range(m.ngeom) if m.geom_bodyid[g] != 0]


def _arm_qposadr(m: mujoco.MjModel) -> np.ndarray:
    return np.array([m.jnt_qposadr[m.joint(j).id] for j in C.ARM_JOINTS])


def _tilt_deg(d: mujoco.MjData, body: int) -> float:
    """Angle between a body's z axis and the world vertical."""
    return math.degrees(math.acos(np.clip(d.xmat[body].reshape(3, 3)[2, 2], -1.0, 1.0)))


# ----------------------------------------------------------------------------- structure


def test_model_path_exists() -> None:
    assert C.model_path().is_file()
    assert C.model_path().name == C.MODEL_FILE


def test_total_mass(model: mujoco.MjModel) -> None:
    total = float(model.body_subtreemass[0])
    assert total == pytest.approx(float(model.body_mass.sum()))
    assert 28.0 <= total <= 32.0
    assert total == pytest.approx(30.0, abs=0.05)  # the documented budget


def test_ball_mass_and_radius(model: mujoco.MjModel) -> None:
    ball = model.body(C.BALL_BODY)
    assert 2.0 <= ball.mass[0] <= 3.0
    g = model.geom(C.BALL_GEOM)
    assert g.type[0] == mujoco.mjtGeom.mjGEOM_SPHERE
    assert 0.11 <= g.size[0] <= 0.12
    assert model.geom_bodyid[g.id] == ball.id


def test_primitive_geoms_with_mass(model: mujoco.MjModel) -> None:
    prims = {
        int(mujoco.mjtGeom.mjGEOM_SPHERE),
        int(mujoco.mjtGeom.mjGEOM_CAPSULE),
        int(mujoco.mjtGeom.mjGEOM_CYLINDER),
        int(mujoco.mjtGeom.mjGEOM_BOX),
        int(mujoco.mjtGeom.mjGEOM_ELLIPSOID),
    }
    for g in _robot_geoms(model):
        assert int(model.geom_type[g]) in prims, model.geom(g).name
    # every robot geom has an explicit mass= in the XML (the mass budget is readable there)
    spec = mujoco.MjSpec.from_file(str(C.model_path()))
    for g in spec.geoms:
        if g.name == C.FLOOR_GEOM:
            continue
        assert math.isfinite(g.mass) and g.mass > 0.0, g.name
    assert not spec.compiler.degree  # <compiler angle="radian"/>
    # every robot body carries mass (no massless helper bodies hiding in the tree)
    for b in range(1, model.nbody):
        assert model.body_mass[b] > 0.0, model.body(b).name


def test_height_upright(model: mujoco.MjModel) -> None:
    d = mujoco.MjData(model)
    mujoco.mj_forward(model, d)
    ext = [_geom_z_extent(model, d, g) for g in _robot_geoms(model)]
    top = max(e[1] for e in ext)
    bottom = min(e[0] for e in ext)
    assert top - 0.0 == pytest.approx(C.ROBOT_HEIGHT, abs=0.01)
    # the ball rests on the floor (z = 0) with ~0 penetration at qpos0
    assert bottom == pytest.approx(0.0, abs=1e-6)
    lowest = min(_robot_geoms(model), key=lambda g: _geom_z_extent(model, d, g)[0])
    assert model.geom(lowest).name == C.BALL_GEOM
    # head is the top
    highest = max(_robot_geoms(model), key=lambda g: _geom_z_extent(model, d, g)[1])
    assert model.body(model.geom_bodyid[highest]).name == "head"


def test_bodies(model: mujoco.MjModel) -> None:
    names = tuple(model.body(i).name for i in range(1, model.nbody))
    assert len(names) >= 30
    assert len(set(names)) == len(names)
    assert all(n and n == n.lower() for n in names)
    assert names == C.BODIES
    assert model.body(C.ROOT_BODY).id == 1
    assert model.body(C.BALL_BODY).parentid[0] == model.body(C.ROOT_BODY).id


def test_root_and_ball_joints(model: mujoco.MjModel) -> None:
    root = model.joint(C.ROOT_JOINT)
    assert root.type[0] == mujoco.mjtJoint.mjJNT_FREE
    assert model.jnt_bodyid[root.id] == model.body(C.ROOT_BODY).id
    ball = model.joint(C.BALL_JOINT)
    assert ball.type[0] == mujoco.mjtJoint.mjJNT_BALL
    assert model.jnt_bodyid[ball.id] == model.body(C.BALL_BODY).id
    assert model.dof_damping[model.jnt_dofadr[ball.id]] > 0.0  # unpowered, damped drive
    # the ball is the only unactuated, unheld joint besides the root
    named = set(C.ARM_JOINTS) | set(C.HELD_JOINTS) | {C.ROOT_JOINT, C.BALL_JOINT}
    assert {model.joint(j).name for j in range(model.njnt)} == named
    # wheels and trunk segments carry no joint
    for b in ("wheel_0", "wheel_1", "wheel_2", "torso_lower", "torso_upper"):
        assert model.body(b).jntnum[0] == 0


def test_wheels_geometry(model: mujoco.MjModel) -> None:
    d = mujoco.MjData(model)
    mujoco.mj_forward(model, d)
    c = d.xpos[model.body(C.BALL_BODY).id]
    r_ball = model.geom(C.BALL_GEOM).size[0]
    azimuths = []
    for k in range(3):
        b = model.body(f"wheel_{k}").id
        g = int(model.body_geomadr[b])
        r_wheel = model.geom_size[g][0]
        v = d.xpos[b] - c
        assert np.linalg.norm(v) == pytest.approx(r_ball + r_wheel, abs=1e-4)  # tangent
        polar = math.degrees(math.acos(v[2] / np.linalg.norm(v)))
        assert polar == pytest.approx(45.0, abs=0.1)  # upper hemisphere, 45 deg
        azimuths.append(math.degrees(math.atan2(v[1], v[0])) % 360.0)
    azimuths.sort()
    assert np.diff(azimuths) == pytest.approx([120.0, 120.0], abs=0.1)


def test_actuators(model: mujoco.MjModel) -> None:
    assert model.nu == 14
    assert tuple(model.actuator(i).name for i in range(model.nu)) == C.ARM_ACTUATORS
    for i, jname in enumerate(C.ARM_JOINTS):
        assert model.actuator_trntype[i] == mujoco.mjtTrn.mjTRN_JOINT
        j = model.actuator_trnid[i, 0]
        assert model.joint(j).name == jname
        # <position>: force = kp*(ctrl - q) - kv*qdot
        kp = model.actuator_gainprm[i, 0]
        assert kp > 0.0
        assert model.actuator_biasprm[i, 1] == pytest.approx(-kp)
        assert model.actuator_biasprm[i, 2] < 0.0  # kv > 0
        assert model.actuator_ctrllimited[i]
        assert np.allclose(model.actuator_ctrlrange[i], model.jnt_range[j])
        assert model.actuator_forcelimited[i]
        assert model.actuator_forcerange[i, 0] < 0.0 < model.actuator_forcerange[i, 1]


def test_arm_joint_ranges(model: mujoco.MjModel) -> None:
    for jname in C.ARM_JOINTS:
        j = model.joint(jname)
        assert j.type[0] == mujoco.mjtJoint.mjJNT_HINGE
        assert model.jnt_limited[j.id]
        lo, hi = model.jnt_range[j.id]
        assert hi - lo > 0.5, jname  # catches a degree/radian mix-up
        assert lo <= 0.0 <= hi  # qpos0 (pose "along") is inside the range
        assert 0.01 <= model.dof_armature[j.dofadr[0]] <= 0.05
    # radians: the shoulder reaches overhead; the elbow bends one way only
    assert model.joint("left_shoulder_sagittal").range[0] == pytest.approx(-math.pi, abs=1e-3)
    for side in C.ARM_SIDES:
        lo, hi = model.joint(f"{side}_elbow").range
        assert lo == 0.0 and hi > 2.0


def test_held_joints(model: mujoco.MjModel) -> None:
    held = {model.joint(j).id for j in C.HELD_JOINTS}
    seen = set()
    for e in range(model.neq):
        assert model.eq_type[e] == mujoco.mjtEq.mjEQ_JOINT
        assert model.eq_obj2id[e] == -1  # joint1 only: pinned to a constant
        assert np.allclose(model.eq_data[e, :5], 0.0)  # ... which is 0
        assert model.eq_active0[e]
        seen.add(int(model.eq_obj1id[e]))
    assert seen == held
    for jname in C.HELD_JOINTS:
        assert model.qpos0[model.joint(jname).qposadr[0]] == 0.0


def test_no_sensors_in_xml(model: mujoco.MjModel) -> None:
    assert model.nsensor == 0


def test_integrator(model: mujoco.MjModel) -> None:
    assert model.opt.integrator == mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    assert model.opt.timestep == pytest.approx(0.005)


def test_contact_filtering(model: mujoco.MjModel) -> None:
    floor = model.geom(C.FLOOR_GEOM).id
    assert model.geom_type[floor] == mujoco.mjtGeom.mjGEOM_PLANE

    def collide(a: int, b: int) -> bool:
        return bool(
            (model.geom_contype[a] & model.geom_conaffinity[b]) or (model.geom_contype[b] & model.geom_conaffinity[a])
        )

    robot = _robot_geoms(model)
    assert {int(model.geom_bodyid[g]) for g in robot} == set(range(1, model.nbody))
    for g in robot:
        assert collide(g, floor), model.geom(g).name  # every robot geom can touch the floor
        assert 0.8 <= model.geom_friction[g][0] <= 1.0
    for i, a in enumerate(robot):
        for b in robot[i + 1 :]:
            assert not collide(a, b)  # no self-collision at all
    assert model.npair == 0  # no explicit pair re-enables a robot-robot contact


# ----------------------------------------------------------------------------- dynamics


def test_rest_upright_and_ball_carries_weight() -> None:
    m, d = _fresh(0.005)
    d.ctrl[:] = C.ARM_POSES["along"]
    ball_geom = m.geom(C.BALL_GEOM).id
    floor = m.geom(C.FLOOR_GEOM).id
    for _ in range(int(round(0.5 / m.opt.timestep))):
        mujoco.mj_step(m, d)
    base = m.body(C.ROOT_BODY).id
    assert _tilt_deg(d, base) < 1.0  # unstable equilibrium, but still up after 0.5 s
    assert d.xpos[m.body("torso_upper").id][2] == pytest.approx(0.60, abs=0.01)
    # only the ball touches the floor, and it carries the whole weight
    fz = 0.0
    f6 = np.zeros(6)
    for i in range(d.ncon):
        c = d.contact[i]
        assert set(c.geom) == {ball_geom, floor}
        mujoco.mj_contactForce(m, d, i, f6)  # contact frame: normal component first
        fz += f6[0]
    weight = float(m.body_subtreemass[0]) * G
    assert d.ncon >= 1
    assert fz == pytest.approx(weight, rel=0.05)  # ~294 N
    assert sum(w.number for w in d.warning) == 0


@pytest.mark.parametrize("timestep", STABLE_TIMESTEPS)
def test_fall_is_stable(timestep: float) -> None:
    m, d = _fresh(timestep)
    m.opt.enableflags |= mujoco.mjtEnableBit.mjENBL_ENERGY
    d.ctrl[:] = C.ARM_POSES["along"]
    tilt = math.radians(3.0)  # about y through the ball centre (= base origin): ball stays put
    d.qpos[3:7] = [math.cos(tilt / 2), 0.0, math.sin(tilt / 2), 0.0]
    mujoco.mj_forward(m, d)
    mass = float(m.body_subtreemass[0])
    h_com = float(d.subtree_com[m.body(C.ROOT_BODY).id][2])
    # Energy bound: the system is passive (damped ball joint, PD servos holding a constant
    # target, dissipative soft contacts, held joints), so KE(t) <= PE(0) - PE(t) <= m g h_com(0)
    # with PE measured from the floor (the COM cannot go below it). A factor 2 leaves room for
    # the small energy a soft contact may return in one step, but catches any blow-up.
    ke_bound = 2.0 * mass * G * h_com
    ke_max = 0.0
    for _ in range(int(round(5.0 / timestep))):
        mujoco.mj_step(m, d)
        ke_max = max(ke_max, float(d.energy[1]))
    assert np.all(np.isfinite(d.qpos)) and np.all(np.isfinite(d.qvel))
    assert [w.number for w in d.warning] == [0] * len(d.warning)
    assert ke_max < ke_bound
    assert ke_max > 0.1 * mass * G * h_com  # it did fall (KE peaked at ~0.5 m g h_com)
    # lying on the floor: trunk centre low, trunk axis near horizontal, at rest
    tu = m.body("torso_upper").id
    assert d.xpos[tu][2] < 0.3  # upright: 0.60
    assert d.xpos[m.body("head").id][2] < 0.35  # upright: 0.91
    assert _tilt_deg(d, m.body(C.ROOT_BODY).id) > 60.0
    assert float(d.energy[1]) < 0.5


# ----------------------------------------------------------------------------- poses


def _hands(m: mujoco.MjModel, pose: tuple[float, ...]) -> tuple[np.ndarray, np.ndarray]:
    d = mujoco.MjData(m)
    d.qpos[_arm_qposadr(m)] = pose
    mujoco.mj_kinematics(m, d)
    return (d.xpos[m.body("left_hand").id].copy(), d.xpos[m.body("right_hand").id].copy())


def test_pose_names_and_ranges(model: mujoco.MjModel) -> None:
    assert set(C.ARM_POSES) == {"along", "left_bent", "right_bent", "both_bent"}
    assert C.ARM_POSES["along"] == (0.0,) * 14
    for name, pose in C.ARM_POSES.items():
        assert len(pose) == len(C.ARM_JOINTS) == 14
        for jname, q in zip(C.ARM_JOINTS, pose):
            lo, hi = model.joint(jname).range
            assert lo <= q <= hi, (name, jname, q)


def _mirror(p: np.ndarray) -> np.ndarray:
    return p * np.array([1.0, -1.0, 1.0])


def test_poses_are_mirrored(model: mujoco.MjModel) -> None:
    lb_left, lb_right = _hands(model, C.ARM_POSES["left_bent"])
    rb_left, rb_right = _hands(model, C.ARM_POSES["right_bent"])
    np.testing.assert_allclose(rb_right, _mirror(lb_left), atol=1e-9)
    np.testing.assert_allclose(rb_left, _mirror(lb_right), atol=1e-9)
    for pose in ("along", "both_bent"):
        left, right = _hands(model, C.ARM_POSES[pose])
        np.testing.assert_allclose(right, _mirror(left), atol=1e-9)
    along_left, _ = _hands(model, C.ARM_POSES["along"])
    assert along_left[1] > 0.0  # left = +y
    # bent = forearm forward (+x) and the hand raised from its hanging height
    assert lb_left[0] > along_left[0] + 0.15
    assert lb_left[2] > along_left[2] + 0.1
    np.testing.assert_allclose(lb_right, _mirror(along_left), atol=1e-9)  # other arm along


def test_arms_clear_of_trunk_in_named_poses(model: mujoco.MjModel) -> None:
    # No self-collision exists, but in the named start poses the arms must not sit inside the
    # trunk (that would make the start pose physically meaningless).
    trunk = {"base", "ball", "wheel_0", "wheel_1", "wheel_2", "torso_lower", "torso_upper"}
    owner = [model.body(model.geom_bodyid[g]).name for g in range(model.ngeom)]
    arm = [g for g, b in enumerate(owner) if b.startswith(("left_", "right_"))]
    body = [g for g, b in enumerate(owner) if b in trunk]
    d = mujoco.MjData(model)
    for name, pose in C.ARM_POSES.items():
        d.qpos[:] = model.qpos0
        d.qpos[_arm_qposadr(model)] = pose
        mujoco.mj_kinematics(model, d)
        dmin = min(mujoco.mj_geomDistance(model, d, a, b, 1.0, None) for a in arm for b in body)
        assert dmin > 0.0, name


def test_mirrored_joint_axes(model: mujoco.MjModel) -> None:
    # right axis = (-ax, ay, -az) of the left axis: a pseudo-vector mirrored in the x-z plane
    for suffix in C._ARM_JOINT_SUFFIXES:
        la = model.joint(f"left_{suffix}").id
        ra = model.joint(f"right_{suffix}").id
        np.testing.assert_allclose(model.jnt_axis[ra], model.jnt_axis[la] * [-1, 1, -1])
        np.testing.assert_allclose(model.jnt_range[ra], model.jnt_range[la])


# ----------------------------------------------------------------------------- servos


@pytest.mark.parametrize("timestep", STABLE_TIMESTEPS)
def test_position_actuators_track(timestep: float) -> None:
    # Weld the base to the world (delete the free joint) and keep gravity: the servos must hold
    # the bent arms against gravity.
    spec = mujoco.MjSpec.from_file(str(C.model_path()))
    spec.delete(spec.joint(C.ROOT_JOINT))
    m = spec.compile()
    m.opt.timestep = timestep
    d = mujoco.MjData(m)
    adr = _arm_qposadr(m)
    assert np.allclose(d.qpos[adr], C.ARM_POSES["along"])
    target = np.array(C.ARM_POSES["both_bent"])
    d.ctrl[:] = target
    for _ in range(int(round(1.0 / timestep))):
        mujoco.mj_step(m, d)
    assert np.all(np.abs(d.qpos[adr] - target) < 0.05)
    assert np.all(np.abs(d.qvel[[m.jnt_dofadr[m.joint(j).id] for j in C.ARM_JOINTS]]) < 0.05)
    assert sum(w.number for w in d.warning) == 0


# ----------------------------------------------------------------------------- constants


def test_constants_consistent() -> None:
    assert len(C.ARM_JOINTS) == 14 and len(set(C.ARM_JOINTS)) == 14
    assert C.ARM_JOINTS[:7] == tuple(f"left_{s}" for s in C._ARM_JOINT_SUFFIXES)
    assert C.ARM_JOINTS[7:] == tuple(f"right_{s}" for s in C._ARM_JOINT_SUFFIXES)
    assert C.ARM_ACTUATORS == tuple(f"{j}_act" for j in C.ARM_JOINTS)
    assert C.HELD_JOINTS == (
        "neck_yaw",
        "neck_pitch",
        "neck_roll",
        "ear_left_joint",
        "ear_right_joint",
    )
    assert C.ROBOT_HEIGHT == 1.15
    assert C.TRUNK_BODY in C.BODIES and C.BALL_BODY in C.BODIES and C.ROOT_BODY == C.BODIES[0]
    assert set(C.HAND_BODIES) <= set(C.BODIES)
