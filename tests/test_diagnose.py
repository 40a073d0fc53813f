"""`diagnose`: the evaluation rows it reads (peak F_z body and time, action saturation), its table and
figures on a tiny trained run, and the runs it refuses."""

from __future__ import annotations

import dataclasses
import io
import json
import sqlite3
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

from ballbot_lab.cli.main import app
from ballbot_lab.core.spec import SimSpec, canonical_json, run_id
from ballbot_lab.falls.policy_job import eval_starts, evaluate_controller, free_fall, rollout
from ballbot_lab.falls.spec import EvalSpec, PolicySpec
from ballbot_lab.falls.task import ACT_DIM, FallTask
from ballbot_lab.humanoid.model import load_fall_model
from ballbot_lab.render import RenderError
from ballbot_lab.report import diagnose as diag
from ballbot_lab.store import open_store
from ballbot_lab.store import runs as store_runs

REPO = Path(__file__).resolve().parents[1]

TINY_PPO = """
arms = "along"
seed = 3
[sim]
sim_hz = 200.0
control_hz = 12.5
[ppo]
num_envs = 32
horizon = 8
minibatch_size = 128
epochs = 1
hidden = [32, 32]
total_steps = 768
save_interval = 1
[eval]
episodes = 4
"""


def zero_policy(obs: np.ndarray) -> np.ndarray:
    return np.zeros((len(obs), ACT_DIM))


# ---------------------------------------------------------------------- the evaluation rows
def test_the_evaluation_stores_valid_peak_bodies_times_and_saturation(tmp_path):
    spec = PolicySpec(
        controller="reflex", sim=SimSpec(50.0, 50.0), eval=EvalSpec(episodes=3, test_arms=("along", "left_bent"))
    )
    rows, _ = evaluate_controller(spec, tmp_path, nthread=1)
    by_key: dict[str, dict[int, float]] = {}
    for key, step, value in rows:
        by_key.setdefault(key, {})[step] = value
    fm = load_fall_model(spec.physics)
    damage_bodies = {int(b) for i, b in enumerate(fm.body_ids) if i != fm.ball_index}
    episode_s = spec.physics.max_steps(spec.sim) * fm.model.opt.timestep
    for test in spec.test_arms:
        for prefix in ("eval", "free"):
            fz = by_key[f"{prefix}/{test}/episode_max_fz"]
            bodies = by_key[f"{prefix}/{test}/episode_max_fz_body"]
            times = by_key[f"{prefix}/{test}/episode_max_fz_time"]
            assert set(fz) == set(bodies) == set(times) == {0, 1, 2}  # one row per unflagged fall
            assert set(map(int, bodies.values())) <= damage_bodies  # the ball carries the weight: left out
            assert all(0.0 < t <= episode_s for t in times.values())
        saturation = by_key[f"eval/{test}/saturation"][0]
        joints = by_key[f"eval/{test}/saturation_joint"]
        assert sorted(joints) == list(range(ACT_DIM))
        assert all(0.0 <= v <= 1.0 for v in joints.values())
        assert saturation == pytest.approx(np.mean(list(joints.values())))
        # the reflex swings both shoulders at full speed and holds every other joint
        assert 0.0 < saturation < 1.0
        assert joints[0] > 0 and joints[7] > 0  # the shoulders' sagittal joints
        assert f"free/{test}/saturation" not in by_key


def test_a_zero_policy_never_saturates_and_peaks_where_the_free_fall_does():
    spec = PolicySpec(sim=SimSpec(200.0, 12.5))
    spec = dataclasses.replace(spec, eval=dataclasses.replace(spec.eval, episodes=3))
    task = FallTask(spec, 3, nthread=1, trace_steps=spec.physics.max_steps(spec.sim))
    states = eval_starts(task, spec, "along")
    held = rollout(task, states, zero_policy)
    free = free_fall(task, states, nthread=1)
    rate, per_joint = held.saturation()
    assert rate == 0.0 and not per_joint.any()
    assert np.array_equal(held.max_fz_body, free.max_fz_body)
    assert np.array_equal(held.max_fz_time, free.max_fz_time)
    # |a| >= 1 counts before clipping: 2 on the left arm, 0.99 on the right saturates half
    half = rollout(task, states, lambda obs: np.tile(np.r_[np.full(7, -2.0), np.full(7, 0.99)], (len(obs), 1)))
    rate, per_joint = half.saturation()
    assert rate == 0.5 and per_joint.tolist() == [1.0] * 7 + [0.0] * 7


# ---------------------------------------------------------------------- pure functions
def test_reward_shares_add_up_and_body_ids_get_their_names():
    rows = [("train/reward/mean", it, -0.5) for it in range(10)]
    rows += [("train/reward/r_eb", it, -0.4) for it in range(10)]
    rows += [("train/reward/r_ej", it, -0.1) for it in range(10)]
    rows += [("train/reward/r_em", it, 0.0) for it in range(10)]
    final = diag.final_reward_sizes(diag.reward_term_sizes(rows))
    assert final["term"].tolist() == ["r_eb", "r_ej", "r_em"]  # TERMS order, the total left out
    assert final["share_pct"].tolist() == pytest.approx([80.0, 20.0, 0.0])
    assert final["iterations"].iloc[0] == 1 and final["of_iterations"].iloc[0] == 10
    peaks = [("eval/along/episode_max_fz", 0, 900.0), ("eval/along/episode_max_fz_body", 0, 7.0)]
    peaks += [("eval/along/episode_max_fz_time", 0, 0.7)]
    peaks += [("free/along/episode_max_fz", 0, 1000.0), ("free/along/episode_max_fz_body", 0, 19.0)]
    peaks += [("free/along/episode_max_fz_time", 0, 0.6)]
    episodes = diag.peak_episodes(peaks, "along", {7: "torso_upper", 19: "left_hand"})
    counts = diag.body_counts(episodes)
    assert counts.to_dict("index") == {
        "torso_upper": {"policy": 1, "free fall": 0},
        "left_hand": {"policy": 0, "free fall": 1},
    }


