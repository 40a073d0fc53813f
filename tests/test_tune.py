"""`tune`: an Optuna study whose trials are ordinary policy runs, on a tiny budget (2 PPO iterations
of 16 robots x 8 steps, 2 validation falls, 1 test fall): trials stored as runs, the best written as
a sweep file of the best trial's run, resume, refusals, and the study's tables kept apart from ours."""

from __future__ import annotations

import math
import shutil
import socket
import sqlite3
import subprocess
import sys
from contextlib import closing
from dataclasses import replace
from pathlib import Path
from typing import Any

import optuna
import pytest
from typer.testing import CliRunner

from ballbot_lab.cli.main import app
from ballbot_lab.core.errors import UserError
from ballbot_lab.dispatch.executors import ExecutorChoice
from ballbot_lab.report.settings import short_value
from ballbot_lab.rl.spec import PPOSpec
from ballbot_lab.store import open_store
from ballbot_lab.store import results as store_results
from ballbot_lab.store import runs as store_runs
from ballbot_lab.studies import tune as tuning
from ballbot_lab.sweep import load_sweep

REPO = Path(__file__).resolve().parents[1]
BASE = """
[base]
arms = "along"
sim = { sim_hz = 200.0, control_hz = 12.5 }
ppo = { num_envs = 16, horizon = 8, minibatch_size = 64, epochs = 1, hidden = [16, 16], save_interval = 1 }
validation = { every = 1, falls = 2 }
eval = { episodes = 1 }
"""
SEARCH = """
[search]
"ppo.learning_rate" = { low = 1e-4, high = 3e-3, log = true }
ppo.entropy_coef = { low = 0.0, high = 0.02 }
"""
TUNE = (
    """
name = "tiny"
seeds = [0]
objective = "validation/reduction"
"""
    + BASE
    + """
[budget]
total_steps = 256
"""
    + SEARCH
    + """
[pruner]
startup_trials = 1
"""
)


def cli(*args: str):
    return CliRunner().invoke(app, list(args), catch_exceptions=False)


def tables(db: Path) -> dict[str, list[tuple]]:
    """Every table of a SQLite file, and the rows of its alembic_version."""
    con = sqlite3.connect(db)
    try:
        names = [n for (n,) in con.execute("SELECT name FROM sqlite_master WHERE type = 'table'")]
        return {n: con.execute(f"SELECT * FROM {n}").fetchall() if n == "alembic_version" else [] for n in names}
    finally:
        con.close()


def load(db: Path, name: str = "tiny") -> optuna.Study:
    return optuna.load_study(study_name=name, storage=f"sqlite:///{db.with_name('results.optuna.sqlite')}")


@pytest.fixture(scope="module")
def study(tmp_path_factory):
    """A 2-trial study through the CLI into a database created (and its alembic_version read) first."""
    root = tmp_path_factory.mktemp("tune")
    (root / "tiny.toml").write_text(TUNE)
    db = root / "results.sqlite"
    open_store(str(db)).close()
    ours_before = tables(db)["alembic_version"]
    result = cli("tune", str(root / "tiny.toml"), "--trials", "2", "--db", str(db), "--out", str(root / "best.toml"))
    return root, db, ours_before, result


