"""Physics of the batched free-fall engine: determinism, force bookkeeping, plausible impacts, energy."""

from __future__ import annotations

import copy
import math

import mujoco
import numpy as np
import pytest

from ballbot_lab.falls.freefall_job import initial_states, simulate
from ballbot_lab.falls.spec import FreeFallSpec
from ballbot_lab.humanoid import constants as C
from ballbot_lab.humanoid.engine import FallEngine
from ballbot_lab.humanoid.model import load_fall_model
from ballbot_lab.humanoid.spec import PhysicsSpec

G = 9.81
MASS = 30.0


def physics_at(hz: float) -> PhysicsSpec:
    """The default contact at `hz`, its time constant raised to 2 timesteps where MuJoCo would."""
    return PhysicsSpec(hz=hz, contact_timeconst=max(PhysicsSpec().contact_timeconst, 2.0 / hz))


def spec_at(hz: float, episodes: int = 6, **kw) -> FreeFallSpec:
    return FreeFallSpec(episodes=episodes, physics=physics_at(hz), **kw)


def floor_contacts_world(m: mujoco.MjModel, d: mujoco.MjData, floor: int) -> dict[int, np.ndarray]:
    """Force on each robot body from the floor, summed over its floor contacts (mj_contactForce)."""
    out: dict[int, np.ndarray] = {}
    f = np.zeros(6)
    for i in range(d.ncon):
        c = d.contact[i]
        if floor not in (c.geom1, c.geom2):
            continue
        mujoco.mj_contactForce(m, d, i, f)
        world = c.frame.reshape(3, 3).T @ f[:3]  # force of geom1 on geom2, world frame
        other = c.geom2 if c.geom1 == floor else c.geom1
        sign = 1.0 if c.geom1 == floor else -1.0
        body = m.geom_bodyid[other]
        out[body] = out.get(body, np.zeros(3)) + sign * world
    return out


def fall_in_mjdata(hz: float, seed: int = 0):
    """Step one fall with plain MjData; yield (model, data, fm) after every step."""
    spec = spec_at(hz, episodes=1, seed=seed)
    fm = load_fall_model(spec.physics)
    qpos, qvel, ctrl = initial_states(spec, range(1))
    m = fm.model
    d = mujoco.MjData(m)
    d.qpos[:], d.qvel[:], d.ctrl[:] = qpos[0], qvel[0], ctrl[0]
    mujoco.mj_forward(m, d)
    for _ in range(spec.physics.max_steps(spec.sim)):
        mujoco.mj_step(m, d)
        mujoco.mj_forward(m, d)  # sensors and contacts of the new state
        yield m, d, fm


def test_same_seed_bit_identical_any_thread_count():
    spec = spec_at(200.0, episodes=4, seed=7)
    a_rows, a_trace, _ = simulate(spec, nthread=1)
    b_rows, b_trace, _ = simulate(spec, nthread=2)
    assert a_rows == b_rows
    assert np.array_equal(a_trace, b_trace)
    c_rows, _, _ = simulate(spec_at(200.0, episodes=4, seed=8), nthread=1)
    assert [r.max_fz for r in c_rows] != [r.max_fz for r in a_rows]


def test_contact_sensor_equals_contact_force_sum_on_a_sample_state():
    best = None
    for m, d, fm in fall_in_mjdata(200.0):
        manual = floor_contacts_world(m, d, m.geom(C.FLOOR_GEOM).id)
        non_ball = [b for b in manual if b != m.body(C.BALL_BODY).id]
        if non_ball:
            body = max(non_ball, key=lambda b: np.linalg.norm(manual[b]))
            if best is None or np.linalg.norm(manual[body]) > best[0]:
                best = (
                    np.linalg.norm(manual[body]),
                    body,
                    manual[body].copy(),
                    -d.sensordata[fm.force_slice].reshape(fm.nbody, 3)[list(fm.body_ids).index(body)].copy(),
                )
    assert best is not None, "the robot never touched the floor with anything but the ball"
    norm, _, manual, sensed = best
    assert norm > 100.0
    np.testing.assert_allclose(sensed, manual, rtol=1e-9, atol=1e-6)


@pytest.mark.parametrize("hz", [50.0, 200.0])
def test_per_body_forces_add_up_to_total_floor_reaction_every_step(hz):
    measured = set()
    for m, d, fm in fall_in_mjdata(hz):
        manual = floor_contacts_world(m, d, m.geom(C.FLOOR_GEOM).id)
        assert set(manual) <= set(fm.body_ids), "a body touched the floor without a contact sensor"
        total_manual = sum(manual.values(), np.zeros(3))
        total_sensed = -d.sensordata[fm.force_slice].reshape(fm.nbody, 3).sum(axis=0)
        np.testing.assert_allclose(total_sensed, total_manual, rtol=1e-9, atol=1e-6)
        measured |= set(manual)
    assert len(measured) >= 3  # ball plus at least two body parts hit the floor


