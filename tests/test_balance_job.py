"""The chapter 5 job end to end: sweep -> train / LQR -> test episodes -> database -> table, render."""

from __future__ import annotations

import dataclasses
import json
import tomllib
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from ballbot_lab.balance import trace
from ballbot_lab.balance.job import run_balance
from ballbot_lab.balance.metrics import episode_metrics, summary_rows
from ballbot_lab.balance.spec import BalanceSpec
from ballbot_lab.balance.trace import TRACE_ARTIFACT
from ballbot_lab.cli.main import app
from ballbot_lab.experiments import spec_from_dict
from ballbot_lab.sweep import load_sweep

REPO = Path(__file__).resolve().parents[1]
SWEEP = """
name = "tiny-balance"
kind = "balance"
seeds = [0]
[base]
eval = { duration_s = 3.0, settle_s = 1.0 }
ppo = { num_envs = 32, horizon = 8, minibatch_size = 128, total_steps = 512, save_interval = 1 }
[[cases]]
paradigm = "planar"
[[cases]]
paradigm = "planar"
controller = "lqr"
"""


def invoke(runner: CliRunner, *args: str):
    return runner.invoke(app, list(args), catch_exceptions=False)


def test_episode_metrics_by_hand():
    t = np.arange(6) * 0.02
    tilt = np.array([1.0, 2.0, 4.0, 12.0, 3.0, np.nan])
    ball = np.array([[0, 0], [0, 0], [0, 0], [0, 0], [3, 4], [np.nan, np.nan]], float)
    actions = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [np.nan] * 3], float)
    m = episode_metrics(t, tilt, ball, actions, length=4, control_dt=0.02, settle_s=0.04)
    assert m["balanced_s"] == pytest.approx(0.08)
    assert m["max_tilt_deg"] == 12.0  # steps at t >= 0.04: 4, 12, 3
    assert m["rms_tilt_deg"] == pytest.approx(np.sqrt((16 + 144 + 9) / 3))
    assert m["drift_m"] == pytest.approx(5.0)
    assert m["smoothness"] == pytest.approx((1 + 1 + 1) / 3)
    assert m["first_10deg_s"] == pytest.approx(0.06)
    assert "speed_mps" not in m  # no speed given
    t = np.arange(7) * 2.5  # 0 .. 15 s; 5 steps recorded up to 12.5 s: those at 10 and 12.5 s count
    speed = np.array([9.0, 9.0, 9.0, 9.0, 0.1, 0.3, np.nan])
    late = episode_metrics(t, np.ones(7), np.zeros((7, 2)), np.zeros((7, 3)), 5, 2.5, 5.0, speed)
    assert late["speed_mps"] == pytest.approx(0.2)
    early = episode_metrics(t, np.ones(7), np.zeros((7, 2)), np.zeros((7, 3)), 3, 2.5, 5.0, speed)
    assert "speed_mps" not in early  # ended at 7.5 s
    rows = dict(((k, s), v) for k, s, v in summary_rows([m], ["fell"], duration_s=1.0))
    assert rows[("eval/fell", 0)] == 1.0 and rows[("eval/survived", 0)] == 0.0
    assert rows[("eval/episode_max_tilt_deg", 0)] == 12.0


def test_lqr_run_balances_the_planar_model_and_stores_its_trace(tmp_path):
    spec = spec_from_dict(
        "balance", {"paradigm": "planar", "controller": "lqr", "eval": {"duration_s": 10.0, "episodes": 2}}
    )
    result = run_balance(spec, tmp_path)
    rows = {k: v for k, s, v in result.metrics if s == 0}
    assert rows["eval/survived"] == 1.0 and rows["eval/balanced_s"] == pytest.approx(10.0)
    assert rows["eval/max_tilt_deg"] < 1.0 and rows["eval/saturated"] == 0.0
    assert "eval/first_10deg_s" not in rows
    assert not any(k.startswith("train/") for k in rows)
    (artifact,) = result.artifacts
    assert artifact.name == TRACE_ARTIFACT
    stored = trace.load(artifact.path)
    assert stored.tilt_deg.shape == (2, 501) and stored.qpos.shape[:2] == (2, 501)
    assert list(stored.length) == [500, 500] and stored.ended == ("time_out", "time_out")
    assert stored.paradigm == "planar"
    # the tilt the metrics summarise is the one stored
    assert np.nanmax(stored.tilt_deg[:, 250:], axis=1).mean() == pytest.approx(rows["eval/max_tilt_deg"])


