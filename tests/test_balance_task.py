"""The chapter 5 balancing task, its rsl-rl and gymnasium wrappers and the LQR baseline (real MuJoCo)."""

from __future__ import annotations

import dataclasses
import math
import warnings

import gymnasium
import mujoco
import numpy as np
import pytest
import torch
from gymnasium.utils.env_checker import check_env
from tensordict import TensorDict

import ballbot_lab
from ballbot_lab.balance.lqr import ACTION_MARGIN, lqr_controller, lqr_design
from ballbot_lab.balance.model import FLOOR_GEOM
from ballbot_lab.balance.spec import BalanceInit, BalancePPOSpec, BalanceSimSpec, BalanceSpec
from ballbot_lab.balance.task import (
    ACT_DIM,
    OBS_DIM,
    OBS_SLICES,
    TERMS,
    BalanceTask,
    reward_terms,
    run_balance_episodes,
)
from ballbot_lab.balance.vecenv import BalanceVecEnv
from ballbot_lab.core.seeding import episode_seed

PLANAR = BalanceSpec(paradigm="planar")


def short(spec: BalanceSpec, episode_s: float) -> BalanceSpec:
    return dataclasses.replace(spec, sim=BalanceSimSpec(episode_s=episode_s))


def zero_policy(obs: np.ndarray) -> np.ndarray:
    return np.zeros((len(obs), ACT_DIM))


# ---------------------------------------------------------------------- rewards
def test_reward_terms_match_hand_computed_values():
    terms = reward_terms(
        PLANAR,
        gravity=np.array([[0.1, 0.2, -0.97]]),
        action=np.array([[0.5, -0.5, 0.0]]),
        prev_action=np.zeros((1, 3)),
        v_xy=np.array([[0.3, 0.4]]),
        yaw_rate=np.array([0.5]),
        commands=np.zeros((1, 3)),
    )
    expected = {
        "r_o": -5.0 * 0.05 + 1.0,
        "r_a": -0.01 * 0.5,
        "r_l": -0.1 * 0.5,
        "r_vl": math.exp(-0.25 / 0.05),
        "r_va": math.exp(-0.25 / 0.25),
        "r_v": 0.0,  # the speed penalty is off by default (w_v = 0)
    }
    assert set(terms) == set(TERMS)
    for name, value in expected.items():
        assert terms[name][0] == pytest.approx(value, rel=1e-12), name


def test_speed_penalty_is_w_v_times_the_squared_speed_error():
    spec = dataclasses.replace(PLANAR, reward=dataclasses.replace(PLANAR.reward, w_v=-2.0))
    state = {
        "gravity": np.tile([0.0, 0.0, -1.0], (2, 1)),
        "action": np.zeros((2, 3)),
        "prev_action": np.zeros((2, 3)),
        "v_xy": np.array([[0.3, 0.4], [0.1, -0.2]]),
        "yaw_rate": np.zeros(2),
        "commands": np.array([[0.0, 0.0, 0.0], [0.1, -0.2, 0.0]]),
    }
    terms = reward_terms(spec, **state)
    assert terms["r_v"][0] == pytest.approx(-2.0 * 0.25, rel=1e-12)
    assert terms["r_v"][1] == 0.0  # tracking the command exactly costs nothing
    # the thesis' terms do not depend on w_v
    plain = reward_terms(PLANAR, **state)
    assert all(np.array_equal(terms[t], plain[t]) for t in TERMS if t != "r_v")
    assert np.all(plain["r_v"] == 0.0)


def test_step_reward_includes_the_speed_penalty():
    spec = dataclasses.replace(PLANAR, reward=dataclasses.replace(PLANAR.reward, w_v=-1.5))
    task = BalanceTask(spec, 2, nthread=1, seed=3)
    task.reset_to(np.arange(2), [task.physics.tilted_state(3.0, 0.0, 5.0), task.physics.tilted_state(0.0)])
    result = None
    for _ in range(5):
        result = task.step(np.full((2, 3), 0.3))
    _, v = task.physics.trunk_velocity()
    assert result.terms["r_v"] == pytest.approx(-1.5 * (v[:, 0] ** 2 + v[:, 1] ** 2), rel=1e-12)
    assert result.terms["r_v"][0] < 0
    assert np.array_equal(result.reward, sum(result.terms[t] for t in TERMS))


