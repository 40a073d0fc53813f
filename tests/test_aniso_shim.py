"""The sphere-capsule shim: contact frames along the capsule axis, anisotropic friction, nothing else."""

from __future__ import annotations

import math
import sys

import mujoco
import mujoco.rollout
import numpy as np
import pytest
from mujoco.batch import Batch

from ballbot_lab.balance import aniso

CAPSULE_RADIUS = 0.03
SPHERE_RADIUS = 0.05
OVERLAP = 0.004
LOW_FRICTION, HIGH_FRICTION = 0.02, 1.0
# xyz Euler angles in degrees of a world-fixed capsule; the first leaves its axis on world z
ORIENTATIONS = [(0, 0, 0), (90, 0, 0), (0, 90, 0), (0, 90, 30), (35, -60, 110), (170, 20, -75)]
PLANE, SPHERE, CAPSULE = (
    int(t) for t in (mujoco.mjtGeom.mjGEOM_PLANE, mujoco.mjtGeom.mjGEOM_SPHERE, mujoco.mjtGeom.mjGEOM_CAPSULE)
)


@pytest.fixture(autouse=True)
def restore_shim():
    """Each test starts from the stock collider and leaves the process as it found it."""
    was_installed = aniso.installed()
    aniso.uninstall()
    yield
    if was_installed:
        aniso.install()
    else:
        aniso.uninstall()


def capsule_and_sphere(euler: tuple[float, float, float], offset: float = 0.2):
    """A world-fixed capsule and a free sphere pressed against its side, `offset` from its centre.

    Returns (model, data) with the contact computed.
    """
    euler_text = " ".join(map(str, euler))
    xml = f"""
    <mujoco>
      <compiler angle="degree" eulerseq="xyz"/>
      <option gravity="0 0 0"/>
      <worldbody>
        <geom name="capsule" type="capsule" size="{CAPSULE_RADIUS} 0.3" euler="{euler_text}"/>
        <body name="ball"><freejoint/><geom name="ball" type="sphere" size="{SPHERE_RADIUS}"/></body>
      </worldbody>
    </mujoco>"""
    m = mujoco.MjModel.from_xml_string(xml)
    d = mujoco.MjData(m)
    mujoco.mj_kinematics(m, d)
    frame = d.geom("capsule").xmat.reshape(3, 3)
    side = frame[:, 0]
    d.qpos[:3] = offset * frame[:, 2] + (CAPSULE_RADIUS + SPHERE_RADIUS - OVERLAP) * side
    mujoco.mj_forward(m, d)
    return m, d


def capsule_axis(m: mujoco.MjModel, d: mujoco.MjData, contact) -> np.ndarray:
    capsule = next(g for g in contact.geom if m.geom_type[g] == CAPSULE)
    return d.geom_xmat[capsule].reshape(3, 3)[:, 2]


def is_sphere_capsule(m: mujoco.MjModel, geoms: np.ndarray) -> bool:
    return {int(m.geom_type[g]) for g in geoms} == {SPHERE, CAPSULE}


def sphere_capsule(m: mujoco.MjModel, d: mujoco.MjData) -> list:
    return [c for c in d.contact if is_sphere_capsule(m, c.geom)]


def assert_orthonormal(frame: np.ndarray) -> None:
    rows = frame.reshape(3, 3)
    np.testing.assert_allclose(rows @ rows.T, np.eye(3), atol=1e-12)
    np.testing.assert_allclose(np.cross(rows[0], rows[1]), rows[2], atol=1e-12)


def frames_at(m: mujoco.MjModel, d: mujoco.MjData) -> np.ndarray:
    """Contact frames of d's current state, computed afresh."""
    mujoco.mj_forward(m, d)
    return d.contact.frame.copy()


def test_stock_frame_follows_world_axes_not_the_capsule():
    for euler in ORIENTATIONS:
        m, d = capsule_and_sphere(euler)
        (contact,) = sphere_capsule(m, d)
        normal, tangent = contact.frame[:3], contact.frame[3:6]
        # mju_makeFrame's fallback for a zero tangent: world y, or world z when the normal is near y
        fallback = np.array([0.0, 1.0, 0.0]) if abs(normal[1]) < 0.5 else np.array([0.0, 0.0, 1.0])
        expected = fallback - fallback.dot(normal) * normal
        np.testing.assert_allclose(tangent, expected / np.linalg.norm(expected), atol=1e-12)
        axis = capsule_axis(m, d, contact)
        # only a capsule lying along world y gets its axis as the first tangent
        assert (abs(tangent.dot(axis)) > 1 - 1e-6) == (abs(axis[1]) > 1 - 1e-6), euler


