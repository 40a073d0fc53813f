"""The wheel models' three-fold symmetry and the symmetrised policy (ballbot_lab.balance.symmetry)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from ballbot_lab.balance.model import ball_rate_to_actions, load_balance_model
from ballbot_lab.balance.spec import C3_PARADIGMS, PARADIGMS, BalanceSpec
from ballbot_lab.balance.symmetry import PERMUTATION, ROTATION, rotate_action, rotate_observation, symmetrised
from ballbot_lab.balance.task import OBS_DIM, OBS_SLICES, BalanceTask
from ballbot_lab.core.errors import UserError
from ballbot_lab.core.spec import canonical_json, run_id
from ballbot_lab.experiments import spec_from_dict


@pytest.mark.parametrize("paradigm", C3_PARADIGMS)
def test_the_wheel_drive_turns_with_the_rotation(paradigm):
    """Turning a relative ball rate by +120 deg moves each wheel's command to the next wheel."""
    m = ball_rate_to_actions(load_balance_model(paradigm))
    np.testing.assert_allclose(m @ ROTATION, PERMUTATION @ m, atol=1e-4 * np.abs(m).max())


def test_the_planar_models_are_not_three_fold_symmetric():
    assert set(PARADIGMS) - set(C3_PARADIGMS) == {"planar", "planar_fixed"}


def test_a_robot_tilted_120_deg_further_observes_the_turned_observation():
    """The physics: the same tilt towards a heading 120 deg further round (in the trunk frame) is
    seen as the observation turned by `rotate_observation`."""
    spec = BalanceSpec(paradigm="aniso_capsules")
    task = BalanceTask(spec, 2, nthread=1, seed=0)
    # the heading of a tilt is in the world frame; the trunk's yaw at rest is the same for both
    task.reset_to(np.arange(2), [task.physics.tilted_state(3.0, 20.0, 4.0), task.physics.tilted_state(3.0, 140.0, 4.0)])
    obs = task.observe()
    for name in ("gravity", "trunk_velocity", "trunk_angular_velocity"):
        np.testing.assert_allclose(
            rotate_observation(obs[:1])[0, OBS_SLICES[name]], obs[1, OBS_SLICES[name]], atol=1e-6, err_msg=name
        )


def test_rotations_compose_and_undo():
    rng = np.random.default_rng(0)
    obs = rng.normal(size=(5, OBS_DIM))
    np.testing.assert_allclose(rotate_observation(rotate_observation(obs, 1), 2), obs, atol=1e-12)
    np.testing.assert_allclose(rotate_observation(obs, -1), rotate_observation(obs, 2), atol=1e-12)
    a = rng.normal(size=(5, 3))
    np.testing.assert_array_equal(rotate_action(rotate_action(a, 1), -1), a)
    assert np.array_equal(rotate_action(np.array([[1.0, 2.0, 3.0]])), np.array([[3.0, 1.0, 2.0]]))


def test_the_symmetrised_policy_is_symmetric_and_loses_a_constant_drive():
    rng = np.random.default_rng(1)
    weights = rng.normal(size=(OBS_DIM, 3))
    bias = np.array([0.05, -0.02, 0.01])  # a steady drive (and a little yaw: the mean over wheels)

    def policy(obs):
        return np.tanh(obs @ weights) + bias

    sym = symmetrised(policy)
    obs = rng.normal(size=(7, OBS_DIM))
    np.testing.assert_allclose(sym(rotate_observation(obs, 1)), rotate_action(sym(obs), 1), atol=1e-12)
    # at the zero observation only the mean of the drive survives: equal commands, no translation
    np.testing.assert_allclose(sym(np.zeros((1, OBS_DIM))), np.full((1, 3), bias.mean()), atol=1e-12)
    # an already symmetric policy is unchanged
    np.testing.assert_allclose(symmetrised(sym)(obs), sym(obs), atol=1e-12)


def test_symmetry_is_a_legacy_field_and_only_for_trained_wheel_policies():
    spec = BalanceSpec()
    assert spec.eval.symmetry == "none" and "symmetry" not in canonical_json(spec)
    assert run_id(spec) == "d4f21b04e803d807"  # the default spec's id before the field existed
    on = spec_from_dict("balance", {"eval": {"symmetry": "c3"}})
    assert run_id(on) != run_id(spec) and '"symmetry":"c3"' in canonical_json(on)
    for bad in ({"paradigm": "planar", "eval": {"symmetry": "c3"}}, {"controller": "lqr", "eval": {"symmetry": "c3"}}):
        with pytest.raises(UserError, match="c3"):
            spec_from_dict("balance", bad)
    with pytest.raises(UserError, match="symmetry"):
        dataclasses.replace(spec, eval=dataclasses.replace(spec.eval, symmetry="c6")).validate()


def test_the_symmetrised_test_resumes_the_same_training():
    """The training does not read eval.symmetry: a checkpoint of one resumes the other."""
    from ballbot_lab.rl.train import _resume_key

    on = spec_from_dict("balance", {"eval": {"symmetry": "c3"}})
    assert _resume_key(on) == _resume_key(BalanceSpec())


def test_the_test_controller_of_a_c3_run_is_the_averaged_policy(monkeypatch, tmp_path):
    from ballbot_lab.balance import job
    from ballbot_lab.rl import train

    def biased(obs):
        return np.tile([0.04, -0.01, 0.0], (len(obs), 1)) + 0.1 * obs[:, :3]

    monkeypatch.setattr(train, "load_policy", lambda run_dir: biased)
    obs = np.random.default_rng(2).normal(size=(4, OBS_DIM))
    plain = job.controller_for(BalanceSpec(), tmp_path)(None)
    np.testing.assert_array_equal(plain(obs), biased(obs))
    c3 = job.controller_for(spec_from_dict("balance", {"eval": {"symmetry": "c3"}}), tmp_path)(None)
    np.testing.assert_allclose(c3(obs), symmetrised(biased)(obs), atol=1e-12)
    np.testing.assert_allclose(c3(np.zeros((1, OBS_DIM))), np.full((1, 3), 0.01), atol=1e-12)
