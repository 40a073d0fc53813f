"""Validation during a chapter 3 training: the curve, the best policy kept and exported, what the
test falls evaluate, and that validating changes nothing of the training itself."""

from __future__ import annotations

import dataclasses
import hashlib
import json
from typing import Any

import numpy as np
import pytest

from ballbot_lab.core.errors import UserError
from ballbot_lab.core.results import JobResult
from ballbot_lab.core.spec import SimSpec, canonical_json, run_id
from ballbot_lab.dispatch.core import store_result
from ballbot_lab.experiments import spec_from_dict, stored_spec
from ballbot_lab.falls.policy_job import controller_for
from ballbot_lab.falls.spec import EvalSpec, PolicySpec, ValidationSpec
from ballbot_lab.falls.task import FallTask
from ballbot_lab.falls.validation import KEY, FallValidation, fall_validation
from ballbot_lab.falls.vecenv import fall_env
from ballbot_lab.report.figure_registry import build_figure
from ballbot_lab.report.learning import learning_curves
from ballbot_lab.rl.spec import PPOSpec
from ballbot_lab.rl.train import load_policy, train
from ballbot_lab.store import open_store
from ballbot_lab.store import runs as store_runs

ITERATIONS = 4
TINY = PPOSpec(num_envs=16, horizon=8, minibatch_size=32, hidden=(32, 32), total_steps=16 * 8 * ITERATIONS)
SPEC = PolicySpec(
    sim=SimSpec(sim_hz=200.0, control_hz=12.5),
    ppo=TINY,
    validation=ValidationSpec(every=2, falls=6),
)


@pytest.fixture(scope="module")
def validated(tmp_path_factory):
    run_dir = tmp_path_factory.mktemp("validated") / "train"  # where the policy job trains
    return run_dir, train(SPEC, run_dir, nthread=1, env_factory=fall_env, validation=fall_validation(SPEC, 1))


def test_the_validation_curve_is_measured_every_n_iterations_and_after_the_last(validated):
    _, result = validated
    steps = [it for key, it, _ in result.curves if key == KEY]
    assert steps == [1, 3]  # after 2 and 4 iterations done (curve step = 0-based iteration)
    values = [v for key, _, v in result.curves if key == KEY]
    assert all(np.isfinite(values)) and all(-200.0 < v < 100.0 for v in values)
    assert [k for k, it, _ in result.curves if k == "time/validation_s"] == ["time/validation_s"] * 2


def test_every_stored_key_of_a_validated_training_is_documented(validated):
    from ballbot_lab.report.metric_keys import describe_key
    from ballbot_lab.rl.train import training_rows

    rows, _ = training_rows(validated[1])
    keys = {key for key, _, _ in rows}
    assert {"train/validation/reduction", "train/time/validation_s", "train/best/score"} <= keys
    assert sorted(key for key in keys if describe_key(key) is None) == []


def test_the_best_policy_is_the_best_scoring_one_and_scores_the_same_again(validated):
    run_dir, result = validated
    scores = {it + 1: v for key, it, v in result.curves if key == KEY}
    assert result.best is not None
    best_n, best_score = result.best
    assert best_score == max(scores.values()) and scores[best_n] == best_score
    assert result.best_torchscript.is_file() and result.best_onnx.is_file()
    assert sorted(p.name for p in (run_dir / "checkpoints").glob("best_*.pt")) == [f"best_{best_n}.pt"]
    again = FallValidation(SPEC, nthread=1)(load_policy(run_dir, "best"))
    assert again == pytest.approx(best_score, abs=1e-9)


def test_validating_does_not_change_the_training(validated, tmp_path):
    _, result = validated
    plain = train(SPEC, tmp_path, nthread=1, env_factory=fall_env)
    skip = (KEY, "time/validation_s", "time/collection_s", "time/learning_s")
    assert [r for r in plain.curves if r[0] not in skip] == [r for r in result.curves if r[0] not in skip]
    assert plain.best is None and plain.best_torchscript is None


