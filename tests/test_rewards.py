"""Reward variants against values computed by hand from made-up force traces (thesis eqs. 3.1-3.10)."""

from __future__ import annotations

import numpy as np
import pytest

from ballbot_lab.core.errors import UserError
from ballbot_lab.core.spec import SimSpec
from ballbot_lab.falls.rewards import TERMS, reward_terms, total
from ballbot_lab.falls.spec import PolicySpec, RewardSpec
from ballbot_lab.falls.task import FallTask, scripted_reflex
from ballbot_lab.humanoid.damage import DamageAccumulator

W_B, W_J, W_M, W_V, SCALE = -0.005, -0.05, -0.00005, -0.005, 1e-5


def fold_trace(forces: list[list[float]], joint: list[list[float]], acc: list[list[float]]) -> DamageAccumulator:
    """One robot, two bodies (body 0 counted, body 1 the ball), F_z-only forces, one step per record."""
    a = DamageAccumulator(1, np.array([True, False]), np.array([2.0, 3.0]), dt=0.01)
    for t, (f, df, ac) in enumerate(zip(forces, joint, acc)):
        sensed = np.zeros((1, 1, 2, 3))
        sensed[0, 0, :, 2] = -np.array(f)  # the sensor reports minus the force on the body
        accel = np.zeros((1, 1, 2, 3))
        accel[0, 0, :, 2] = ac
        a.update(np.array([0]), np.array([t]), sensed, np.array(df, float)[None, None, :], accel, np.ones((1, 1), bool))
    return a


FORCES = [[0, 300], [100, 300], [400, 250], [300, 300], [50, 300], [200, 300], [10, 300]]
JOINT = [[0, 0], [1, 0], [1, 2], [4, 2], [4, 2], [0, 0], [0, 0]]
ACC = [[0, 0], [5, 0], [20, 0], [-10, 0], [0, 0], [1, 0], [0, 0]]


def stats(a: DamageAccumulator) -> dict:
    return dict(max_sc=a.max_sc, max_sy=a.max_sy, max_sm=a.max_sm, top_sc=a.top_sc, top_sy=a.top_sy)


def test_accumulator_statistics_by_hand():
    a = fold_trace(FORCES, JOINT, ACC)
    sc = [f[0] ** 2 for f in FORCES]  # the ball (body 1) is not counted
    sy = [0, 1, 4, 9, 0, 16 + 4, 0]  # (df(t) - df(t-1))^2 summed over joints, 0 at t = 0
    sm = [(2.0 * ac[0]) ** 2 for ac in ACC]
    assert a.max_sc[0] == max(sc) == 160000
    assert a.max_sy[0] == max(sy) == 20
    assert a.max_sm[0] == max(sm) == 1600
    assert list(a.top_sc[0]) == sorted(sc, reverse=True)[:5]
    assert list(a.top_sy[0]) == sorted(sy, reverse=True)[:5]
    assert a.max_fz[0] == 400 and a.max_fz_step[0] == 2 and a.max_fz_body[0] == 0
    assert a.body_max_fz[0, 1] == 300  # the ball's force is kept apart
    assert a.impact_step[0] == 1


@pytest.mark.parametrize(
    "variant, expected",
    [
        ("baseline", {"r_eb": W_B * 160000, "r_ej": W_J * 20, "r_em": 0.0}),
        ("momentum", {"r_eb": W_B * 160000, "r_ej": W_J * 20, "r_em": W_M * 1600}),
        (
            "mean",
            {
                "r_eb": W_B * np.mean([160000, 90000, 40000, 10000, 2500]),
                "r_ej": W_J * np.mean([20, 9, 4, 1, 0]),
                "r_em": 0.0,
            },
        ),
    ],
)
def test_end_rewards_by_hand(variant, expected):
    a = fold_trace(FORCES, JOINT, ACC)
    speed = np.array([2.0])
    end = reward_terms(RewardSpec(variant=variant), joint_speed=speed, done=np.array([True]), **stats(a))
    assert end["r_m"][0] == pytest.approx(SCALE * W_V * 2.0)
    for name, value in expected.items():
        assert end[name][0] == pytest.approx(SCALE * value)
    mid = reward_terms(RewardSpec(variant=variant), joint_speed=speed, done=np.array([False]), **stats(a))
    assert mid["r_eb"][0] == mid["r_ej"][0] == mid["r_em"][0] == 0.0  # end terms only at the end
    assert total(end)[0] == pytest.approx(sum(end[t][0] for t in TERMS))