def test_same_seed_same_test_episode(tmp_path):
    spec = spec_from_dict(
        "balance", {"paradigm": "ideal_omni", "controller": "lqr", "eval": {"duration_s": 1.0, "settle_s": 0.5}}
    )
    a = run_balance(spec, tmp_path / "a").metrics
    b = run_balance(spec, tmp_path / "b").metrics
    strip = [(k, s, v) for k, s, v in a if k != "eval/wall_s"]
    assert strip == [(k, s, v) for k, s, v in b if k != "eval/wall_s"]


def test_sweep_trains_tests_stores_and_resumes(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "tiny.toml").write_text(SWEEP)
    runner = CliRunner()
    first = invoke(runner, "sweep", "tiny.toml", "--jobs", "1")
    assert first.exit_code == 0, first.output
    runs = json.loads(invoke(runner, "runs", "--format", "json").output)
    assert sorted(r["status"] for r in runs) == ["done", "done"]
    again = invoke(runner, "sweep", "tiny.toml", "--jobs", "1")
    assert again.exit_code == 0 and "2 already stored" in again.output
    table = invoke(runner, "report", "--table", "balance", "--format", "csv")
    assert table.exit_code == 0, table.output
    lines = [ln for ln in table.output.splitlines() if ln.startswith("planar,")]
    assert len(lines) == 2 and "LQR" in lines[1] and "3.0 of 3" in lines[1]
    fig = invoke(runner, "report", "--figure", "5.9")  # the planar policy's training curve
    assert fig.exit_code == 0, fig.output
    assert (tmp_path / "figures" / "figure_5.9.png").is_file()


def test_render_replays_a_stored_test_episode(tmp_path, monkeypatch):
    pytest.importorskip("imageio_ffmpeg")
    monkeypatch.chdir(tmp_path)
    (tmp_path / "lqr.toml").write_text(
        'kind = "balance"\nparadigm = "planar"\ncontroller = "lqr"\neval = { duration_s = 1.0, settle_s = 0.5 }\n'
    )
    runner = CliRunner()
    trained = invoke(runner, "train", "lqr.toml")
    assert trained.exit_code == 0, trained.output
    rid = json.loads(invoke(runner, "runs", "--format", "json").output)[0]["id"]
    out = invoke(runner, "render", rid, "--out", "balance.mp4")
    assert out.exit_code == 0, out.output
    assert (tmp_path / "balance.mp4").stat().st_size > 0 and (tmp_path / "balance.png").is_file()

    # A trace file changed since the run stored it is refused, naming it, unless explicitly trusted,
    # and then the run's history says so.
    path = tmp_path / "runs" / rid / f"{TRACE_ARTIFACT}.npz"
    stored = trace.load(path)
    trace.save(path, dataclasses.replace(stored, reward=stored.reward + 1.0))
    refused = invoke(runner, "render", rid, "--out", "changed.mp4")
    assert refused.exit_code == 2 and str(path) in refused.output and "--trust-changed-artifacts" in refused.output
    assert len(refused.output.strip().splitlines()) == 1 and not (tmp_path / "changed.mp4").exists()
    trusted = invoke(runner, "render", rid, "--out", "changed.mp4", "--trust-changed-artifacts")
    assert trusted.exit_code == 0, trusted.output
    shown = invoke(runner, "show", rid).output
    assert "trusted_changed_artifact: render used artifact eval_trace" in shown