def test_a_study_stores_its_trials_as_runs_and_writes_the_best_as_a_sweep_of_its_run(study):
    root, db, _, result = study
    assert result.exit_code == 0, result.output
    trials = load(db).trials
    assert len(trials) == 2 and all(t.state.is_finished() for t in trials)
    with open_store(str(db), create=False) as store, store.session() as s:
        runs = store_runs.list_runs(s, sweep="tiny")
    assert sorted(r.id for r in runs) == sorted(t.user_attrs["runs"][0] for t in trials)
    assert all(r.status == "done" and r.kind == "policy" for r in runs)
    for t in trials:
        assert f"trial {t.number:>3}  run {t.user_attrs['runs'][0]}" in result.output
        assert f"ppo.learning_rate={short_value(t.params['ppo.learning_rate'])} " in result.output  # as legends
        stored = next(r for r in runs if r.id == t.user_attrs["runs"][0]).spec["spec"]["ppo"]
        assert (stored["learning_rate"], stored["entropy_coef"]) == (
            t.params["ppo.learning_rate"],
            t.params["ppo.entropy_coef"],
        )  # the sampled values exactly, through the trials' sweep text

    best = max((t for t in trials if t.state == optuna.trial.TrialState.COMPLETE), key=lambda t: t.value)
    sweep = load_sweep(root / "best.toml")
    assert [r.id for r in sweep.runs] == best.user_attrs["runs"]
    assert sweep.runs[0].spec.ppo.total_steps == 256 and sweep.runs[0].spec.seed == 0
    assert f"best: trial {best.number}" in result.output
    # the objective is the run's best validation score, as stored
    with open_store(str(db), create=False) as store, store.session() as s:
        score = store_results.get_metrics(s, best.user_attrs["runs"][0], "train/best/score")
    assert best.value == score[0][2]
    # each run got the study's completed trials before it trained; a pruned trial's run stopped there
    from ballbot_lab.rl.pruning import read_rule

    for t in trials:
        rule = read_rule(root / "runs" / t.user_attrs["runs"][0] / "train")
        earlier = [u for u in trials[: t.number] if u.state == optuna.trial.TrialState.COMPLETE]
        assert rule is not None and [c for _, c in rule.completed] == [u.intermediate_values for u in earlier]
        with open_store(str(db), create=False) as store, store.session() as s:
            stopped = store_results.get_metrics(s, t.user_attrs["runs"][0], "train/pruned_at")
            iterations = store_results.get_metrics(s, t.user_attrs["runs"][0], "train/iterations")[0][2]
        if t.state == optuna.trial.TrialState.PRUNED:
            assert stopped[0][2] == t.user_attrs["pruned_at"] and iterations == t.user_attrs["pruned_at"] + 1
        else:
            assert stopped == [] and iterations == 2
    # `sweep` of the best file finds its run done: nothing is trained again
    again = cli("sweep", str(root / "best.toml"), "--db", str(db), "--no-progress")
    assert again.exit_code == 0 and "1 already stored, 0 to run" in again.output


def test_the_study_lives_beside_the_database_and_leaves_our_alembic_version_alone(study):
    _, db, ours_before, _ = study
    ours = tables(db)
    assert ours["alembic_version"] == ours_before and len(ours_before) == 1
    assert not {"studies", "trials", "version_info"} & set(ours)
    theirs = tables(db.with_name("results.optuna.sqlite"))
    assert {"studies", "trials", "alembic_version"} <= set(theirs)
    assert theirs["alembic_version"] != ours_before


def test_a_second_study_of_the_same_name_needs_resume_and_resume_needs_the_same_search(study, tmp_path):
    root, db, _, _ = study
    before = load(db).trials
    taken = cli("tune", str(root / "tiny.toml"), "--trials", "3", "--db", str(db))
    assert taken.exit_code == 2
    assert "a study named 'tiny' exists" in taken.output and "--resume" in taken.output
    (tmp_path / "other.toml").write_text(
        TUNE.replace('"ppo.learning_rate" = { low = 1e-4', '"ppo.learning_rate" = { low = 2e-4')
    )
    changed = cli("tune", str(tmp_path / "other.toml"), "--trials", "3", "--resume", "--db", str(db))
    assert changed.exit_code == 2 and "started from another tune file: its search differ" in changed.output
    assert len(load(db).trials) == len(before)
    fresh = tmp_path / "fresh.sqlite"
    nothing = cli("tune", str(root / "tiny.toml"), "--trials", "1", "--resume", "--db", str(fresh))
    assert nothing.exit_code == 2 and "no study named 'tiny' to resume" in nothing.output
    assert not fresh.exists() and not fresh.with_name("fresh.optuna.sqlite").exists()