def test_tracking_terms_peak_at_zero_velocity_and_fall_with_speed():
    speeds = np.array([0.0, 0.1, 0.3, 1.0, 3.0])
    n = len(speeds)
    terms = reward_terms(
        PLANAR,
        gravity=np.tile([0.0, 0.0, -1.0], (n, 1)),
        action=np.zeros((n, 3)),
        prev_action=np.zeros((n, 3)),
        v_xy=np.stack([speeds, 0 * speeds], axis=1),
        yaw_rate=speeds,
        commands=np.zeros((n, 3)),
    )
    for name in ("r_vl", "r_va"):
        assert terms[name][0] == 1.0
        assert np.all(np.diff(terms[name]) < 0) and terms[name][-1] < 1e-6
    assert np.all(terms["r_o"] == 1.0) and np.all(terms["r_a"] == 0.0) and np.all(terms["r_l"] == 0.0)


def test_step_reward_is_the_sum_of_its_terms_and_terms_follow_the_state():
    task = BalanceTask(PLANAR, 3, nthread=1, seed=4)
    task.reset_to(
        np.arange(3),
        [
            task.physics.tilted_state(5.0, 30.0, 10.0),
            task.physics.tilted_state(2.0, 200.0, 0.0),
            task.physics.tilted_state(0.0),
        ],
    )
    rng = np.random.default_rng(0)
    prev = np.zeros((3, 3))
    for _ in range(5):
        action = rng.uniform(-0.5, 0.5, (3, 3))
        result = task.step(action)
        assert np.array_equal(result.reward, sum(result.terms[t] for t in TERMS))
        # the terms recomputed by hand from an independent read of the state (MjData + mj_forward)
        for i in range(3):
            m, d = task.physics.model, task.physics.batch.get_data(i)
            mujoco.mj_forward(m, d)
            g = -d.xmat[task.physics.bm.trunk_body].reshape(3, 3)[2]
            vel = np.zeros(6)
            mujoco.mj_objectVelocity(m, d, mujoco.mjtObj.mjOBJ_BODY, task.physics.bm.trunk_body, vel, 0)
            hand = {
                "r_o": -5.0 * (g[0] ** 2 + g[1] ** 2) + 1.0,
                "r_a": -0.01 * np.sum(action[i] ** 2),
                "r_l": -0.1 * np.sum((prev[i] - action[i]) ** 2),
                "r_vl": math.exp(-(vel[3] ** 2 + vel[4] ** 2) / 0.05),
                "r_va": math.exp(-(vel[2] ** 2) / 0.25),
            }
            for name, value in hand.items():
                assert result.terms[name][i] == pytest.approx(value, rel=1e-9, abs=1e-12), name
        prev = action
        assert not result.done.any()


# ---------------------------------------------------------------------- observation and resets
def test_observation_layout():
    task = BalanceTask(PLANAR, 2, nthread=1)
    theta = math.radians(4.0)
    task.reset_to(np.arange(2), [task.physics.tilted_state(0.0), task.physics.tilted_state(4.0, heading_deg=0.0)])
    obs = task.observe()
    assert obs.shape == (2, OBS_DIM) and obs.dtype == np.float64
    np.testing.assert_allclose(obs[0, OBS_SLICES["gravity"]], [0.0, 0.0, -1.0], atol=1e-6)
    # the top tilted towards +x: gravity, seen from the trunk, leans towards +x
    np.testing.assert_allclose(obs[1, OBS_SLICES["gravity"]], [math.sin(theta), 0.0, -math.cos(theta)], atol=1e-6)
    assert task.physics.tilt_deg()[1] == pytest.approx(4.0, abs=1e-6)
    assert np.all(obs[:, 3:] == 0.0)  # at rest, no commands, no previous action

    action = np.array([[0.2, -0.1, 0.05], [0.0, 0.3, 0.0]])
    result = task.step(action)
    obs = result.obs
    np.testing.assert_array_equal(obs[:, OBS_SLICES["prev_action"]], action)
    np.testing.assert_array_equal(obs[:, OBS_SLICES["commands"]], 0.0)
    np.testing.assert_allclose(
        obs[:, OBS_SLICES["actuator_velocity"]],
        task.physics.actuator_velocity() / task.physics.action_limit,
        rtol=1e-12,
    )
    probe = task.probe()
    np.testing.assert_allclose(probe["commanded"], action * task.physics.action_limit)
    np.testing.assert_allclose(probe["gravity"], obs[:, :3])
    omega, v = task.physics.trunk_velocity()
    rot = task.physics.trunk_rotation()
    np.testing.assert_allclose(obs[:, OBS_SLICES["trunk_velocity"]], np.einsum("nji,nj->ni", rot, v), atol=1e-12)
    np.testing.assert_allclose(
        np.linalg.norm(obs[:, OBS_SLICES["trunk_velocity"]], axis=1), np.linalg.norm(v, axis=1), rtol=1e-9
    )