def test_shim_puts_first_tangent_on_capsule_axis_keeping_the_normal():
    for euler in ORIENTATIONS:
        m, d = capsule_and_sphere(euler)
        stock = frames_at(m, d)
        aniso.install()
        shimmed = frames_at(m, d)
        aniso.uninstall()
        (contact,) = sphere_capsule(m, d)
        assert abs(abs(shimmed[0, 3:6].dot(capsule_axis(m, d, contact))) - 1.0) < 1e-6, euler
        assert_orthonormal(shimmed[0])
        np.testing.assert_array_equal(shimmed[0, :3], stock[0, :3])


def test_shim_on_a_cap_uses_the_axis_projected_onto_the_contact_plane():
    m, d = capsule_and_sphere((35, -60, 110), offset=0.3 + 0.02)  # beyond the segment's end
    aniso.install()
    frame = frames_at(m, d)[0]
    (contact,) = sphere_capsule(m, d)
    axis, normal = capsule_axis(m, d, contact), frame[:3]
    assert abs(axis.dot(normal)) > 0.1  # a genuinely tilted normal, not the cylinder's side
    projected = axis - axis.dot(normal) * normal
    np.testing.assert_allclose(frame[3:6], projected / np.linalg.norm(projected), atol=1e-12)
    assert_orthonormal(frame)


def test_shim_on_the_pole_of_a_cap_keeps_the_stock_frame():
    m, d = capsule_and_sphere((35, -60, 110), offset=0.0)
    d.qpos[:3] = d.geom("capsule").xmat.reshape(3, 3)[:, 2] * (0.3 + CAPSULE_RADIUS + SPHERE_RADIUS - OVERLAP)
    stock = frames_at(m, d)
    aniso.install()
    np.testing.assert_array_equal(frames_at(m, d), stock)


def test_shim_follows_a_capsule_spinning_on_a_hinge():
    # the sphere sits on the hinge axis beside the capsule, so they touch at every hinge angle
    xml = f"""
    <mujoco>
      <option gravity="0 0 0" timestep="0.002"/>
      <worldbody>
        <geom name="ball" type="sphere" size="{SPHERE_RADIUS}"
              pos="{CAPSULE_RADIUS + SPHERE_RADIUS - OVERLAP} 0 0"/>
        <body name="rotor">
          <joint name="hinge" type="hinge" axis="1 0 0"/>
          <geom name="capsule" type="capsule" size="{CAPSULE_RADIUS} 0.2"/>
        </body>
      </worldbody>
      <actuator><velocity joint="hinge" kv="2"/></actuator>
    </mujoco>"""
    m = mujoco.MjModel.from_xml_string(xml)
    d = mujoco.MjData(m)
    d.ctrl[0] = 12.0
    aniso.install()
    states, shimmed, axes = [], [], []
    for _ in range(300):
        states.append(d.qpos.copy())
        mujoco.mj_step(m, d)  # contacts of the state before the step
        (contact,) = sphere_capsule(m, d)
        shimmed.append(contact.frame.copy())
        axes.append(capsule_axis(m, d, contact))
    assert d.qpos[0] > 2.0  # the capsule swept a good part of a turn
    aniso.uninstall()
    for qpos, frame, axis in zip(states, shimmed, axes):
        d.qpos[:] = qpos
        stock = frames_at(m, d)[0]
        assert abs(abs(frame[3:6].dot(axis)) - 1.0) < 1e-6
        assert_orthonormal(frame)
        np.testing.assert_array_equal(frame[:3], stock[:3])


def rail_and_puck(cone: str = "pyramidal", friction: str | None = None) -> mujoco.MjModel:
    """A sphere on x/y/z slides (it cannot roll) resting on a horizontal capsule 30 degrees off x."""
    friction = friction or f"{LOW_FRICTION} {HIGH_FRICTION} 0.005 0.0001 0.0001"
    axis = f"{math.cos(math.radians(30))} {math.sin(math.radians(30))} 0"
    xml = f"""
    <mujoco>
      <option timestep="0.002" cone="{cone}"/>
      <worldbody>
        <geom name="rail" type="capsule" size="{CAPSULE_RADIUS} 1" zaxis="{axis}"/>
        <body name="puck" pos="0 0 {CAPSULE_RADIUS + SPHERE_RADIUS - 0.001}">
          <joint name="x" type="slide" axis="1 0 0"/>
          <joint name="y" type="slide" axis="0 1 0"/>
          <joint name="z" type="slide" axis="0 0 1"/>
          <geom name="puck" type="sphere" size="{SPHERE_RADIUS}"/>
        </body>
      </worldbody>
      <contact><pair geom1="puck" geom2="rail" condim="3" friction="{friction}"/></contact>
      <actuator>
        <motor name="push_x" joint="x"/>
        <motor name="push_y" joint="y"/>
      </actuator>
    </mujoco>"""
    return mujoco.MjModel.from_xml_string(xml)