def test_resume_asks_interrupted_trials_again_and_adds_trials_to_the_same_study(study, tmp_path):
    root, db, _, _ = study
    for name in ("results.sqlite", "results.optuna.sqlite"):
        # through SQLite's backup: a plain copy would miss what is still in the -wal file
        with closing(sqlite3.connect(root / name)) as src, closing(sqlite3.connect(tmp_path / name)) as dst:
            src.backup(dst)
    shutil.copytree(root / "runs", tmp_path / "runs")
    db = tmp_path / "results.sqlite"
    tune = tuning.load_tune(root / "tiny.toml")
    # A call that died with a trial in flight: the trial is running, with trial 0's values.
    st = load(db)
    first = st.trials[0]
    st.enqueue_trial(first.params)
    interrupted = st.ask()
    for p in tune.search:
        p.suggest(interrupted)
    sleeper = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    try:
        st.set_user_attr("coordinator", {"host": socket.gethostname(), "pid": sleeper.pid})
        busy = cli("tune", str(root / "tiny.toml"), "--trials", "4", "--resume", "--db", str(db))
        assert busy.exit_code == 2 and f"being run by process {sleeper.pid}" in busy.output
    finally:
        sleeper.kill()
        sleeper.wait()
    with open_store(str(db), create=False) as store, store.session() as s:
        runs_before = {r.id for r in store_runs.list_runs(s)}

    result = cli(
        "tune", str(root / "tiny.toml"), "--trials", "4", "--resume", "--db", str(db), "--out", str(tmp_path / "b.toml")
    )
    assert result.exit_code == 0, result.output
    assert "1 trial(s) an earlier call left running were asked again" in result.output
    trials = load(db).trials
    assert len(trials) == 5  # 2 + the failed interrupted one + its replacement + one new
    assert trials[interrupted.number].state == optuna.trial.TrialState.FAIL
    again = trials[interrupted.number + 1]
    assert again.user_attrs["replaces"] == interrupted.number and again.params == first.params
    assert again.user_attrs["runs"] == first.user_attrs["runs"]  # the same run: not trained twice
    assert "4 trials finished, 2 this call" in result.output
    with open_store(str(db), create=False) as store, store.session() as s:
        runs_after = {r.id for r in store_runs.list_runs(s)}
        members = store_runs.list_runs(s, sweep="tiny")
    assert len(runs_after - runs_before) == 1 and runs_after - runs_before == set(trials[-1].user_attrs["runs"])
    assert {r.id for r in members} == runs_after


@pytest.mark.parametrize(
    ("edit", "needle"),
    [
        (
            ('"ppo.learning_rate"', '"ppo.learnin_rate"'),
            "unknown key search.ppo.learnin_rate (did you mean 'ppo.learning_rate'?) (line 17)",
        ),
        (("high = 0.02", "high = 0.0"), "search.ppo.entropy_coef: low = 0.0 must be below high = 0.0"),
        (("low = 1e-4", "low = 0.0"), "a log range needs low > 0"),
        (('"validation/reduction"', '"test/reduction"'), "objective = 'test/reduction' is not an objective"),
        ((BASE, ""), "missing [base]"),
        (("num_envs = 16", "num_env = 16"), "unknown key base.ppo.num_env (did you mean 'ppo.num_envs'?)"),
        (("[budget]\ntotal_steps = 256", ""), "missing [budget] total_steps"),
        (("every = 1", "every = 0"), "the objective is the validation"),
        (("ppo.entropy_coef = { low = 0.0", "seed = { low = 0"), "search.seed cannot be searched"),
        (
            ("ppo.entropy_coef = { low = 0.0, high = 0.02 }", '"reward.scale" = { low = -1.0, high = 1.0 }'),
            "reward.scale must be > 0",
        ),
    ],
)
def test_a_bad_tune_file_stops_before_any_work_with_one_line(tmp_path, edit, needle):
    text = TUNE.replace(*edit)
    assert text != TUNE
    (tmp_path / "bad.toml").write_text(text)
    result = cli("tune", str(tmp_path / "bad.toml"), "--trials", "2", "--db", str(tmp_path / "results.sqlite"))
    assert result.exit_code == 2
    assert needle in result.output and result.output.count("\n") == 1, result.output
    assert list(tmp_path.iterdir()) == [tmp_path / "bad.toml"]