def yawed(
    model: mujoco.MjModel, state: tuple[np.ndarray, np.ndarray], centre: np.ndarray, yaw_deg: float
) -> tuple[np.ndarray, np.ndarray]:
    """`state` turned rigidly by `yaw_deg` about the vertical through `centre` (free joints only)."""
    qpos, qvel = state[0].copy(), state[1].copy()
    quat_z = np.zeros(4)
    mujoco.mju_axisAngle2Quat(quat_z, np.array([0.0, 0.0, 1.0]), math.radians(yaw_deg))
    rot_z = np.zeros(9)
    mujoco.mju_quat2Mat(rot_z, quat_z)
    rot_z = rot_z.reshape(3, 3)
    for j in np.flatnonzero(model.jnt_type == mujoco.mjtJoint.mjJNT_FREE):
        a, d = model.jnt_qposadr[j], model.jnt_dofadr[j]
        qpos[a : a + 3] = centre + rot_z @ (qpos[a : a + 3] - centre)
        quat = np.zeros(4)
        mujoco.mju_mulQuat(quat, quat_z, qpos[a + 3 : a + 7].copy())
        qpos[a + 3 : a + 7] = quat
        qvel[d : d + 3] = rot_z @ qvel[d : d + 3]  # linear: world frame; angular: body frame, unchanged
    return qpos, qvel


@pytest.mark.parametrize("paradigm", ["planar", "aniso_capsules", "planar_fixed"])
def test_observation_does_not_depend_on_heading(paradigm):
    # The actuators act in the trunk frame, so what the policy sees must not change when the whole
    # robot is turned about the vertical: a world-frame velocity would (the heading is unobserved).
    task = BalanceTask(BalanceSpec(paradigm=paradigm), 2, nthread=1)
    state = task.physics.tilted_state(3.0, heading_deg=30.0, rate_deg_s=5.0)
    task.reset_to(np.arange(2), [state, yawed(task.physics.model, state, task.physics.ball_position()[0].copy(), 90.0)])
    obs = task.observe()
    assert np.linalg.norm(obs[0, OBS_SLICES["trunk_velocity"]]) > 1e-3  # it is moving
    np.testing.assert_allclose(obs[1], obs[0], atol=1e-9)
    after = task.step(np.array([[0.1, -0.2, 0.05]] * 2)).obs
    np.testing.assert_allclose(after[1], after[0], atol=1e-6)
    _, v = task.physics.trunk_velocity()
    assert not np.allclose(v[1], v[0], atol=1e-3)  # while the world-frame velocities differ