def test_a_resumed_training_keeps_its_best_policy(validated, tmp_path):
    _, result = validated
    half = dataclasses.replace(SPEC, ppo=dataclasses.replace(TINY, total_steps=16 * 8 * 2, save_interval=1))
    train(half, tmp_path, nthread=1, env_factory=fall_env, validation=fall_validation(half, 1))
    meta = json.loads((tmp_path / "checkpoints" / "model_2.json").read_text())
    assert meta["best"][0] == 2
    full = dataclasses.replace(SPEC, ppo=dataclasses.replace(TINY, save_interval=1))
    resumed = train(full, tmp_path, nthread=1, env_factory=fall_env, validation=fall_validation(full, 1))
    # the resumed run draws new falls after iteration 2 (docs/training.md), so only its first half and
    # the bookkeeping are comparable with the uninterrupted run
    assert [v for k, it, v in resumed.curves if k == KEY][0] == [v for k, it, v in result.curves if k == KEY][0]
    assert resumed.best is not None and (tmp_path / "checkpoints" / f"best_{resumed.best[0]}.pt").is_file()


def test_a_training_its_study_prunes_stops_at_that_validation_checkpointed_and_exported(validated, tmp_path):
    from ballbot_lab.rl.pruning import PruneRule, write_rule
    from ballbot_lab.rl.train import training_rows

    _, result = validated
    ahead = tmp_path / "ahead"  # one completed trial far above at every validated step: stopped at the first
    write_rule(PruneRule(1, 0, ((1e3, {1: 1e3, 3: 1e3}),)), ahead)
    pruned = train(SPEC, ahead, nthread=1, env_factory=fall_env, validation=fall_validation(SPEC, 1))
    assert pruned.pruned_at == 1 and pruned.iterations == 2
    assert pruned.checkpoint == ahead / "checkpoints" / "model_2.pt" and pruned.checkpoint.is_file()
    assert pruned.torchscript.is_file() and pruned.best is not None and pruned.best_torchscript.is_file()
    assert max(it for _, it, _ in pruned.curves) == 1
    first = [r for r in result.curves if r[1] <= 1 and not r[0].startswith("time/")]
    assert [r for r in pruned.curves if not r[0].startswith("time/")] == first  # the same training, cut
    rows, files = training_rows(pruned)
    assert ("train/pruned_at", 0, 1.0) in rows and ("train/iterations", 0, 2.0) in rows
    assert {"policy_best_torchscript", "policy_best_onnx"} <= {f.name for f in files}  # its best policy too
    behind = tmp_path / "behind"  # far below: trained to the end, as without a rule
    write_rule(PruneRule(1, 0, ((-1e3, {1: -1e3, 3: -1e3}),)), behind)
    full = train(SPEC, behind, nthread=1, env_factory=fall_env, validation=fall_validation(SPEC, 1))
    assert full.pruned_at is None and full.iterations == ITERATIONS
    rows, files = training_rows(full)
    assert "train/pruned_at" not in {k for k, _, _ in rows} and "policy_best_onnx" in {f.name for f in files}


def test_a_resumed_training_is_judged_on_the_validations_it_had_done(tmp_path):
    from ballbot_lab.rl.pruning import PruneRule, write_rule

    half = dataclasses.replace(SPEC, ppo=dataclasses.replace(TINY, total_steps=16 * 8 * 2, save_interval=1))
    train(half, tmp_path, nthread=1, env_factory=fall_env, validation=fall_validation(half, 1))
    write_rule(PruneRule(1, 0, ((1e3, {1: 1e3, 3: 1e3}),)), tmp_path)  # step 1, already done, is behind
    resumed = train(SPEC, tmp_path, nthread=1, env_factory=fall_env, validation=fall_validation(SPEC, 1))
    assert (resumed.pruned_at, resumed.iterations) == (1, 2)  # stopped where it was, nothing trained
    assert resumed.checkpoint.name == "model_2.pt" and not (tmp_path / "checkpoints" / "model_3.pt").exists()
    assert resumed.torchscript.is_file() and resumed.best_torchscript is not None


def test_a_pruning_rule_that_is_not_one_is_refused_before_training(tmp_path):
    from ballbot_lab.rl.pruning import RULE

    (tmp_path / RULE).write_text('{"format": 1, "startup_trials": 1}')
    with pytest.raises(UserError, match="is not a pruning rule"):
        train(SPEC, tmp_path, nthread=1, env_factory=fall_env, validation=fall_validation(SPEC, 1))
    assert not (tmp_path / "checkpoints").exists()