# ---------------------------------------------------------------------- the command
@pytest.fixture(scope="module")
def trained(tmp_path_factory) -> tuple[Path, str]:
    """A tiny PPO run (3 iterations, 4 test falls): the database and the run id."""
    root = tmp_path_factory.mktemp("diagnose")
    (root / "ppo.toml").write_text(TINY_PPO)
    db = root / "results.sqlite"
    invoke("train", str(root / "ppo.toml"), "--db", str(db))
    runs = json.loads(invoke("runs", "--format", "json", "--db", str(db)).output)
    return db, runs[0]["id"]


def invoke(*args: str):
    result = CliRunner().invoke(app, list(args), catch_exceptions=False)
    assert result.exit_code == 0, result.output
    return result


def refused(*args: str) -> str:
    result = CliRunner().invoke(app, list(args))
    assert result.exit_code == 2, result.output
    assert result.output.strip().count("\n") == 0, result.output  # one line
    return result.output


def test_diagnose_prints_the_table_and_writes_the_figures(trained, tmp_path):
    db, rid = trained
    out = tmp_path / "diag"
    result = invoke("diagnose", rid[:8], "--out", str(out), "--db", str(db))
    text = result.output
    assert f"Diagnostics of run {rid}" in text
    for quantity in ("peak F_z body, most often", "peak F_z time, median", "action saturation", "action std"):
        assert quantity in text
    assert "reward term r_eb" in text and "Film strip skipped" not in text
    for name in diag.FIGURES:
        assert (out / f"{name}.png").stat().st_size > 5_000, name
        assert (out / f"{name}.pdf").is_file(), name


def test_diagnose_writes_beside_a_default_folder_and_skips_the_film_without_rendering(trained, tmp_path, monkeypatch):
    db, rid = trained
    monkeypatch.chdir(tmp_path)
    numbers = pd.read_csv(io.StringIO(invoke("diagnose", rid[:8], "--db", str(db), "--format", "csv").stdout))
    assert (tmp_path / "figures" / f"diagnose_{rid}" / "peak_body.png").is_file()
    value = dict(zip(numbers["key"], numbers["policy"]))
    assert int(value["falls"]) == 4 and 0.0 <= float(value["saturation"]) <= 100.0
    shares = [float(value[f"reward_{t}_share"]) for t in ("r_m", "r_eb", "r_ej", "r_em")]
    assert sum(shares) == pytest.approx(100.0)

    def no_gl(*args, **kwargs):
        raise RenderError("offscreen rendering with MUJOCO_GL=egl failed: test")

    monkeypatch.setattr("ballbot_lab.render.render_frames", no_gl)
    with open_store(f"sqlite:///{db}", create=False).session() as s:
        inp = diag.diagnosis_input(s, rid)
    result = diag.diagnose(inp, db.parent / "runs" / rid)
    assert "film_strip" not in result.figures and "peak_body" in result.figures
    assert any(n.startswith("Film strip skipped: offscreen rendering") for n in result.report.notes)


def test_diagnose_refuses_what_it_cannot_diagnose(trained, tmp_path):
    db, rid = trained
    assert "no run with id starting 'zzz'" in refused("diagnose", "zzz", "--db", str(db))
    assert "was tested on along" in refused("diagnose", rid, "--test-arms", "both_bent", "--db", str(db))
    blocker = tmp_path / "a_file"
    blocker.write_text("")
    assert "is a file, not a folder" in refused("diagnose", rid, "--out", str(blocker / "figs"), "--db", str(db))
    assert "--format" in refused("diagnose", rid, "--format", "xml", "--db", str(db))

    other = tmp_path / "other.sqlite"
    with sqlite3.connect(db) as src, sqlite3.connect(other) as dst:
        src.backup(dst)  # a copy that includes what is still in the write-ahead log
    invoke("freefall", "--episodes", "1", "--db", str(other))
    runs = json.loads(invoke("runs", "--format", "json", "--db", str(other)).output)
    freefall = next(r["id"] for r in runs if r["kind"] == "freefall")
    assert "is a freefall run" in refused("diagnose", freefall, "--db", str(other))
    queued = PolicySpec(seed=99)
    store = open_store(f"sqlite:///{other}", create=False)
    with store.session() as s:
        store_runs.register_run(s, run_id(queued), queued.kind, canonical_json(queued))
    assert "is queued" in refused("diagnose", run_id(queued), "--db", str(other))

    con = sqlite3.connect(other)  # as stored before the rows diagnose reads existed
    with con:
        con.execute("DELETE FROM metrics WHERE key LIKE '%saturation%' OR key LIKE '%episode_max_fz_%'")
    con.close()
    assert f"evaluate it again: ballbot-lab evaluate {rid}" in refused("diagnose", rid, "--db", str(other))


def test_diagnose_has_help_with_an_example_and_a_readme_line():
    assert "Example: ballbot-lab diagnose" in invoke("diagnose", "--help").output
    assert "ballbot-lab diagnose" in (REPO / "README.md").read_text()