@pytest.mark.parametrize("paradigm", ["planar", "sphere_rollers", "aniso_capsules", "ideal_omni", "planar_fixed"])
def test_reset_state_is_physically_consistent(paradigm):
    spec = BalanceSpec(paradigm=paradigm)
    task = BalanceTask(spec, 3, nthread=1)
    task.reset_to(
        np.arange(3),
        [
            task.physics.tilted_state(0.0),
            task.physics.tilted_state(3.0, 40.0, 5.0),
            task.physics.tilted_state(10.0, 250.0, 20.0),
        ],
    )
    ball_before = task.physics.ball_position().copy()
    result = task.step(np.zeros((3, ACT_DIM)))
    assert not result.flagged.any()
    m = task.physics.model
    floor = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, FLOOR_GEOM)
    weight = m.body_subtreemass[0] * -m.opt.gravity[2]
    force = np.zeros(6)
    for i in range(3):
        d = task.physics.batch.get_data(i)
        mujoco.mj_forward(m, d)
        normals = []
        for c in range(d.ncon):
            mujoco.mj_contactForce(m, d, c, force)
            normals.append((force[0], floor in (d.contact[c].geom1, d.contact[c].geom2)))
        on_floor = sum(f for f, is_floor in normals if is_floor)
        # the floor carries the robot (less while it tips over), no contact pushes thousands of newtons
        assert 0.8 * weight < on_floor < 1.2 * weight, (i, on_floor, weight)
        assert max(f for f, _ in normals) < 1.5 * weight
    # the ball stayed on the spot (it rolls with the tilt rate: 20 deg/s x 0.115 m x 0.02 s < 1 mm)
    assert np.abs(task.physics.ball_position() - ball_before).max() < 2e-3


def test_drawn_starts_follow_the_init_spec_and_the_seed():
    spec = dataclasses.replace(PLANAR, init=BalanceInit(tilt_max_deg=6.0, rate_max_deg_s=5.0))
    a, b, c = (BalanceTask(spec, 8, nthread=1, seed=s) for s in (1, 1, 2))
    assert np.array_equal(a.physics.qpos(), b.physics.qpos())
    assert np.array_equal(a.physics.batch.bind("qvel"), b.physics.batch.bind("qvel"))
    assert not np.array_equal(a.physics.qpos(), c.physics.qpos())
    tilts = a.physics.tilt_deg()
    assert np.all(tilts <= 6.0 + 1e-9) and len(np.unique(tilts.round(6))) == 8
    # evaluation starts: episode e from its own seed
    states = [a.draw_state(np.random.default_rng(episode_seed(spec.eval.seed, e))) for e in range(2)]
    again = [b.draw_state(np.random.default_rng(episode_seed(spec.eval.seed, e))) for e in range(2)]
    for (q1, v1), (q2, v2) in zip(states, again):
        assert np.array_equal(q1, q2) and np.array_equal(v1, v2)
    assert not np.array_equal(states[0][0], states[1][0])


def test_same_seed_same_trajectory_bitwise():
    def rollout(seed: int) -> list[np.ndarray]:
        task = BalanceTask(BalanceSpec(paradigm="ideal_omni"), 3, nthread=2, seed=seed)
        rng = np.random.default_rng(9)
        out = [task.observe()]
        for _ in range(10):
            result = task.step(rng.uniform(-0.3, 0.3, (3, 3)))
            out += [result.obs, result.reward]
        return out

    first, second, other = rollout(5), rollout(5), rollout(6)
    assert all(np.array_equal(x, y) for x, y in zip(first, second))
    assert not np.array_equal(first[0], other[0])


# ---------------------------------------------------------------------- episode ends
@pytest.mark.parametrize("paradigm", ["planar", "planar_fixed"])
def test_zero_action_planar_falls_and_ends_at_the_tilt_limit(paradigm):
    task = BalanceTask(BalanceSpec(paradigm=paradigm), 1, nthread=1)
    task.reset_to(np.array([0]), [task.physics.tilted_state(3.0, 120.0)])
    tilts = []
    for _ in range(200):
        result = task.step(np.zeros((1, 3)))
        tilts.append(task.physics.tilt_deg()[0])
        if result.done[0]:
            break
    assert result.fell[0] and not (result.time_out[0] or result.saturated[0] or result.flagged[0])
    assert result.ended() == ["fell"]
    assert tilts[-1] >= 20.0 > tilts[-2] and np.all(np.diff(tilts) > 0)
    assert 0.5 < len(tilts) * task.control_dt < 2.0  # an inverted pendulum of ~0.7 m falls in about a second