def test_the_test_falls_evaluate_the_checkpoint_the_spec_names(validated):
    run_dir, result = validated
    task = FallTask(SPEC, 3, nthread=1)
    obs = np.random.default_rng(0).normal(size=(3, 52))
    for checkpoint in ("best", "last"):
        spec = dataclasses.replace(SPEC, eval=EvalSpec(checkpoint=checkpoint))
        chosen = controller_for(spec, run_dir.parent)(task)(obs)
        assert np.array_equal(chosen, load_policy(run_dir, checkpoint)(obs))
    if result.best[0] != ITERATIONS:  # an earlier policy won: the two exports differ
        assert not np.array_equal(load_policy(run_dir, "best")(obs), load_policy(run_dir, "last")(obs))


def test_best_needs_a_validation_and_old_specs_read_as_last():
    with pytest.raises(UserError, match="needs a validation"):
        spec_from_dict("policy", {"validation": {"every": 0}})
    assert spec_from_dict("policy", {"validation": {"every": 0}, "eval": {"checkpoint": "last"}})
    with pytest.raises(UserError, match="choose one of best, last"):
        spec_from_dict("policy", {"eval": {"checkpoint": "lats"}})
    stored = dataclasses.asdict(PolicySpec())
    del stored["validation"], stored["eval"]["checkpoint"]
    del stored["ppo"]["bf16"], stored["ppo"]["schedule"], stored["sim"]["engine"], stored["observation"]  # added later
    old = stored_spec("policy", stored)
    assert old.validation.every == 0 and old.eval.checkpoint == "last" and not old.ppo.bf16
    # and keeps the run id it was stored under: the id of exactly the data that was stored
    as_stored = json.dumps({"kind": "policy", "spec": stored}, sort_keys=True, separators=(",", ":"))
    assert canonical_json(old) == as_stored and run_id(old) == hashlib.sha256(as_stored.encode()).hexdigest()[:16]
    # the reflex trains nothing: its validation and checkpoint settings do not enter its run id
    reflex = spec_from_dict("policy", {"controller": "reflex", "validation": {"every": 3}})
    assert reflex.validation == ValidationSpec() and reflex.eval.checkpoint == EvalSpec().checkpoint
    # nor its training seed (its test falls draw from eval.seed); a learnt policy's seed does
    seeded = spec_from_dict("policy", {"controller": "reflex", "seed": 4})
    assert seeded.seed == 0 and run_id(seeded) == run_id(spec_from_dict("policy", {"controller": "reflex"}))
    assert spec_from_dict("policy", {"seed": 4}).seed == 4


def _store_curves(url: str, root, curves: dict[tuple[str, int], list[float]]) -> None:
    """Finished policy runs of sweep "learn" whose validation curve is given per (reward variant,
    seed), one value per validated iteration 1, 3, 5, ...; each iteration took 1 s to collect and
    0.5 s to learn."""
    specs = {
        key: spec_from_dict(
            "policy",
            {
                "reward": {"variant": key[0]},
                "seed": key[1],
                "ppo": {"num_envs": 16, "minibatch_size": 128, **dict(key[2] if len(key) > 2 else ())},
            },
        )
        for key in curves
    }
    with open_store(url) as store:
        with store.session() as s:
            sweep = store_runs.upsert_sweep(s, "learn", "learn.toml", "")
            store_runs.register_runs(s, sweep, [(run_id(x), "policy", canonical_json(x)) for x in specs.values()])
        for key, values in curves.items():
            rid = run_id(specs[key])
            with store.session() as s:
                assert store_runs.claim_run(s, rid, host="test", pid=1)
            its = range(2 * len(values))
            metrics = [("train/time/collection_s", it, 1.0) for it in its]
            metrics += [("train/time/learning_s", it, 0.5) for it in its]
            metrics += [("train/validation/reduction", 2 * i + 1, v) for i, v in enumerate(values)]
            store_result(store, rid, JobResult(metrics=metrics), root)