@pytest.mark.parametrize("name", ["ch5.toml", "ch5-quick.toml"])
def test_shipped_sweeps_expand(name):
    sweep = load_sweep(REPO / "sweeps" / name)
    specs = [r.spec for r in sweep.runs]
    rows = {(s.paradigm, s.controller) for s in specs}
    assert rows == {
        ("planar", "ppo"),
        ("sphere_rollers", "ppo"),
        ("aniso_capsules", "ppo"),
        ("ideal_omni", "ppo"),
        ("planar_fixed", "ppo"),
        ("planar", "lqr"),
        ("aniso_capsules", "lqr"),
        ("ideal_omni", "lqr"),
        ("planar_fixed", "lqr"),
    }
    assert all(isinstance(s, BalanceSpec) for s in specs)
    # 40 s training episodes (thesis 5.2.2), 120 s test episodes (its planar policy lasts "about a minute")
    assert {(s.sim.episode_s, s.eval.duration_s) for s in specs} == {(40.0, 120.0)}
    budget = {s.paradigm: (s.ppo.num_envs, s.ppo.iterations) for s in specs if s.controller == "ppo"}
    assert budget["planar_fixed"] == budget["planar"]
    if name == "ch5.toml":
        assert budget["planar"] == (2048, 1000) and budget["sphere_rollers"] == (1024, 2000)
        assert next(s for s in specs if s.paradigm == "aniso_capsules").ppo.total_steps == 4_000_000
    # the quick sweep's policies carry our speed penalty (docs/balance.md, "Balancing in place"); the
    # LQR rows read no reward field, so theirs is the default and their ids stay those stored before
    penalty = -1.0 if name == "ch5-quick.toml" else 0.0
    assert {s.reward.w_v for s in specs if s.controller == "ppo"} == {penalty}
    assert {s.reward.w_v for s in specs if s.controller == "lqr"} == {0.0}
    if name == "ch5-quick.toml":  # three training seeds per row (issue 15, finding 8), eight test starts each
        assert all(sorted(s.seed for s in specs if (s.paradigm, s.controller) == row) == [0, 1, 2] for row in rows)
        assert {s.eval.episodes for s in specs} == {8}
    assert tomllib.loads((REPO / "sweeps" / name).read_text())["kind"] == "balance"


def test_bad_balance_input_names_the_field(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "bad.toml").write_text('kind = "balance"\nparadigm = "sphere_rollers"\ncontroller = "lqr"\n')
    out = invoke(CliRunner(), "train", "bad.toml")
    assert out.exit_code == 2 and "LQR" in out.output and not (tmp_path / "results.sqlite").exists()


def test_learning_rate_schedule_reaches_rsl_rl_and_a_bad_one_is_named(tmp_path, monkeypatch):
    from ballbot_lab.balance.spec import BalancePPOSpec
    from ballbot_lab.falls.spec import PolicySpec
    from ballbot_lab.rl.config import rsl_rl_config

    default = rsl_rl_config(BalanceSpec())["algorithm"]
    assert (default["schedule"], default["learning_rate"]) == ("fixed", 3e-4)
    adaptive = BalanceSpec(ppo=BalancePPOSpec(schedule="adaptive", learning_rate=1e-3, kl_target=0.02))
    assert rsl_rl_config(adaptive)["algorithm"]["schedule"] == "adaptive"
    assert rsl_rl_config(adaptive)["algorithm"]["desired_kl"] == 0.02
    assert rsl_rl_config(PolicySpec())["algorithm"]["schedule"] == "adaptive"  # chapters 3-4 unchanged
    monkeypatch.chdir(tmp_path)
    (tmp_path / "bad.toml").write_text('kind = "balance"\n[ppo]\nschedule = "fixd"\n')
    out = invoke(CliRunner(), "train", "bad.toml")
    assert out.exit_code == 2 and "ppo.schedule" in out.output and "fixed" in out.output
    assert not (tmp_path / "results.sqlite").exists()


def test_linear_schedule_decays_the_rate_each_iteration_and_resumes_on_it(tmp_path):
    from ballbot_lab.balance.job import balance_env
    from ballbot_lab.balance.spec import BalancePPOSpec
    from ballbot_lab.rl.train import train

    def rates(spec, run_dir):
        curves = train(spec, run_dir, nthread=1, env_factory=balance_env).curves
        return [v for name, _, v in sorted(curves, key=lambda row: row[1]) if name == "learning_rate"]

    ppo = dict(num_envs=16, horizon=4, minibatch_size=32, total_steps=256, save_interval=2, learning_rate=1e-3)
    linear = BalanceSpec(paradigm="planar", ppo=BalancePPOSpec(schedule="linear", **ppo))
    assert linear.ppo.iterations == 4
    assert rates(linear, tmp_path / "linear") == pytest.approx([1e-3, 7.5e-4, 5e-4, 2.5e-4])
    fixed = BalanceSpec(paradigm="planar", ppo=BalancePPOSpec(schedule="fixed", **ppo))
    assert rates(fixed, tmp_path / "fixed") == pytest.approx([1e-3] * 4)

    # a 2-iteration training (its own schedule: 1e-3, 5e-4) extended to 4 resumes from its checkpoint
    # and goes on with the 4-iteration schedule
    half = BalanceSpec(paradigm="planar", ppo=BalancePPOSpec(schedule="linear", **{**ppo, "total_steps": 128}))
    train(half, tmp_path / "cut", nthread=1, env_factory=balance_env)
    assert rates(linear, tmp_path / "cut") == pytest.approx([1e-3, 5e-4, 5e-4, 2.5e-4])