def test_an_action_at_the_limit_ends_the_episode_saturated():
    task = BalanceTask(PLANAR, 3, nthread=1)
    action = np.array([[0.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.2, 5.0, 0.0]])  # 5 is clipped to 1
    result = task.step(action)
    assert result.saturated.tolist() == [False, True, True] and result.done.tolist() == [False, True, True]
    assert result.ended() == [None, "saturated", "saturated"]
    # the saturating action is applied for its step and costs its r_a
    np.testing.assert_allclose(task.probe()["commanded"][2], [0.2 * 13.0, 13.0, 0.0])
    assert result.terms["r_a"][2] == pytest.approx(-0.01 * (0.04 + 1.0))
    lower = BalanceTask(dataclasses.replace(PLANAR, saturation=0.5), 1, nthread=1)
    assert lower.step(np.array([[0.0, 0.5, 0.0]])).saturated[0]


def test_run_balance_episodes_traces():
    task = BalanceTask(short(PLANAR, 0.4), 3, nthread=1)
    states = [
        task.physics.tilted_state(3.0, 0.0),
        task.physics.tilted_state(3.0, 90.0),
        task.physics.tilted_state(0.5, 10.0),
    ]
    rng = np.random.default_rng(0)

    def controller(obs: np.ndarray) -> np.ndarray:
        actions = rng.uniform(-0.1, 0.1, (len(obs), 3))
        actions[1] = 1.0 if task.control_steps[1] == 3 else actions[1]
        return actions

    tr = run_balance_episodes(task, states, controller, 100)
    steps = 20  # 0.4 s at 50 Hz
    assert tr.t.shape == (steps + 1,) and tr.t[1] == pytest.approx(0.02)
    assert tr.length.tolist() == [steps, 4, steps] and tr.ended == ("time_out", "saturated", "time_out")
    assert tr.tilt_deg.shape == (3, steps + 1) and tr.actions.shape == (3, steps + 1, 3)
    assert tr.qpos.shape == (3, steps + 1, task.physics.model.nq) and tr.measured.shape == (3, steps + 1, 3)
    assert tr.tilt_deg[0, 0] == pytest.approx(3.0, abs=1e-6)
    # episode 1: states 0..4 recorded, actions 0..3, NaN after
    assert np.isfinite(tr.tilt_deg[1, :5]).all() and np.isnan(tr.tilt_deg[1, 5:]).all()
    assert np.isfinite(tr.actions[1, :4]).all() and np.isnan(tr.actions[1, 4:]).all()
    assert tr.actions[1, 3, 0] == 1.0 and np.isnan(tr.reward[1, 4:]).all()
    np.testing.assert_allclose(tr.commanded[:, :-1], tr.actions[:, :-1] * task.physics.action_limit)
    np.testing.assert_array_equal(tr.reward[0, :steps], sum(tr.terms[t][0, :steps] for t in TERMS))
    assert np.isnan(tr.actions[:, steps]).all()


