"""Chapter 3 end to end through the CLI: a policy run, its evaluation, tables, figures and a render."""

from __future__ import annotations

import io
import json
import sqlite3
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

from ballbot_lab.cli.main import app

REFLEX = """
arms = "along"
controller = "reflex"
[sim]
sim_hz = 50.0
control_hz = 50.0
[eval]
episodes = 4
"""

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
total_steps = 512
save_interval = 1
[eval]
episodes = 3
"""


@pytest.fixture()
def runner(tmp_path, monkeypatch) -> CliRunner:
    monkeypatch.chdir(tmp_path)
    (tmp_path / "reflex.toml").write_text(REFLEX)
    (tmp_path / "ppo.toml").write_text(TINY_PPO)
    return CliRunner()


def invoke(runner: CliRunner, *args: str):
    result = runner.invoke(app, list(args), catch_exceptions=False)
    assert result.exit_code == 0, result.output
    return result


def only_run(runner: CliRunner) -> str:
    runs = json.loads(invoke(runner, "runs", "--format", "json").output)
    assert len(runs) == 1 and runs[0]["status"] == "done"
    return runs[0]["id"]


def metric_rows(db: Path, run_id: str, like: str) -> list[tuple[str, int, float]]:
    con = sqlite3.connect(db)
    try:
        return con.execute(
            "SELECT key, step, value FROM metrics WHERE run_id = ? AND key LIKE ? ORDER BY key, step", (run_id, like)
        ).fetchall()
    finally:
        con.close()


def test_reflex_run_evaluates_against_the_free_fall_and_fills_the_tables(runner, tmp_path):
    out = invoke(runner, "train", "reflex.toml").output
    assert "P    along" in out
    rid = only_run(runner)
    db = tmp_path / "results.sqlite"
    episodes = metric_rows(db, rid, "eval/along/episode_max_fz")
    free = metric_rows(db, rid, "free/along/episode_max_fz")
    assert len(episodes) == len(free) == 4
    ((_, _, p_mean),) = metric_rows(db, rid, "reduction/along/mean_max_fz")
    mean_policy = sum(v for _, _, v in episodes) / 4
    mean_free = sum(v for _, _, v in free) / 4
    assert p_mean == pytest.approx((mean_free - mean_policy) / mean_free * 100)

    table = pd.read_csv(io.StringIO(invoke(runner, "report", "--table", "3.5", "--format", "csv").output))
    rows = {r["method"]: r for r in table[table["source"] == "ours"].to_dict("records")}
    reflex = rows["Scripted reflex"]
    assert (reflex["falls"], reflex["seeds"]) == (4, 1)
    assert reflex["mean_max_fz"] == pytest.approx(mean_policy)
    assert reflex["red_mean_max_fz"] == pytest.approx(p_mean)
    assert reflex["red_mean_max_fz_lo"] <= p_mean <= reflex["red_mean_max_fz_hi"]
    assert np.isnan(rows["Baseline"]["mean_max_fz"])  # not measured: empty, and a note naming the sweep
    text = invoke(runner, "report", "--table", "3.5").output
    assert "sweeps/ch3-quick.toml" in text and "4 x 1" in text

    again = invoke(runner, "evaluate", rid[:8], "--episodes", "2").output
    assert "P    along" in again
    assert len(metric_rows(db, rid, "eval/along/episode_max_fz")) == 2  # replaced, not appended

    figure = invoke(runner, "report", "--figure", "A.1", "--out", "fig/a1").output
    assert (tmp_path / "fig" / "a1.png").stat().st_size > 10_000 and (tmp_path / "fig" / "a1.pdf").exists()
    assert "wrote" in figure

    invoke(runner, "render", rid[:8], "--out", "fall.mp4")
    assert (tmp_path / "fall.mp4").stat().st_size > 2_000 and (tmp_path / "fall.png").exists()


def test_render_and_evaluate_refuse_bad_input(runner):
    invoke(runner, "freefall", "--episodes", "2")
    rid = only_run(runner)
    bad = runner.invoke(app, ["evaluate", rid])
    assert bad.exit_code == 2 and "freefall run" in bad.output
    bad = runner.invoke(app, ["render", rid, "--out", "fall.gif"])
    assert bad.exit_code == 2 and ".mp4" in bad.output
    bad = runner.invoke(app, ["render", rid, "--episode", "5"])
    assert bad.exit_code == 2 and "episodes 0..1" in bad.output
    bad = runner.invoke(app, ["train", "nope.toml"])
    assert bad.exit_code == 2 and "does not exist" in bad.output
    Path("typo.toml").write_text("arms = 'along'\n[ppo]\nnum_env = 8\n")
    bad = runner.invoke(app, ["train", "typo.toml"])
    assert bad.exit_code == 2 and "did you mean 'num_envs'" in bad.output


def test_tiny_ppo_run_trains_exports_and_evaluates(runner, tmp_path):
    invoke(runner, "train", "ppo.toml")
    rid = only_run(runner)
    db = tmp_path / "results.sqlite"
    assert metric_rows(db, rid, "train/iterations")[0][2] == 2
    assert len(metric_rows(db, rid, "eval/along/episode_max_fz")) == 3
    shown = invoke(runner, "show", rid).output
    for name in ("checkpoint", "policy_torchscript", "policy_onnx", "eval_traces/along"):
        assert f"artifact {name}" in shown
    table = pd.read_csv(io.StringIO(invoke(runner, "report", "--table", "3.5", "--format", "csv").output))
    policy = table[(table["method"] == "Policy 12.5 Hz") & (table["source"] == "ours")].iloc[0]
    assert (policy["falls"], policy["seeds"]) == (3, 1)