def test_dense_gives_running_maxima_every_step_and_no_velocity_term():
    spec = RewardSpec(variant="dense")
    running = []
    for t in range(1, len(FORCES) + 1):
        a = fold_trace(FORCES[:t], JOINT[:t], ACC[:t])
        terms = reward_terms(spec, joint_speed=np.array([3.0]), done=np.array([False]), **stats(a))
        assert terms["r_m"][0] == 0.0
        running.append(terms["r_eb"][0])
    expected = SCALE * W_B * np.maximum.accumulate([f[0] ** 2 for f in FORCES])
    np.testing.assert_allclose(running, expected)


@pytest.mark.parametrize("variant", ["baseline", "momentum", "mean", "dense"])
def test_task_reward_is_the_sum_of_its_terms_every_step(variant):
    spec = PolicySpec(reward=RewardSpec(variant=variant), sim=SimSpec(sim_hz=200.0, control_hz=25.0))
    task = FallTask(spec, 4, nthread=1, seed=1)
    task.reset()
    rng = np.random.default_rng(0)
    saw_end = False
    for _ in range(task.max_control_steps):
        result = task.step(rng.uniform(-1, 1, (4, 14)))
        np.testing.assert_array_equal(result.reward, total(result.terms))
        assert np.isfinite(result.reward).all()
        saw_end |= result.done.any()
        if result.done.all():
            break
    assert saw_end


def test_zero_actions_are_the_free_fall_and_the_reflex_helps():
    from ballbot_lab.humanoid.engine import FallEngine

    spec = PolicySpec(sim=SimSpec(sim_hz=200.0, control_hz=12.5))
    task = FallTask(spec, 6, nthread=1)
    rng = np.random.default_rng(4)
    states = [task.draw_state(rng, "along") for _ in range(6)]

    def run(policy):
        task.reset(states=states)
        active = np.arange(6)
        while len(active):
            active = active[~task.step(policy(task.observe(active)), active).done]
        return task.acc.max_fz.copy()

    zero = run(lambda obs: np.zeros((len(obs), 14)))
    engine = FallEngine(task.fm, 6, nthread=1)
    q = np.array([s[0] for s in states])
    ctrl = np.zeros((6, task.fm.model.nu))
    ctrl[:, task.fm.arm_actuator_ids] = q[:, task.fm.arm_qpos_adr]
    engine.reset(q, np.array([s[1] for s in states]), ctrl)
    engine.run(spec.sim.max_steps, spec.ground)
    np.testing.assert_array_equal(zero, engine.acc.max_fz)
    reflex = run(lambda obs: scripted_reflex(task, obs, spec.reflex_shoulder))
    assert reflex.mean() < zero.mean()


def test_the_base_frame_observation_rotates_the_linear_velocity_only():
    import mujoco

    from ballbot_lab.falls.spec import ObservationSpec

    world = FallTask(PolicySpec(), 3, nthread=1, seed=2)
    base = FallTask(PolicySpec(observation=ObservationSpec(frame="base")), 3, nthread=1, seed=2)
    for task in (world, base):
        task.reset()
        for _ in range(6):  # falling and tilted: the trunk's frame is not the world's
            task.step(np.full((3, 14), 0.3))
    ow, ob = world.observe(), base.observe()
    lin = slice(28 + 4, 28 + 7)
    np.testing.assert_array_equal(np.delete(ow, np.r_[lin], axis=1), np.delete(ob, np.r_[lin], axis=1))
    for i in range(3):
        quat, conj, rotated = ow[i, 28:32], np.zeros(4), np.zeros(3)
        mujoco.mju_negQuat(conj, quat)
        mujoco.mju_rotVecQuat(rotated, ow[i, lin], conj)
        np.testing.assert_allclose(ob[i, lin], rotated, rtol=0, atol=1e-12)
        assert np.linalg.norm(ob[i, lin]) == pytest.approx(np.linalg.norm(ow[i, lin]))
    assert np.abs(ob[:, lin] - ow[:, lin]).max() > 1e-3  # the frames differ here
    with pytest.raises(UserError, match=r"observation.frame = 'trunk': choose one of world, base"):
        PolicySpec(observation=ObservationSpec(frame="trunk")).validate()
