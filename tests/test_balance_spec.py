"""The chapter 5 run spec (ballbot_lab.balance.spec): defaults, validation, and reading stored specs.

Runs stored before `MODEL_VERSION` 2 ran `planar` as the trunk-fixed model (today's `planar_fixed`)
with 40 s test episodes; `upgrade_stored_balance` must read them as that, and leave a spec stored
since then as it was written.
"""

from __future__ import annotations

import dataclasses
import json

import pytest

from ballbot_lab.balance.spec import (
    MODEL_VERSION,
    PARADIGMS,
    BalanceEvalSpec,
    BalanceRewardSpec,
    BalanceSpec,
    upgrade_stored_balance,
)
from ballbot_lab.core.errors import UserError
from ballbot_lab.core.spec import canonical_json, run_id, spec_to_dict
from ballbot_lab.experiments import experiment, spec_from_dict, spec_from_json, stored_spec


def _stored_before_version_2(spec: BalanceSpec) -> dict:
    """`spec` as a run stored before version 2 holds it: every field of its day (no model_version,
    and no ppo.bf16, which came later still and `core.spec.with_legacy` fills in)."""
    data = spec_to_dict(spec)
    del data["model_version"]
    del data["ppo"]["bf16"]
    return data


def test_test_episodes_default_to_120_s_training_episodes_stay_40():
    spec = BalanceSpec()
    assert spec.eval.duration_s == 120.0 and spec.sim.episode_s == 40.0
    assert spec.model_version == MODEL_VERSION == 2
    assert "planar" in PARADIGMS and "planar_fixed" in PARADIGMS


def test_balance_kind_reads_stored_specs_through_the_upgrade():
    assert upgrade_stored_balance in experiment("balance").upgrades


def test_an_old_stored_planar_spec_reads_as_planar_fixed_for_40_s():
    old = _stored_before_version_2(
        BalanceSpec(paradigm="planar", eval=dataclasses.replace(BalanceEvalSpec(), duration_s=40.0))
    )
    spec = stored_spec("balance", old)
    assert spec.paradigm == "planar_fixed" and spec.eval.duration_s == 40.0
    assert spec.model_version == MODEL_VERSION
    # the same through the stored JSON the commands read
    assert spec_from_json(json.dumps({"kind": "balance", "spec": old})) == spec
    # the stored data itself is not changed
    assert old["paradigm"] == "planar" and "model_version" not in old


def test_an_old_stored_spec_without_a_test_length_ran_40_s_and_a_stored_length_is_kept():
    partial = {"paradigm": "planar", "controller": "lqr", "eval": {"episodes": 2}}
    spec = stored_spec("balance", partial)
    assert (spec.paradigm, spec.eval.duration_s, spec.eval.episodes) == ("planar_fixed", 40.0, 2)
    assert stored_spec("balance", {"paradigm": "ideal_omni"}).eval.duration_s == 40.0
    ten = _stored_before_version_2(BalanceSpec(paradigm="planar", eval=BalanceEvalSpec(duration_s=10.0)))
    assert stored_spec("balance", ten).eval.duration_s == 10.0


@pytest.mark.parametrize("paradigm", ["sphere_rollers", "aniso_capsules", "ideal_omni"])
def test_an_old_stored_wheel_spec_keeps_its_paradigm(paradigm):
    old = _stored_before_version_2(BalanceSpec(paradigm=paradigm, eval=BalanceEvalSpec(duration_s=40.0)))
    spec = stored_spec("balance", old)
    assert spec.paradigm == paradigm and spec.eval.duration_s == 40.0


@pytest.mark.parametrize("paradigm", ["planar", "planar_fixed"])
def test_a_new_stored_spec_reads_as_written(paradigm):
    spec = spec_from_dict("balance", {"paradigm": paradigm})
    assert spec.eval.duration_s == 120.0
    data = spec_to_dict(spec)
    assert upgrade_stored_balance(data) is data
    assert stored_spec("balance", data) == spec
    back = spec_from_json(canonical_json(spec))
    assert back == spec and back.paradigm == paradigm and run_id(back) == run_id(spec)


def test_an_upgraded_old_run_is_not_mistaken_for_a_new_planar_run():
    new = spec_from_dict("balance", {"paradigm": "planar", "eval": {"duration_s": 40.0}})
    old = stored_spec("balance", _stored_before_version_2(new))
    assert old.paradigm == "planar_fixed" and run_id(old) != run_id(new)


def test_a_sweep_cannot_ask_for_another_model_version():
    with pytest.raises(UserError, match=r"spec\.model_version = 1: .*leave model_version out"):
        spec_from_dict("balance", {"model_version": 1})


# ---------------------------------------------------------------------- reward.w_v (ours, added later)
@pytest.mark.parametrize(
    ("paradigm", "stored_id"),
    # the ids of the default specs before reward.w_v existed (commit 5b758c8)
    [("aniso_capsules", "d4f21b04e803d807"), ("ideal_omni", "ab0026dc4ae341af"), ("planar", "f7fd0f289bbb6f34")],
)
def test_the_speed_penalty_off_keeps_the_run_ids_stored_before_it(paradigm, stored_id):
    spec = BalanceSpec(paradigm=paradigm)
    assert spec.reward.w_v == 0.0
    assert run_id(spec) == stored_id
    assert "w_v" not in canonical_json(spec)


def test_a_spec_stored_without_w_v_reads_as_the_penalty_off_and_a_set_one_is_its_own_run():
    data = spec_to_dict(BalanceSpec())
    del data["reward"]["w_v"]
    assert stored_spec("balance", data).reward.w_v == 0.0
    on = spec_from_dict("balance", {"reward": {"w_v": -1.0}})
    assert on.reward.w_v == -1.0 and run_id(on) != run_id(BalanceSpec())
    assert '"w_v":-1.0' in canonical_json(on)


def test_the_speed_penalty_must_be_a_penalty():
    with pytest.raises(UserError, match="w_v"):
        BalanceRewardSpec(w_v=0.5).validate("reward")