def test_tune_refuses_slurm_and_names_the_executors(tmp_path):
    (tmp_path / "tiny.toml").write_text(TUNE)
    result = cli("tune", str(tmp_path / "tiny.toml"), "--executor", "slurm", "--db", str(tmp_path / "r.sqlite"))
    assert result.exit_code == 2 and "local or ray" in result.output
    assert not (tmp_path / "r.sqlite").exists()


def test_integer_fields_get_integer_ranges_and_other_fields_choices(tmp_path):
    search = """
[search]
ppo.epochs = { low = 1, high = 3 }
"reward.variant" = { choices = ["baseline", "dense"] }
"ppo.activation" = { low = 16, high = 32 }
"""
    text = TUNE.replace("epochs = 1, ", "")  # searched instead
    (tmp_path / "t.toml").write_text(text.replace(SEARCH, search))
    with pytest.raises(
        UserError, match=r"search.ppo.activation: ppo.activation is not a number; search it with choices"
    ):
        tuning.load_tune(tmp_path / "t.toml")
    (tmp_path / "t.toml").write_text(
        text.replace(SEARCH, search.replace('"ppo.activation" = { low = 16, high = 32 }', ""))
    )
    tune = tuning.load_tune(tmp_path / "t.toml")
    study = optuna.create_study(direction="maximize")
    trial = study.ask()
    values = {p.name: p.suggest(trial) for p in tune.search}
    assert isinstance(values["ppo.epochs"], int) and values["reward.variant"] in ("baseline", "dense")
    (run,) = tuning.trial_sweep(tune, [values]).runs
    assert (run.spec.ppo.epochs, run.spec.reward.variant) == (values["ppo.epochs"], values["reward.variant"])
    (tmp_path / "t.toml").write_text(text.replace(SEARCH, "[search]\nppo.epochs = { low = 1.5, high = 3 }\n"))
    with pytest.raises(UserError, match="integer field: low and high must be integers"):
        tuning.load_tune(tmp_path / "t.toml")


def test_a_trial_behind_the_median_is_told_pruned_where_it_falls_behind():
    study = optuna.create_study(direction="maximize", pruner=optuna.pruners.MedianPruner(n_startup_trials=1))
    good = study.ask()
    assert tuning.tell_curve(study, good, [(0, 10.0), (1, 20.0), (2, 30.0)], 30.0) is None
    behind = study.ask()
    assert tuning.tell_curve(study, behind, [(0, 12.0), (1, 15.0), (2, 40.0)], 40.0) == 1
    assert study.trials[1].state == optuna.trial.TrialState.PRUNED
    assert study.trials[1].intermediate_values == {0: 12.0, 1: 15.0}  # as if it had been stopped there
    assert study.trials[1].user_attrs["objective"] == 40.0
    assert study.best_trial.number == 0  # a pruned trial is never the best


def _two_completed() -> optuna.Study:
    study = optuna.create_study(
        direction="maximize", pruner=optuna.pruners.MedianPruner(n_startup_trials=2, n_warmup_steps=1)
    )
    for curve in ([(0, 5.0), (1, 10.0), (2, 20.0)], [(0, 1.0), (1, 12.0), (2, 14.0)]):
        assert tuning.tell_curve(study, study.ask(), curve, curve[-1][1]) is None
    return study


@pytest.mark.parametrize(
    ("curve", "where"),
    [
        ([(0, -9.0), (1, 11.5), (2, 30.0)], None),  # step 0 is warm-up; above the medians 11 and 17
        ([(0, 9.0), (1, 10.5), (2, 30.0)], 1),  # below the median 11 at step 1
        ([(0, -5.0), (1, 11.5), (2, 16.0)], 2),  # its best so far below the median 17 at step 2
        ([(0, -5.0), (1, 100.0), (2, 16.0)], None),  # Optuna judges the best so far (100), not the last
    ],
)
def test_a_trials_run_stops_where_the_studys_median_pruner_prunes_it(tmp_path, curve, where):
    from ballbot_lab.rl import pruning

    study = _two_completed()
    pruning.write_rule(pruning.rule_from(2, 1, study.trials), tmp_path)  # what the batch's runs get
    worker = pruning.Pruner(pruning.read_rule(tmp_path))
    assert worker.should_stop(0, math.nan) is False  # a NaN point is left out, as from the trial's curve
    assert next((step for step, v in curve if worker.should_stop(step, v)), None) == where
    assert tuning.tell_curve(study, study.ask(), curve, curve[-1][1]) == where