def test_ball_carries_the_weight_at_rest():
    fm = load_fall_model(physics_at(200.0))
    m = fm.model
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    for _ in range(20):
        mujoco.mj_step(m, d)
    mujoco.mj_forward(m, d)
    force = -d.sensordata[fm.force_slice].reshape(fm.nbody, 3)
    assert force[fm.ball_index, 2] == pytest.approx(MASS * G, rel=0.02)
    assert np.abs(np.delete(force, fm.ball_index, axis=0)).max() == 0.0


@pytest.mark.parametrize("hz", [50.0, 200.0])
def test_time_of_impact_and_peak_force_are_physically_plausible(hz):
    """Bounds, derived:
    - impact time: an inverted pendulum tipping from theta0 reaches the floor after about
      tau * ln(4 / theta0) + (the final swing) with tau = sqrt(I / (m g l)). For a 1.15 m body with
      l ~ 0.5 m and I ~ m l^2 * 1.3, tau ~ 0.26 s; theta0 in [2, 5] deg gives 0.6-1.0 s. We accept
      [0.3, 2.0] s (the tilt rate shortens it; arms and ball rolling lengthen it).
    - peak F_z: above the weight of the lightest touching part (positive) and below
      2 m v_max / dt + m g, since a step's floor impulse cannot exceed twice the robot's momentum;
      v_max <= sqrt(2 g h_com) for a centre of mass starting at h_com <= 0.6 m.
    """
    spec = spec_at(hz, episodes=6)
    rows, _, _ = simulate(spec)
    dt = 1.0 / hz
    v_max = math.sqrt(2 * G * 0.6)
    bound = 2 * MASS * v_max / dt + MASS * G
    for r in rows:
        assert not r.flagged
        assert r.impact_time is not None and 0.3 <= r.impact_time <= 2.0
        assert r.impact_time <= r.max_fz_time
        assert 50.0 < r.max_fz < bound
        assert r.max_fz <= r.max_force_norm + 1e-9
        assert r.max_fz_body != C.BALL_BODY  # the ball is left out of the damage metric by default
        assert r.ball_max_fz > 0.9 * MASS * G  # ...but its force is kept
    assert any(r.on_ground for r in rows)


def test_count_ball_includes_the_ball():
    rows, _, _ = simulate(spec_at(50.0, episodes=2, count_ball=True))
    no_ball, _, _ = simulate(spec_at(50.0, episodes=2))
    for a, b in zip(rows, no_ball):
        assert a.max_fz >= b.max_fz
        assert a.max_fz >= a.ball_max_fz


def test_mechanical_energy_never_grows_during_the_fall():
    fm = load_fall_model(physics_at(200.0))
    m = copy.copy(fm.model)
    m.opt.enableflags |= mujoco.mjtEnableBit.mjENBL_ENERGY
    spec = spec_at(200.0, episodes=1)
    qpos, qvel, ctrl = initial_states(spec, range(1))
    d = mujoco.MjData(m)
    d.qpos[:], d.qvel[:], d.ctrl[:] = qpos[0], qvel[0], ctrl[0]
    mujoco.mj_forward(m, d)
    e0 = d.energy.sum()
    worst = -np.inf
    for _ in range(spec.physics.max_steps(spec.sim)):
        mujoco.mj_step(m, d)
        worst = max(worst, d.energy.sum() - e0)
    # held arms and soft contacts only dissipate; allow 1% of the potential energy for integration
    assert worst < 0.01 * MASS * G * 0.5


def test_engine_matches_a_plain_mjdata_loop():
    spec = spec_at(200.0, episodes=1, seed=3)
    fm = load_fall_model(spec.physics)
    engine = FallEngine(fm, 1, nthread=1)
    engine.reset(*initial_states(spec, range(1)))
    engine.run(spec.physics.max_steps(spec.sim), spec.ground)
    peak = 0.0
    for step, (_, d, _) in enumerate(fall_in_mjdata(200.0, seed=3)):
        if step >= engine.steps_run - 1:
            break
        fz = -d.sensordata[fm.force_slice].reshape(fm.nbody, 3)[:, 2]
        fz[fm.ball_index] = -np.inf
        peak = max(peak, fz.max())
    assert engine.acc.max_fz[0] == pytest.approx(peak, rel=1e-12)


def test_a_blown_up_episode_is_flagged_and_the_others_finish(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # MuJoCo appends its warnings to MUJOCO_LOG.TXT in the working directory
    spec = spec_at(200.0, episodes=3)
    fm = load_fall_model(spec.physics)
    qpos, qvel, ctrl = initial_states(spec, range(3))
    qvel[1, fm.root_dof_adr] = 1e12  # a physically absurd push: MuJoCo warns about this robot
    engine = FallEngine(fm, 3, nthread=1)
    engine.reset(qpos, qvel, ctrl)
    outcomes = engine.run(spec.physics.max_steps(spec.sim), spec.ground)
    assert outcomes[1].flagged and "warning" in outcomes[1].flag_reason.lower()
    assert not outcomes[0].flagged and not outcomes[2].flagged
    assert outcomes[0].steps > 100 and outcomes[2].steps > 100