RAIL_AXIS = np.array([math.cos(math.radians(30)), math.sin(math.radians(30)), 0.0])
ACROSS_RAIL = np.array([-RAIL_AXIS[1], RAIL_AXIS[0], 0.0])


def push(m: mujoco.MjModel, direction: np.ndarray, steps: int = 150, weights: float = 0.3) -> np.ndarray:
    """Displacement of the puck after pushing it horizontally with `weights` times its weight."""
    d = mujoco.MjData(m)
    weight = m.body("puck").mass[0] * -m.opt.gravity[2]
    d.ctrl[:] = weights * weight * direction[:2]
    for _ in range(steps):
        mujoco.mj_step(m, d)
    return d.qpos[:3].copy()


def test_anisotropic_friction_slides_along_the_capsule_and_grips_across():
    m = rail_and_puck()
    aniso.install()
    along = push(m, RAIL_AXIS).dot(RAIL_AXIS)
    across = push(m, ACROSS_RAIL).dot(ACROSS_RAIL)
    # (0.3 - 0.02) g for 0.3 s is about 0.12 m; a gripping contact creeps by millimetres at most
    assert along > 0.08
    assert abs(across) < 0.05 * along
    aniso.uninstall()
    # the stock first tangent, world y, lies closer to the across direction: that push now slides
    assert push(m, ACROSS_RAIL).dot(ACROSS_RAIL) > 0.5 * along


OBLIQUE = (RAIL_AXIS + 2 * ACROSS_RAIL) / np.linalg.norm(RAIL_AXIS + 2 * ACROSS_RAIL)


def test_isotropic_elliptic_contact_does_not_see_the_frame():
    m = rail_and_puck(cone="elliptic", friction="0.5 0.5 0.005 0.0001 0.0001")
    stock = push(m, OBLIQUE, steps=100, weights=0.55)  # more than friction holds: it slides
    assert np.linalg.norm(stock[:2]) > 1e-3
    aniso.install()
    np.testing.assert_allclose(push(m, OBLIQUE, steps=100, weights=0.55), stock, atol=1e-9)


def test_isotropic_pyramidal_contact_feels_the_turned_pyramid():
    # the pyramid's edges follow the tangents, so its friction limit turns with the frame
    m = rail_and_puck(cone="pyramidal", friction="0.5 0.5 0.005 0.0001 0.0001")
    stock = push(m, OBLIQUE, steps=100, weights=0.55)
    aniso.install()
    assert np.linalg.norm(push(m, OBLIQUE, steps=100, weights=0.55) - stock) > 1e-3


def pushes(m: mujoco.MjModel, nsim: int) -> np.ndarray:
    """One push per simulation, turning from along the rail to across it."""
    weight = m.body("puck").mass[0] * -m.opt.gravity[2]
    angles = np.linspace(0.0, math.pi / 2, nsim)
    directions = np.cos(angles)[:, None] * RAIL_AXIS + np.sin(angles)[:, None] * ACROSS_RAIL
    return 0.3 * weight * directions[:, :2]


def step_each(m: mujoco.MjModel, ctrl: np.ndarray, steps: int) -> list[mujoco.MjData]:
    out = []
    for row in ctrl:
        d = mujoco.MjData(m)
        d.ctrl[:] = row
        for _ in range(steps):
            mujoco.mj_step(m, d)
        out.append(d)
    return out


def test_batch_and_rollout_threads_use_the_shim():
    m = rail_and_puck()
    nsim, steps = 4, 60
    ctrl = pushes(m, nsim)
    aniso.install()
    expected = step_each(m, ctrl, steps)

    batch = Batch(m, nsim=nsim, nthread=2, persistent=True)
    batch.ctrl[:] = ctrl
    batch.step(nstep=steps)
    for i, d in enumerate(expected):
        got = batch.get_data(i)
        assert got.ncon == d.ncon == 1
        np.testing.assert_array_equal(got.contact.frame, d.contact.frame)
        np.testing.assert_array_equal(got.qpos, d.qpos)
        assert abs(abs(got.contact.frame[0, 3:6].dot(RAIL_AXIS)) - 1.0) < 1e-6

    spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
    initial = np.empty(mujoco.mj_stateSize(m, spec))
    mujoco.mj_getState(m, mujoco.MjData(m), initial, spec)
    state, _ = mujoco.rollout.rollout(
        m,
        [mujoco.MjData(m), mujoco.MjData(m)],
        np.tile(initial, (nsim, 1)),
        np.repeat(ctrl[:, None, :], steps, axis=1),
    )
    qpos_at = slice(1, 1 + m.nq)  # FULLPHYSICS starts with time
    np.testing.assert_array_equal(state[:, -1, qpos_at], np.array([d.qpos for d in expected]))

    aniso.uninstall()
    stock = step_each(m, ctrl[:1], steps)[0]
    assert not np.array_equal(stock.qpos, expected[0].qpos)  # so the threads above did use the shim