def test_a_trial_is_pruned_where_one_of_its_runs_was_stopped():
    study = _two_completed()
    curve = [(0, 50.0), (1, 50.0), (2, 50.0)]  # the seeds' mean ahead, one seed stopped at step 1
    assert tuning.tell_curve(study, study.ask(), curve, 50.0, stopped_at=1) == 1
    assert study.trials[-1].state == optuna.trial.TrialState.PRUNED
    assert study.trials[-1].intermediate_values == {0: 50.0, 1: 50.0}


def test_the_objective_is_the_validation_score_of_the_policy_the_test_evaluates():
    from ballbot_lab.falls.spec import EvalSpec, PolicySpec

    rows = [
        [
            ("train/validation/reduction", 0, 1.0),
            ("train/validation/reduction", 1, 5.0),
            ("train/validation/reduction", 2, 3.0),
            ("train/best/score", 0, 5.0),
        ],
        [
            ("train/validation/reduction", 0, 3.0),
            ("train/validation/reduction", 1, math.nan),
            ("train/validation/reduction", 2, 1.0),
            ("train/best/score", 0, 3.0),
        ],
    ]
    best, last = PolicySpec(), PolicySpec(eval=EvalSpec(checkpoint="last"))
    curve, value = tuning._curve_and_objective(rows, [best, best])
    assert curve == [(0, 2.0), (2, 2.0)] and value == 4.0  # seeds' mean; a NaN point left out
    assert tuning._curve_and_objective(rows, [last, last])[1] == 2.0


def test_trials_run_on_ray_in_batches(ray_cluster, tmp_path):
    (tmp_path / "tiny.toml").write_text(TUNE.replace('name = "tiny"', 'name = "tiny-ray"'))
    tune = tuning.load_tune(tmp_path / "tiny.toml")
    store = open_store(str(tmp_path / "results.sqlite"))
    try:
        result = tuning.run_study(tune, store, ExecutorChoice("ray", jobs=2), tmp_path / "runs", trials=2)
        with store.session() as s:
            runs = store_runs.list_runs(s, sweep="tiny-ray")
    finally:
        store.close()
    assert [t.number for t in result.outcomes] == [0, 1] and result.finished == 2
    assert len(runs) == 2 and all(r.status == "done" for r in runs)
    trials = load(tmp_path / "results.sqlite", "tiny-ray").trials
    # asked together: the second started before the first was told
    assert trials[1].datetime_start < trials[0].datetime_complete


def test_on_postgresql_the_study_has_a_schema_of_its_own(pg_url, tmp_path):
    from sqlalchemy import create_engine, text

    (tmp_path / "tiny.toml").write_text(TUNE)
    open_store(pg_url).close()
    engine = create_engine(pg_url)
    try:
        with engine.connect() as c:
            ours_before = c.execute(text("SELECT * FROM public.alembic_version")).all()
        result = cli(
            "tune", str(tmp_path / "tiny.toml"), "--trials", "1", "--db", pg_url, "--out", str(tmp_path / "b.toml")
        )
        assert result.exit_code == 0, result.output
        with engine.connect() as c:
            assert c.execute(text("SELECT * FROM public.alembic_version")).all() == ours_before
            assert c.execute(text(f"SELECT count(*) FROM {tuning.PG_SCHEMA}.trials")).scalar_one() == 1
            assert c.execute(text(f"SELECT * FROM {tuning.PG_SCHEMA}.alembic_version")).all() != ours_before
            public = {n for (n,) in c.execute(text("SELECT tablename FROM pg_tables WHERE schemaname = 'public'"))}
    finally:
        engine.dispose()
    assert "trials" not in public and "runs" in public
    assert [r.id for r in load_sweep(tmp_path / "b.toml").runs] != []
    again = cli("tune", str(tmp_path / "tiny.toml"), "--trials", "1", "--db", pg_url)
    assert again.exit_code == 2 and "--resume" in again.output