def test_the_learning_figure_draws_each_method_with_its_seeds_as_a_band(tmp_path):
    url = f"sqlite:///{tmp_path / 'r.sqlite'}"
    _store_curves(
        url, tmp_path / "runs", {("baseline", 0): [10.0, 30.0], ("baseline", 1): [20.0, 50.0], ("dense", 0): [5.0, 6.0]}
    )
    with open_store(url) as store, store.session() as s:
        curves = learning_curves(s, "learn")
        fig, notes = build_figure(s, "learning", sweep="learn")
    baseline = curves[curves["method"] == "Baseline"]
    assert sorted(baseline["env_steps"].unique()) == [2 * 16 * 32, 4 * 16 * 32]  # after iterations 2 and 4
    assert sorted(baseline["wall_s"].unique()) == [3.0, 6.0]  # 1.5 s per iteration, summed
    steps_ax, wall_ax = fig.axes
    lines = {line.get_label(): line for line in steps_ax.get_lines() if not line.get_label().startswith("_")}
    assert set(lines) == {"Baseline, along (2 seeds)", "Dense, along (1 seed)"}
    assert list(lines["Baseline, along (2 seeds)"].get_ydata()) == [15.0, 40.0]  # the seeds' mean
    assert len(steps_ax.collections) == 1 and len(wall_ax.collections) == 1  # one band: only Baseline has 2 seeds
    assert notes == ["3 runs with a validation curve"]


def _learning_figure(url: str) -> tuple[Any, set[str]]:
    """The learning figure of sweep "learn" and its lines' legend labels."""
    with open_store(url) as store, store.session() as s:
        fig, _ = build_figure(s, "learning", sweep="learn")
    return fig, {line.get_label() for line in fig.axes[0].get_lines() if not line.get_label().startswith("_")}


def test_the_learning_figure_tells_apart_runs_of_one_method_trained_with_other_settings(tmp_path):
    url = f"sqlite:///{tmp_path / 'r.sqlite'}"
    recipe = (("init_noise_std", 0.5), ("entropy_coef", 0.0))
    _store_curves(
        url,
        tmp_path / "runs",
        {
            ("baseline", 0, recipe): [40.0, 70.0],
            ("baseline", 1, recipe): [50.0, 72.0],
            ("baseline", 0, (("total_steps", 99_840),)): [10.0, 30.0],  # the budget alone: same settings
            ("dense", 0): [5.0, 6.0],
        },
    )
    fig, labels = _learning_figure(url)
    assert labels == {
        "Baseline, along, ppo.entropy_coef=0.0, ppo.init_noise_std=0.5 (2 seeds)",
        "Baseline, along, ppo.entropy_coef=0.005, ppo.init_noise_std=1.0 (1 seed)",
        "Dense, along (1 seed)",
    }


def test_the_learning_figure_writes_tuned_values_short_and_keeps_its_panels_wide(tmp_path):
    """A tuned training's exact floats (Optuna's draws) would make a legend wider than the figure and
    squeeze the panels to nothing: the legend writes them to 4 significant digits, below the panels."""
    url = f"sqlite:///{tmp_path / 'r.sqlite'}"
    tuned = (("learning_rate", 0.0008017462433018334), ("init_noise_std", 0.30326369610668646))
    _store_curves(url, tmp_path / "runs", {("baseline", 0): [10.0, 30.0], ("baseline", 0, tuned): [20.0, 40.0]})
    fig, labels = _learning_figure(url)
    assert labels == {
        "Baseline, along, ppo.init_noise_std=0.3033, ppo.learning_rate=0.0008017 (1 seed)",
        "Baseline, along, ppo.init_noise_std=1.0, ppo.learning_rate=0.001 (1 seed)",
    }
    fig.canvas.draw()
    assert len(fig.legends) == 1 and all(ax.get_position().width > 0.3 for ax in fig.axes)


def test_the_learning_figure_without_curves_names_what_fills_it(tmp_path):
    url = f"sqlite:///{tmp_path / 'r.sqlite'}"
    with open_store(url) as store, store.session() as s, pytest.raises(UserError, match="validation.every > 0"):
        build_figure(s, "learning")