# ---------------------------------------------------------------------- rsl-rl
def test_vecenv_shapes_and_time_outs_at_the_limit():
    env = BalanceVecEnv(BalanceTask(short(PLANAR, 0.1), 4, nthread=1, seed=0))
    assert (env.num_envs, env.num_actions, env.device, env.max_episode_length) == (4, 3, "cpu", 5)
    assert env.cfg["paradigm"] == "planar" and env.cfg["num_envs"] == 4
    obs = env.get_observations()
    assert isinstance(obs, TensorDict) and tuple(obs.batch_size) == (4,)
    assert obs["policy"].shape == (4, OBS_DIM) and obs["policy"].dtype == torch.float32
    assert torch.equal(obs["policy"], obs["critic"])
    assert env.episode_length_buf.dtype == torch.long and env.episode_length_buf.tolist() == [0] * 4
    returns = torch.zeros(4, dtype=torch.float64)
    for step in range(1, 6):
        obs, rewards, dones, extras = env.step(torch.full((4, 3), 0.05))
        assert rewards.shape == (4,) and rewards.dtype == torch.float32
        assert dones.shape == (4,) and dones.dtype == torch.long
        assert extras["time_outs"].shape == (4,) and extras["time_outs"].dtype == torch.bool
        assert set(extras["log"]) >= {f"Reward/{t}" for t in TERMS}
        returns += rewards.double()
        if step < 5:
            assert not dones.any() and not extras["time_outs"].any()
            assert env.episode_length_buf.tolist() == [step] * 4
    # all four balanced to the 0.1 s limit: truncated (rsl-rl bootstraps them) and restarted
    assert dones.tolist() == [1] * 4 and extras["time_outs"].tolist() == [True] * 4
    assert env.episode_length_buf.tolist() == [0] * 4
    np.testing.assert_array_equal(obs["policy"][:, 15:].numpy(), 0.0)  # fresh episodes: no previous action
    stats = env.pop_stats()
    assert stats["episode/count"] == 4 and stats["episode/time_outs"] == 4
    assert stats["episode/fell"] == stats["episode/saturated"] == stats["episode/flagged"] == 0
    assert stats["episode/length"] == 5
    assert stats["episode/return"] == pytest.approx(float(returns.mean()), rel=1e-5)
    assert set(stats) >= {"reward/mean", *(f"reward/{t}" for t in TERMS)}
    assert env.pop_stats() == {
        "episode/count": 0.0,
        "episode/time_outs": 0.0,
        "episode/fell": 0.0,
        "episode/saturated": 0.0,
        "episode/flagged": 0.0,
    }


def test_vecenv_terminal_ends_and_random_episode_lengths():
    env = BalanceVecEnv(BalanceTask(short(PLANAR, 0.2), 3, nthread=1, seed=1))
    env.episode_length_buf = torch.tensor([0, 7, 9])
    assert env.episode_length_buf.tolist() == [0, 7, 9]
    _, _, dones, extras = env.step(torch.tensor([[0.0, 1.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]]))
    # robot 0 saturated (terminal: no bootstrap), robot 2 reached the 10-step limit (truncated)
    assert dones.tolist() == [1, 0, 1] and extras["time_outs"].tolist() == [False, False, True]
    stats = env.pop_stats()
    assert (stats["episode/count"], stats["episode/saturated"], stats["episode/time_outs"]) == (2, 1, 1)
    assert stats["episode/length"] == (1 + 10) / 2


def test_training_staggers_the_first_episodes(tmp_path):
    # The trainer asks rsl-rl for random first-episode lengths, so the fresh starts (and the time-outs)
    # are spread over the episode instead of arriving all together.
    from ballbot_lab.balance.job import balance_env
    from ballbot_lab.rl.train import train

    seen: list[np.ndarray] = []

    def factory(*args, **kwargs):
        env = balance_env(*args, **kwargs)
        setter = type(env)._set_episode_lengths

        def record(self, steps):
            seen.append(np.array(steps))
            setter(self, steps)

        env._set_episode_lengths = record.__get__(env)
        return env

    spec = BalanceSpec(
        paradigm="planar",
        ppo=BalancePPOSpec(num_envs=64, horizon=4, minibatch_size=128, total_steps=256, save_interval=1),
    )
    train(spec, tmp_path, nthread=1, env_factory=factory)
    assert len(seen) == 1 and seen[0].shape == (64,)
    assert seen[0].min() >= 0 and seen[0].max() < 2000 and len(np.unique(seen[0])) > 32


# ---------------------------------------------------------------------- gymnasium
def test_gym_env_checker_passes_and_reward_is_the_sum_of_the_info_terms():
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(gymnasium.make("BallbotBalance-v0", paradigm="planar").unwrapped)
    assert all("infinity" in str(w.message) for w in caught), [str(w.message) for w in caught]

    ballbot_lab.register_envs()
    env = gymnasium.make("ballbot_lab.balance.gym_env:BallbotBalance-v0", paradigm="planar", episode_s=0.2)
    assert env.observation_space.shape == (18,) and env.action_space.shape == (3,)
    obs, info = env.reset(seed=3)
    assert np.array_equal(obs, env.reset(seed=3)[0]) and info["tilt_deg"] <= 3.0
    for step in range(1, 11):
        obs, reward, terminated, truncated, info = env.step(np.full(3, 0.05, np.float32))
        assert reward == sum(info[t] for t in TERMS)
        assert not terminated and truncated == (step == 10)
    with pytest.raises(RuntimeError):
        env.unwrapped.step(np.zeros(3, np.float32))
    env.reset(seed=0)
    _, _, terminated, truncated, info = env.step(np.array([1.0, 0.0, 0.0], np.float32))
    assert terminated and not truncated and info["saturated"]