def _shipped(name: str) -> list[Any]:
    """The runs of a sweep file the repository ships (sweeps/NAME)."""
    return load_sweep(REPO / "sweeps" / name).runs


def test_the_shipped_study_searches_the_ch3_quick_policy_12_5_hz_along():
    tune = tuning.load_tune(REPO / "sweeps" / "tune-ch3.toml")
    assert tune.name == "tune-ch3" and tune.objective == "validation/reduction"
    assert [p.name for p in tune.search] == [
        "ppo.learning_rate",
        "ppo.entropy_coef",
        "ppo.init_noise_std",
        "reward.scale",
    ]
    assert [(p.low, p.high, p.log) for p in tune.search] == [
        (1e-4, 3e-3, True),
        (0.0, 0.02, False),
        (0.15, 1.5, True),
        (1e-6, 1e-4, True),
    ]
    spec = tuning.trial_sweep(tune, [{p.name: p.low for p in tune.search}]).runs[0].spec
    quick = next(
        r.spec
        for r in _shipped("ch3-quick.toml")
        if r.spec.arms == "along" and r.spec.method == "Policy 12.5 Hz" and r.spec.seed == 0
    )
    assert spec.method == quick.method and spec.sim == quick.sim and spec.reward.variant == quick.reward.variant
    assert (spec.ppo.num_envs, spec.ppo.horizon, spec.ppo.minibatch_size) == (512, 24, 3072)
    base = next(r.spec for r in _shipped("ch3-quick.toml") if r.spec.method == "Baseline")
    assert spec.ppo.iterations == base.ppo.iterations // 4 == 50  # a quarter of ch3-quick's budget
    assert spec.validation.falls == quick.validation.falls == 128
    assert quick.ppo.iterations == 200  # the recipe's (recipe-ch3.toml), which the study does not afford


def test_ch3_quick_policy_12_5_hz_along_runs_are_the_recipes_runs():
    """The recipe's settings live in two files (recipe-ch3.toml, ch3-quick's Policy 12.5 Hz case):
    the same run ids keep them one recipe (docs/training.md, "The laptop recipe")."""
    recipe = {r.id for r in _shipped("recipe-ch3.toml")}
    quick = {r.id for r in _shipped("ch3-quick.toml") if r.spec.arms == "along" and r.spec.method == "Policy 12.5 Hz"}
    assert len(recipe) == 3 and quick == recipe


def _beside_the_recipe(name: str) -> tuple[list[Any], dict[int, Any]]:
    """A comparison sweep's runs: the recipe's own (recipe-ch3.toml, same ids) and, by seed, the
    three others."""
    recipe = {r.id: r.spec for r in _shipped("recipe-ch3.toml")}
    both = {r.id: r.spec for r in _shipped(name)}
    assert set(recipe) < set(both) and len(both) == 6
    return list(recipe.values()), {s.seed: s for rid, s in both.items() if rid not in recipe}


def test_recipe_comparison_holds_the_recipes_runs_and_the_defaults_at_the_same_budget():
    """recipe-ch3-defaults.toml draws the recipe beside Table 3.1's open settings at our defaults
    (`report --figure learning`): the recipe's own runs, and runs that differ from them only in the
    initial std and entropy bonus, at the recipe's budget, validation and seeds."""
    recipe, defaults = _beside_the_recipe("recipe-ch3-defaults.toml")
    for spec in recipe:
        other = defaults[spec.seed]
        assert (other.ppo.init_noise_std, other.ppo.entropy_coef) == (PPOSpec().init_noise_std, PPOSpec().entropy_coef)
        ppo = replace(other.ppo, init_noise_std=spec.ppo.init_noise_std, entropy_coef=spec.ppo.entropy_coef)
        assert replace(other, ppo=ppo) == spec


