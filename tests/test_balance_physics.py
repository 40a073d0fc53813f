"""The chapter 5 ballbots' physics layer (ballbot_lab.balance.physics): accessors checked against an
independent MjData read, actuation and failure reports (real MuJoCo, a few simulator steps)."""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest

from ballbot_lab.balance.physics import BalancePhysics
from ballbot_lab.balance.spec import BalanceSimSpec

TIMESTEP = BalanceSimSpec().timestep


@pytest.mark.parametrize("paradigm", ["planar", "aniso_capsules"])
def test_tilted_state_tilts_the_trunk_about_the_ball_centre(paradigm):
    physics = BalancePhysics(paradigm, 3, timestep=TIMESTEP, nthread=1)
    states = [physics.tilted_state(0.0), physics.tilted_state(5.0, 90.0), physics.tilted_state(5.0, 90.0, 20.0)]
    physics.set_state(np.arange(3), states)
    np.testing.assert_allclose(physics.tilt_deg(), [0.0, 5.0, 5.0], atol=1e-6)
    # the top leans towards +y: gravity, seen from the trunk, leans towards +y
    theta = math.radians(5.0)
    np.testing.assert_allclose(physics.gravity()[1], [0.0, math.sin(theta), -math.cos(theta)], atol=1e-6)
    np.testing.assert_allclose(physics.ball_position(), np.tile(physics.ball_position()[0], (3, 1)), atol=1e-9)
    np.testing.assert_allclose(physics.yaw()[1:], physics.yaw()[0], atol=1e-9)  # a pure tilt keeps the heading
    assert np.all(physics.trunk_velocity()[0][:2] == 0.0)  # at rest
    omega, _ = physics.trunk_velocity([2])
    np.testing.assert_allclose(omega[0], [-math.radians(20.0), 0.0, 0.0], atol=1e-9)  # about -x tilts towards +y


def test_trunk_velocities_match_mujoco_object_velocity():
    physics = BalancePhysics("planar", 2, timestep=TIMESTEP, nthread=1)
    physics.set_state(np.arange(2), [physics.tilted_state(3.0, 40.0, 10.0), physics.tilted_state(6.0, 250.0, 25.0)])
    physics.apply(np.array([[1.0, -2.0, 0.5], [0.0, 3.0, -1.0]]))
    assert physics.step(5) == [None, None]
    omega, v = physics.trunk_velocity()
    omega_local, v_local = physics.trunk_velocity_local()
    m, trunk = physics.model, physics.bm.trunk_body
    for i in range(2):
        d = physics.batch.get_data(i)
        mujoco.mj_forward(m, d)
        world = np.zeros(6)
        mujoco.mj_objectVelocity(m, d, mujoco.mjtObj.mjOBJ_BODY, trunk, world, 0)  # at the centre of mass
        rot = d.xmat[trunk].reshape(3, 3)
        np.testing.assert_allclose(omega[i], world[:3], atol=1e-10)
        np.testing.assert_allclose(v[i], world[3:], atol=1e-10)
        np.testing.assert_allclose(omega_local[i], rot.T @ world[:3], atol=1e-10)
        np.testing.assert_allclose(v_local[i], rot.T @ world[3:], atol=1e-10)


def test_apply_holds_the_velocities_on_the_given_robots_only():
    physics = BalancePhysics("planar", 3, timestep=TIMESTEP, nthread=1)
    physics.set_state(np.arange(3), [physics.tilted_state(0.0)] * 3)
    physics.apply(np.array([[2.0, -1.0, 0.5]]), np.array([1]))
    np.testing.assert_array_equal(physics.commanded(), [[0.0] * 3, [2.0, -1.0, 0.5], [0.0] * 3])
    physics.step(4)
    measured = physics.actuator_velocity()
    assert np.all(np.sign(measured[1]) == np.sign([2.0, -1.0, 0.5]))  # spinning up towards the command
    # the others, commanded zero, stay as they were (at rest up to the settling of the rest pose)
    assert np.array_equal(measured[0], measured[2]) and np.abs(measured[0]).max() < 1e-6


def test_step_says_why_a_simulation_failed_and_set_state_clears_it():
    physics = BalancePhysics("planar", 3, timestep=TIMESTEP, nthread=1)
    physics.set_state(np.arange(3), [physics.tilted_state(1.0)] * 3)
    physics.batch.bind("qvel")[1, 0] = np.nan
    failed = physics.step(4)
    assert failed[0] is None and failed[2] is None and "BADQVEL" in str(failed[1])
    assert np.isfinite(physics.qpos([0, 2])).all()
    physics.set_state(np.array([1]), [physics.tilted_state(1.0)])
    assert physics.step(4) == [None, None, None]
    assert physics.step(4, np.array([2])) == [None]
