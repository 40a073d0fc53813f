"""The gymnasium env `BallbotFall-v0`: the checker, reward = sum of the info terms, seeding, episode end."""

from __future__ import annotations

import warnings

import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import ballbot_lab
import ballbot_lab.falls.gym_env as gym_fall
from ballbot_lab.core.errors import UserError
from ballbot_lab.falls.rewards import TERMS


def run_episode(env: gymnasium.Env, seed: int, actions: np.random.Generator) -> list[tuple]:
    obs, _ = env.reset(seed=seed)
    steps = [(obs, 0.0, False, False, {})]
    while not (steps[-1][2] or steps[-1][3]):
        steps.append(env.step(actions.uniform(-1, 1, 14).astype(np.float32)))
    return steps


def test_env_checker_passes():
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(gymnasium.make("BallbotFall-v0").unwrapped)
    # unbounded observations are the one complaint, as for every gymnasium MuJoCo env
    assert all("infinity" in str(w.message) for w in caught), [str(w.message) for w in caught]


def test_registration_is_idempotent_and_module_path_works():
    ballbot_lab.register_envs()
    env = gymnasium.make("ballbot_lab.falls.gym_env:BallbotFall-v0", arms="both_bent")
    assert isinstance(env.unwrapped, gym_fall.BallbotFallEnv)
    assert env.observation_space.shape == (52,) and env.action_space.shape == (14,)
    assert env.reset(seed=0)[1]["arms"] == "both_bent"


@pytest.mark.parametrize("variant", ["baseline", "dense"])
def test_reward_is_the_sum_of_the_info_terms_and_the_episode_ends(variant):
    env = gymnasium.make("BallbotFall-v0", reward_variant=variant)
    steps = run_episode(env, 7, np.random.default_rng(0))
    for _, reward, _, _, info in steps[1:]:
        assert set(TERMS) <= set(info)
        assert reward == pytest.approx(sum(info[t] for t in TERMS), rel=1e-12, abs=1e-15)
    obs, _, terminated, truncated, info = steps[-1]
    assert terminated != truncated and not info["flagged"]
    assert len(steps) - 1 <= 250  # 5 s at 50 Hz
    if terminated:  # lying on the ground: trunk low and still
        assert info["max_fz"] > 0
    else:
        assert len(steps) - 1 == 250
    assert steps[-1][1] < 0  # the end reward (r_eb of the impact) is paid at the end
    with pytest.raises(RuntimeError):
        env.unwrapped.step(np.zeros(14, np.float32))


def test_time_limit_truncates():
    env = gymnasium.make("BallbotFall-v0", episode_s=0.1)
    steps = run_episode(env, 1, np.random.default_rng(1))
    assert len(steps) - 1 == 5 and steps[-1][3] and not steps[-1][2]


def test_same_seed_same_trajectory():
    a = run_episode(gymnasium.make("BallbotFall-v0"), 11, np.random.default_rng(5))
    b = run_episode(gymnasium.make("BallbotFall-v0"), 11, np.random.default_rng(5))
    assert len(a) == len(b)
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x[0], y[0])
        assert x[1:4] == y[1:4]
    c = run_episode(gymnasium.make("BallbotFall-v0"), 12, np.random.default_rng(5))
    assert not np.array_equal(a[0][0], c[0][0])


def test_bad_arguments_name_the_problem():
    with pytest.raises(UserError, match="arms"):
        gym_fall.BallbotFallEnv(arms="up")
    with pytest.raises(UserError, match="control_hz"):
        gym_fall.BallbotFallEnv(sim_hz=50.0, control_hz=30.0)