# ---------------------------------------------------------------------- LQR
def test_lqr_design_is_stable_and_the_projection_exact():
    design = lqr_design()
    assert design.K.shape == (3, 13) and design.closed_loop_radius < 1.0
    assert design.residual < 1e-4
    assert np.abs(np.linalg.eigvals(design.A)).max() > 1.0  # the open loop falls


@pytest.mark.parametrize("paradigm", ["planar_fixed", "aniso_capsules", "ideal_omni"])
def test_lqr_balances_40_s_from_a_3_deg_tilt(paradigm):
    spec = BalanceSpec(paradigm=paradigm, controller="lqr")
    task = BalanceTask(spec, 2, nthread=1)
    states = [task.physics.tilted_state(3.0, 0.0, 5.0), task.physics.tilted_state(3.0, 130.0, 5.0)]
    tr = run_balance_episodes(task, states, lqr_controller(task), task.max_control_steps)
    assert tr.ended == ("time_out", "time_out") and tr.length.tolist() == [2000, 2000]
    assert np.nanmax(tr.tilt_deg) < 3.1  # never worse than the start (the 5 deg/s push included)
    assert np.nanmax(tr.tilt_deg[:, tr.t >= 5.0]) < 0.2  # upright after 5 s
    assert np.nanmax(np.abs(tr.actions)) < min(0.5, 1.0 - ACTION_MARGIN)  # far from saturating
    drift = np.linalg.norm(tr.ball_xy[:, -1] - tr.ball_xy[:, 0], axis=1)
    assert np.all(drift < 0.05)  # back on its spot


def test_lqr_on_the_hinge_chain_balances_one_plane_and_falls_from_two():
    # The thesis' planar model (section 5.4): its pitch and yaw frames turn with the ball. The planar
    # LQR, which drives every hinge as the trunk-fixed plane of its name, holds a push within one
    # plane (the ball turns about one hinge only) but falls within seconds of a diagonal one, which
    # turns both (measured 2.1 s at 45 deg; planar_fixed balances both starts).
    results = {}
    for paradigm in ("planar", "planar_fixed"):
        task = BalanceTask(short(BalanceSpec(paradigm=paradigm, controller="lqr"), 6.0), 2, nthread=1)
        states = [task.physics.tilted_state(3.0, 90.0, 5.0), task.physics.tilted_state(3.0, 45.0, 5.0)]
        results[paradigm] = run_balance_episodes(task, states, lqr_controller(task), task.max_control_steps)
    chain, fixed = results["planar"], results["planar_fixed"]
    assert fixed.ended == ("time_out", "time_out")
    assert np.nanmax(fixed.tilt_deg[:, fixed.t >= 5.0]) < 0.2
    assert chain.ended == ("time_out", "fell")
    assert np.nanmax(chain.tilt_deg[0, chain.t >= 5.0]) < 0.2
    assert 1.0 < chain.length[1] * task.control_dt < 4.0


def test_a_broken_state_is_flagged_with_zero_reward_and_finite_obs():
    task = BalanceTask(PLANAR, 3, nthread=1)
    task.physics.batch.bind("qvel")[1, 0] = np.nan
    result = task.step(np.zeros((3, 3)))
    assert result.flagged.tolist() == [False, True, False] and result.ended() == [None, "flagged", None]
    assert all(result.terms[t][1] == 0.0 for t in TERMS) and result.reward[1] == 0.0
    assert np.isfinite(result.obs).all() and "BADQVEL" in task.flag_reason[1]
    task.reset(np.array([1]))
    assert task.flag_reason[1] is None and not task.step(np.zeros((3, 3))).flagged.any()