def test_the_tuned_comparison_differs_from_the_recipe_only_in_the_studys_searched_fields():
    """recipe-ch3-tuned.toml trains the study's best trial at the recipe's budget beside the recipe's
    own runs: per seed, the two specs are equal once the searched fields are set alike, and the
    trial's values lie in the study's ranges."""
    tune = tuning.load_tune(REPO / "sweeps" / "tune-ch3.toml")
    recipe, tuned = _beside_the_recipe("recipe-ch3-tuned.toml")
    for spec in recipe:
        other = tuned[spec.seed]
        drawn = {
            "ppo.learning_rate": other.ppo.learning_rate,
            "ppo.entropy_coef": other.ppo.entropy_coef,
            "ppo.init_noise_std": other.ppo.init_noise_std,
            "reward.scale": other.reward.scale,
        }
        assert set(drawn) == {p.name for p in tune.search}
        assert all(p.low <= drawn[p.name] <= p.high for p in tune.search)
        ppo = replace(
            other.ppo,
            learning_rate=spec.ppo.learning_rate,
            entropy_coef=spec.ppo.entropy_coef,
            init_noise_std=spec.ppo.init_noise_std,
        )
        assert replace(other, ppo=ppo, reward=replace(other.reward, scale=spec.reward.scale)) == spec
        assert other.ppo.iterations == spec.ppo.iterations == 200


def test_ch3_quick_trains_every_method_200_iterations_each_at_its_measured_std():
    """Every ch3-quick policy trains the recipe's budget and validation (docs/training.md, "The along
    table on the laptop": no method's best checkpoint got worse from 100 to 200 iterations); the
    12.5 Hz recipe's std 0.3 is its own (Policy 25 Hz measured worse from it)."""
    runs = [r.spec for r in _shipped("ch3-quick.toml") if r.spec.controller == "ppo"]
    setting = {(s.method, s.ppo.iterations, s.validation.falls, s.ppo.init_noise_std, s.ppo.entropy_coef) for s in runs}
    std_05 = ("Baseline", "Momentum-Based", "Mean-Based", "Dense", "Policy 25 Hz")
    assert setting == {(m, 200, 128, 0.5, 0.0) for m in std_05} | {("Policy 12.5 Hz", 200, 128, 0.3, 0.0)}


def test_ch3_quick_50_hz_along_runs_are_the_200_iteration_probes_runs():
    """The 50 Hz probe (the budget's evidence on along) is ch3-quick's along 50 Hz policies."""
    probe = {r.id for r in _shipped("ch3-50hz-200.toml")}
    quick = {
        r.id
        for r in _shipped("ch3-quick.toml")
        if r.spec.arms == "along" and r.spec.sim.control_hz == 50.0 and r.spec.controller == "ppo"
    }
    assert len(probe) == 12 and quick == probe


def test_ch3_quick_both_bent_is_ch3_quick_s_both_bent_column():
    """sweeps/ch3-quick-both-bent.toml trains ch3-quick's both_bent runs, every method and seed."""
    column = {r.id for r in _shipped("ch3-quick-both-bent.toml")}
    quick = {r.id for r in _shipped("ch3-quick.toml") if r.spec.arms == "both_bent"}
    assert len(column) == 6 * 3 + 1 and quick == column  # the reflex learns nothing: one run, not one per seed


def test_ch3_quick_left_bent_is_ch3_quick_s_left_bent_column():
    """sweeps/ch3-quick-left-bent.toml trains ch3-quick's left_bent runs, every method and seed."""
    column = {r.id for r in _shipped("ch3-quick-left-bent.toml")}
    quick = {r.id for r in _shipped("ch3-quick.toml") if r.spec.arms == "left_bent"}
    assert len(column) == 6 * 3 + 1 and quick == column


def test_tune_has_help_with_an_example_and_is_in_the_readme():
    result = cli("tune", "--help")
    assert result.exit_code == 0 and "Example: ballbot-lab tune" in result.output
    assert all(word in result.output for word in ("[base]", "[budget]", "[search]"))
    assert "ballbot-lab tune" in (REPO / "README.md").read_text()
