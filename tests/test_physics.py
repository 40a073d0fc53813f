"""One physics for every row: the physics section of a spec, its convergence, one free-fall code path,
and the calibration recovering a known contact softness."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest
from typer.testing import CliRunner

from ballbot_lab.cli.main import app
from ballbot_lab.core.errors import UserError
from ballbot_lab.core.spec import SimSpec, run_id, spec_to_dict
from ballbot_lab.experiments import physics_id, spec_from_dict, stored_spec
from ballbot_lab.falls import calibrate as cal
from ballbot_lab.falls.freefall_job import simulate
from ballbot_lab.falls.policy_job import eval_starts, free_fall, rollout
from ballbot_lab.falls.spec import FreeFallSpec, PolicySpec
from ballbot_lab.falls.task import ACT_DIM, FallTask, target_schedule
from ballbot_lab.humanoid.spec import FallInit, PhysicsSpec
from ballbot_lab.store import open_store
from ballbot_lab.store.calibrations import CalibrationRecord, get_calibration, list_calibrations, now, save_calibration
from ballbot_lab.studies.convergence import TOLERANCE, convergence_sweep


def _mean_peak(hz: float, timeconst: float, falls: int = 6) -> float:
    spec = FreeFallSpec(episodes=falls, physics=PhysicsSpec(hz=hz, contact_timeconst=timeconst))
    rows, _, _ = simulate(spec)
    assert not any(r.flagged for r in rows)
    return float(np.mean([r.max_fz for r in rows]))


def test_peak_force_has_converged_at_the_physics_rate():
    """Halving the timestep from the default physics rate moves the mean peak F_z of the same six falls
    by less than 6 % (the study's criterion is 5 % on >= 30 falls; six falls add noise)."""
    physics = PhysicsSpec()
    coarse = _mean_peak(physics.hz, physics.contact_timeconst)
    fine = _mean_peak(2 * physics.hz, physics.contact_timeconst)
    assert abs(fine / coarse - 1) < 0.06


def test_fifty_hertz_clamps_the_contact_and_lowers_the_peak():
    """At 50 Hz MuJoCo raises the time constant to 2 dt = 0.04 s: the old 50 Hz rows' physics gives a
    far lower peak than the same falls at the physics rate with the same nominal contact."""
    legacy = _mean_peak(50.0, 0.04)
    converged = _mean_peak(PhysicsSpec().hz, 0.02)
    assert legacy < 0.8 * converged


def test_physics_validation_names_the_field():
    with pytest.raises(UserError, match="physics.hz = 300 is not a whole multiple of sim.sim_hz = 200"):
        spec_from_dict("policy", {"sim": {"sim_hz": 200.0, "control_hz": 12.5}, "physics": {"hz": 300.0}})
    with pytest.raises(UserError, match="below 2 timesteps"):
        spec_from_dict("freefall", {"physics": {"hz": 400.0, "contact_timeconst": 0.004}})
    with pytest.raises(UserError, match="sim.sim_hz must be in"):
        spec_from_dict("policy", {"sim": {"sim_hz": 1e300, "control_hz": 1e-300}})


def test_every_method_shares_one_physics_and_the_run_id_follows_it():
    fifty = PolicySpec(sim=SimSpec(50.0, 50.0))
    slow = PolicySpec(sim=SimSpec(200.0, 12.5))
    assert physics_id("policy", spec_to_dict(fifty)) == physics_id("policy", spec_to_dict(slow))
    softer = dataclasses.replace(fifty, physics=dataclasses.replace(fifty.physics, contact_timeconst=0.03))
    assert physics_id("policy", spec_to_dict(softer)) != physics_id("policy", spec_to_dict(fifty))
    assert run_id(softer) != run_id(fifty)


def test_a_stored_spec_without_physics_reads_as_the_physics_it_ran_on():
    old = spec_to_dict(PolicySpec(sim=SimSpec(50.0, 50.0)))
    del old["physics"]
    spec = stored_spec("policy", old)
    assert spec.physics.hz == 50.0 and spec.physics.contact_timeconst == 0.04
    assert physics_id("policy", old) != physics_id("policy", spec_to_dict(PolicySpec()))


def test_free_fall_rates_do_not_change_a_free_fall_run():
    """A free fall moves no target: its nominal rates are normalised away, so one physics is one run."""
    a = spec_from_dict("freefall", {"sim": {"sim_hz": 50.0, "control_hz": 50.0}})
    b = spec_from_dict("freefall", {"sim": {"sim_hz": 200.0, "control_hz": 200.0}})
    assert run_id(a) == run_id(b)


def test_the_target_moves_once_at_fifty_hertz_and_in_increments_at_two_hundred():
    start, goal = np.zeros((1, ACT_DIM)), np.ones((1, ACT_DIM))
    once = target_schedule(start, goal, steps=8, hold=8)
    assert np.allclose(once, 1.0)
    ramp = target_schedule(start, goal, steps=32, hold=2)
    assert np.allclose(ramp[0, ::2, 0], np.arange(1, 17) / 16)
    assert np.allclose(ramp[0, 1::2, 0], ramp[0, ::2, 0])


@pytest.mark.parametrize("rates", [(50.0, 50.0), (200.0, 12.5)])
def test_a_policy_task_with_zero_actions_is_the_free_fall(rates):
    """The free fall a policy is compared with and a free-fall run are one function: the policy task
    holding its arms gives exactly the same damage statistics on the same starts."""
    spec = PolicySpec(sim=SimSpec(*rates))
    task = FallTask(spec, 4, trace_steps=spec.physics.max_steps(spec.sim))
    states = eval_starts(task, dataclasses.replace(spec, eval=dataclasses.replace(spec.eval, episodes=4)), "along")
    held = rollout(task, states, lambda obs: np.zeros((len(obs), ACT_DIM)))
    free = free_fall(task, states)
    assert np.array_equal(held.max_fz, free.max_fz)
    assert np.array_equal(held.max_force_norm, free.max_force_norm)
    assert np.array_equal(held.worst_trace, free.worst_trace)


def test_the_policy_comparison_uses_the_free_fall_run_function():
    spec = FreeFallSpec(episodes=3, seed=5)
    rows, _, _ = simulate(spec)
    policy = PolicySpec(eval=dataclasses.replace(PolicySpec().eval, episodes=3, seed=5))
    task = FallTask(policy, 3, trace_steps=policy.physics.max_steps(policy.sim))
    free = free_fall(task, eval_starts(task, policy, "along"))
    assert np.allclose(free.max_fz, [r.max_fz for r in rows], rtol=0, atol=0)


def test_calibration_recovers_a_known_contact_time_constant():
    """Falls simulated with a time constant of 0.012 s are the target; fitting only the time
    constant on a tiny budget finds it within 10 %."""
    truth = PhysicsSpec(contact_timeconst=0.012)
    init = FallInit()
    target, _ = cal.measure(truth, init, falls=4, seed=3, configurations=("along",))
    result = cal.calibrate(
        target,
        physics=PhysicsSpec(contact_timeconst=0.025),
        init=init,
        fit=["contact_timeconst"],
        trials=14,
        falls=4,
        final_falls=4,
        seed=3,
    )
    assert result.physics.contact_timeconst == pytest.approx(0.012, rel=0.10)
    assert result.objective < 0.01
    assert {(r.configuration, r.metric) for r in result.residuals} == set(target)


def test_objective_is_zero_on_the_target_and_symmetric_in_log():
    target = {("along", "mean_max_fz"): 100.0}
    assert cal.objective(target, target) == 0.0
    assert cal.objective({("along", "mean_max_fz"): 200.0}, target) == pytest.approx(
        cal.objective({("along", "mean_max_fz"): 50.0}, target)
    )


def test_a_calibration_round_trips_through_the_store(tmp_path):
    store = open_store(f"sqlite:///{tmp_path / 'r.sqlite'}")
    record = CalibrationRecord(
        name="t",
        target="thesis",
        objective=0.5,
        params={"contact_timeconst": 0.01},
        residuals=[{"configuration": "along", "metric": "mean_max_fz", "target": 7260.0, "ours": 7000.0}],
        settings={"trials": 1},
        versions={"git_commit": None},
        created_at=now(),
    )
    with store.session() as s:
        save_calibration(s, record)
        save_calibration(s, dataclasses.replace(record, objective=0.25))
    with store.session() as s:
        assert get_calibration(s, "t").objective == 0.25
        assert len(list_calibrations(s)) == 1


def test_calibrate_command_stores_and_reports_sixteen_cells(tmp_path):
    db = f"sqlite:///{tmp_path / 'r.sqlite'}"
    out = tmp_path / "calibration.toml"
    runner = CliRunner()
    result = runner.invoke(
        app,
        [
            "calibrate",
            "--to",
            "thesis",
            "--fit",
            "contact_timeconst",
            "--trials",
            "2",
            "--falls",
            "1",
            "--final-falls",
            "1",
            "--out",
            str(out),
            "--no-progress",
            "--db",
            db,
        ],
    )
    assert result.exit_code == 0, result.output
    assert 'name = "thesis"' in out.read_text()
    table = runner.invoke(app, ["report", "--table", "calibration", "--format", "csv", "--db", db])
    assert table.exit_code == 0, table.output
    assert len(table.output.strip().splitlines()) == 1 + 16


def test_calibrate_refuses_an_unknown_target_or_parameter(tmp_path):
    runner = CliRunner()
    db = f"sqlite:///{tmp_path / 'r.sqlite'}"
    bad = runner.invoke(app, ["calibrate", "--to", "thesys", "--db", db])
    assert bad.exit_code == 2 and "did you mean 'thesis'" in bad.output
    bad = runner.invoke(app, ["calibrate", "--fit", "stiffness", "--db", db])
    assert bad.exit_code == 2 and "--fit 'stiffness'" in bad.output
    assert not (tmp_path / "r.sqlite").exists()


def test_convergence_leaves_out_clamped_cells():
    plan, skipped = convergence_sweep("along", 3, [100.0, 400.0], [0.02, 0.01])
    physics = [json.loads(json.dumps(spec_to_dict(r.spec)))["physics"] for r in plan.runs]
    assert {(p["hz"], p["contact_timeconst"]) for p in physics} == {(100.0, 0.02), (400.0, 0.02), (400.0, 0.01)}
    assert skipped == [(100.0, 0.01)]
    assert 0 < TOLERANCE <= 0.05