def other_pairs() -> mujoco.MjModel:
    """Sphere-plane, capsule-plane, sphere-sphere and capsule-capsule contacts, plus one sphere-capsule."""
    r, c = SPHERE_RADIUS, CAPSULE_RADIUS
    xml = f"""
    <mujoco>
      <option timestep="0.002"/>
      <worldbody>
        <geom name="floor" type="plane" size="2 2 0.1" euler="4 0 0"/>
        <body pos="0 0 {r}"><freejoint/><geom type="sphere" size="{r}"/></body>
        <body pos="{2 * r - 0.002} 0.01 {r}"><freejoint/><geom type="sphere" size="{r}"/></body>
        <body pos="0.5 0 {c}" euler="0 90 20"><freejoint/><geom type="capsule" size="{c} 0.1"/></body>
        <body pos="0.5 0 {3 * c - 0.002}" euler="90 0 0">
          <freejoint/><geom type="capsule" size="{c} 0.1"/>
        </body>
        <body pos="-0.5 0 {c}" euler="0 90 45"><freejoint/><geom type="capsule" size="{c} 0.15"/></body>
        <body pos="-0.5 0 {2 * c + r - 0.002}"><freejoint/><geom name="top" type="sphere" size="{r}"/></body>
      </worldbody>
    </mujoco>"""
    return mujoco.MjModel.from_xml_string(xml)


CONTACT_FIELDS = (
    "dist",
    "pos",
    "frame",
    "includemargin",
    "friction",
    "solref",
    "solreffriction",
    "solimp",
    "dim",
    "geom",
    "exclude",
)


def test_other_pairs_have_identical_contacts_with_and_without_the_shim():
    m = other_pairs()
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    stock = {name: getattr(d.contact, name).copy() for name in CONTACT_FIELDS}
    aniso.install()
    mujoco.mj_forward(m, d)
    shimmed = {name: getattr(d.contact, name).copy() for name in CONTACT_FIELDS}
    types = {frozenset(int(m.geom_type[g]) for g in pair) for pair in stock["geom"]}
    expected = [{PLANE, SPHERE}, {PLANE, CAPSULE}, {SPHERE}, {CAPSULE}, {SPHERE, CAPSULE}]
    assert {frozenset(pair) for pair in expected} <= types
    touched = np.array([is_sphere_capsule(m, pair) for pair in stock["geom"]])
    assert touched.sum() == 1
    for name in CONTACT_FIELDS:
        if name == "frame":
            np.testing.assert_array_equal(shimmed[name][~touched], stock[name][~touched])
            np.testing.assert_array_equal(shimmed[name][touched, :3], stock[name][touched, :3])
            assert not np.allclose(shimmed[name][touched, 3:], stock[name][touched, 3:])
        else:
            np.testing.assert_array_equal(shimmed[name], stock[name], err_msg=name)


def test_scene_without_sphere_capsule_contacts_steps_bit_identically():
    m = other_pairs()
    m.geom_contype[m.geom("top").id] = m.geom_conaffinity[m.geom("top").id] = 0

    def trajectory() -> np.ndarray:
        d = mujoco.MjData(m)
        for _ in range(200):
            mujoco.mj_step(m, d)
        return d.qpos.copy()

    stock = trajectory()
    aniso.install()
    np.testing.assert_array_equal(trajectory(), stock)


def test_uninstall_restores_stock_behaviour():
    m, d = capsule_and_sphere((35, -60, 110))
    stock = frames_at(m, d)
    assert not aniso.installed()
    aniso.install()
    aniso.install()
    assert aniso.installed()
    assert not np.array_equal(frames_at(m, d), stock)
    aniso.uninstall()
    assert not aniso.installed()
    np.testing.assert_array_equal(frames_at(m, d), stock)
    aniso.uninstall()
    np.testing.assert_array_equal(frames_at(m, d), stock)


def test_install_without_the_compiled_module_says_how_to_fix_it(monkeypatch):
    monkeypatch.setitem(sys.modules, "ballbot_lab.balance._aniso", None)
    with pytest.raises(RuntimeError, match=r"pip install -e \."):
        aniso.install()
    assert not aniso.installed()


def test_install_refuses_a_mujoco_other_than_the_headers(monkeypatch):
    monkeypatch.setattr(mujoco, "mj_version", lambda: 4000099)
    with pytest.raises(RuntimeError, match="4000099"):
        aniso.install()
    assert not aniso.installed()
