"""`ballbot-lab export` and report/export: one tidy row per (run, key, step) of real free-fall and
scripted-reflex runs, with their factors and units, in CSV and Parquet alike; timestamps in UTC
with their offset; bad input refused with exit 2 and no file; and every key the jobs write is
documented, with its unit, in docs/metrics.md."""

from __future__ import annotations

import io
import json
import sqlite3
from datetime import UTC, datetime, timedelta, timezone
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import torch
from typer.testing import CliRunner

from ballbot_lab.balance.metrics import summary_rows as balance_rows
from ballbot_lab.balance.spec import BalanceSimSpec, BalanceSpec
from ballbot_lab.balance.task import BalanceTask
from ballbot_lab.balance.vecenv import BalanceVecEnv
from ballbot_lab.cli.main import app
from ballbot_lab.core.errors import UserError
from ballbot_lab.core.results import EpisodeRow
from ballbot_lab.core.spec import SimSpec
from ballbot_lab.experiments import physics_id
from ballbot_lab.falls.freefall_job import summary_metrics
from ballbot_lab.falls.spec import PolicySpec
from ballbot_lab.falls.task import FallTask
from ballbot_lab.falls.vecenv import FallVecEnv
from ballbot_lab.poses.job import summary_rows as ch4_rows
from ballbot_lab.report import export as export_module
from ballbot_lab.report.export import COLUMNS, check_export, run_factors, to_csv
from ballbot_lab.report.metric_keys import EPISODE_KEYS, METRIC_KEYS, describe_key, unit_of
from ballbot_lab.store.runs import RunRecord

REPO = Path(__file__).resolve().parents[1]
FALLS = """
name = "falls"
kind = "freefall"
seeds = [0]
[base]
episodes = 2
"""
REFLEX = """
arms = "along"
controller = "reflex"
[sim]
sim_hz = 50.0
control_hz = 50.0
[eval]
episodes = 2
"""


def invoke(runner: CliRunner, *args: str):
    result = runner.invoke(app, list(args), catch_exceptions=False)
    assert result.exit_code == 0, result.output
    return result


@pytest.fixture(scope="module")
def stored(tmp_path_factory) -> Path:
    """A free-fall sweep of one run (2 falls) and a one-off scripted reflex (2 test falls)."""
    root = tmp_path_factory.mktemp("export")
    (root / "falls.toml").write_text(FALLS)
    (root / "reflex.toml").write_text(REFLEX)
    runner = CliRunner()
    with pytest.MonkeyPatch.context() as mp:
        mp.chdir(root)
        invoke(runner, "sweep", "falls.toml")
        invoke(runner, "train", "reflex.toml")
    return root


def _db_rows(db: Path) -> tuple[int, int]:
    con = sqlite3.connect(db)
    try:
        metrics = con.execute("SELECT count(*) FROM metrics").fetchone()[0]
        falls = con.execute("SELECT count(*) FROM freefall_episodes WHERE NOT flagged").fetchone()[0]
        impacts = con.execute(
            "SELECT count(*) FROM freefall_episodes WHERE NOT flagged AND impact_time IS NOT NULL"
        ).fetchone()[0]
    finally:
        con.close()
    return metrics, (len(EPISODE_KEYS) - 1) * falls + impacts


def test_csv_has_one_row_per_run_key_and_step_with_factors_and_units(stored, monkeypatch):
    monkeypatch.chdir(stored)
    out = invoke(CliRunner(), "export").output
    frame = pd.read_csv(io.StringIO(out), keep_default_na=False, na_values=[""])
    assert tuple(frame.columns) == COLUMNS
    metrics, episode_rows = _db_rows(stored / "results.sqlite")
    assert len(frame) == metrics + episode_rows
    assert not frame.duplicated(["run", "key", "step"]).any()
    assert frame["unit"].notna().all(), sorted(set(frame.loc[frame["unit"].isna(), "key"]))  # every key documented

    runs = {r["id"]: r for r in json.loads(invoke(CliRunner(), "runs", "--format", "json").output)}
    falls, reflex = (frame[frame["kind"] == kind] for kind in ("freefall", "policy"))
    f, r = falls.iloc[0], reflex.iloc[0]
    assert (f["method"], f["arms"], f["seed"], f["sweep"]) == ("Free Fall", "along", 0, "falls")
    assert (r["method"], r["arms"], r["seed"], pd.isna(r["sweep"])) == ("Scripted reflex", "along", 0, True)
    assert (r["sim_hz"], r["control_hz"], r["physics_hz"]) == (50.0, 50.0, 400.0)
    assert r["engine"] == "mujoco.batch" and isinstance(r["mujoco"], str) and r["mujoco"][0].isdigit()
    stored_spec = json.loads(
        sqlite3.connect(stored / "results.sqlite")
        .execute("SELECT spec_json FROM runs WHERE id = ?", (r["run"],))
        .fetchone()[0]
    )
    assert r["physics"] == f["physics"] == physics_id("policy", stored_spec["spec"])
    for column in ("started_at", "ended_at"):
        assert frame[column].str.endswith("+00:00").all()
        assert datetime.fromisoformat(r[column]).utcoffset() == timedelta(0)
    shown = datetime.fromisoformat(runs[r["run"]]["started_at"])  # `runs` prints whole seconds
    assert timedelta(0) <= datetime.fromisoformat(r["started_at"]) - shown < timedelta(seconds=1)

    # the numbers are the stored ones, each with its unit
    fall = reflex[(reflex["key"] == "eval/along/episode_max_fz") & (reflex["step"] == 1)].iloc[0]
    value = (
        sqlite3.connect(stored / "results.sqlite")
        .execute(
            "SELECT value FROM metrics WHERE run_id = ? AND key = 'eval/along/episode_max_fz' AND step = 1",
            (r["run"],),
        )
        .fetchone()[0]
    )
    assert fall["value"] == pytest.approx(value, rel=1e-15) and fall["unit"] == "N"
    assert set(reflex.loc[reflex["key"].str.startswith("reduction/"), "unit"]) == {"%"}
    episode = falls[falls["key"] == "episode/max_fz"]
    assert sorted(episode["step"]) == [0, 1] and set(episode["unit"]) == {"N"}
    assert set(falls.loc[falls["key"] == "episode/duration", "unit"]) == {"s"}


def test_parquet_holds_the_same_rows_typed_with_utc_timestamps(stored, tmp_path, monkeypatch):
    monkeypatch.chdir(stored)
    out = tmp_path / "deep" / "all.parquet"
    result = invoke(CliRunner(), "export", "--format", "parquet", "--out", str(out))
    parquet = pd.read_parquet(out)
    csv = pd.read_csv(io.StringIO(invoke(CliRunner(), "export").output))
    assert result.output.strip() == f"wrote {out}: {len(csv)} rows of 2 runs"
    assert tuple(parquet.columns) == COLUMNS and len(parquet) == len(csv)
    assert str(parquet["started_at"].dt.tz) == "UTC" and parquet["step"].dtype == np.int64
    np.testing.assert_array_equal(parquet["value"].to_numpy(), csv["value"].to_numpy())
    assert list(parquet["key"]) == list(csv["key"])
    assert [t.isoformat() for t in parquet["ended_at"]] == list(csv["ended_at"])
    assert not list(out.parent.glob(".*.tmp"))
    invoke(CliRunner(), "export", "--out", str(tmp_path / "all.csv"))
    assert (tmp_path / "all.csv").read_text() == invoke(CliRunner(), "export").output


def test_kind_and_sweep_select_runs(stored, monkeypatch):
    monkeypatch.chdir(stored)
    only = pd.read_csv(io.StringIO(invoke(CliRunner(), "export", "--kind", "freefall").output))
    assert set(only["kind"]) == {"freefall"}
    swept = pd.read_csv(io.StringIO(invoke(CliRunner(), "export", "--sweep", "falls").output))
    assert set(swept["sweep"]) == {"falls"} and set(swept["kind"]) == {"freefall"}


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--format", "xlsx"], "--format 'xlsx': choose one of csv, parquet"),
        (["--kind", "polcy"], "unknown run kind 'polcy'"),
        (["--sweep", "nope"], "no sweep named 'nope'"),
        (["--kind", "balance", "--format", "parquet"], "nothing to export: no finished run of kind balance"),
        (["--db", "missing.sqlite", "--format", "parquet"], "missing.sqlite"),
    ],
)
def test_bad_input_exits_2_with_one_line_and_writes_nothing(stored, tmp_path, monkeypatch, args, message):
    monkeypatch.chdir(tmp_path)
    db = [] if "--db" in args else ["--db", str(stored / "results.sqlite")]
    result = CliRunner().invoke(app, ["export", *db, *args, "--out", "x.parquet"])
    assert result.exit_code == 2
    lines = result.output.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and message in lines[0], result.output
    assert list(tmp_path.iterdir()) == []


def test_parquet_without_pyarrow_names_the_extra(monkeypatch):
    real = export_module.importlib.util.find_spec
    monkeypatch.setattr(
        export_module.importlib.util, "find_spec", lambda name: None if name == "pyarrow" else real(name)
    )
    with pytest.raises(UserError, match=r"ballbot-lab\[parquet\]"):
        check_export("parquet", None)
    check_export("csv", None)


def _record(started: datetime | None) -> RunRecord:
    return RunRecord(
        id="abc",
        kind="freefall",
        spec={"kind": "freefall", "spec": {"arms": "left_bent", "seed": 4}},
        status="done",
        attempts=1,
        error=None,
        host=None,
        pid=None,
        heartbeat_at=None,
        started_at=started,
        ended_at=None,
        created_at=datetime(2026, 1, 1, tzinfo=UTC),
        versions=None,
        run_dir=None,
        sweeps=(),
    )


def test_timestamps_are_utc_with_their_offset_a_naive_one_read_as_utc():
    naive = run_factors(_record(datetime(2026, 3, 4, 5, 6, 7)))
    assert naive["started_at"].isoformat() == "2026-03-04T05:06:07+00:00"
    zoned = run_factors(_record(datetime(2026, 3, 4, 7, 6, 7, tzinfo=timezone(timedelta(hours=2)))))
    assert zoned["started_at"].isoformat() == "2026-03-04T05:06:07+00:00"
    assert (zoned["arms"], zoned["seed"], zoned["method"], zoned["ended_at"]) == ("left_bent", 4, "Free Fall", None)
    frame = pd.DataFrame([{**naive, "key": "episodes", "unit": "count", "step": 0, "value": 1.0}])
    frame["started_at"] = pd.to_datetime(frame["started_at"], utc=True)
    frame["ended_at"] = pd.to_datetime(frame["ended_at"], utc=True)
    assert "2026-03-04T05:06:07+00:00" in to_csv(frame)


# --------------------------------------------------------------------------- the key list


def test_docs_list_every_key_with_its_unit_and_step():
    docs = (REPO / "docs" / "metrics.md").read_text()
    missing = [k.pattern for k in (*METRIC_KEYS, *EPISODE_KEYS) if k.doc_row() not in docs]
    assert missing == []


def test_keys_are_matched_segment_by_segment():
    assert unit_of("eval/left_bent/p95_max_fz") == "N"
    assert unit_of("reduction/mixed/p95_max_fz") == ""  # mixed trains, never tests
    assert unit_of("train/cluster_3/episode/length") == "control steps"
    assert unit_of("pose/624/delta") == "fraction" and unit_of("pose/x/delta") == ""
    assert describe_key("train/reward/mean").meaning.startswith("reward per robot")  # not train/reward/<term>


def test_every_key_the_summary_functions_write_is_documented():
    episode = EpisodeRow(0, 1, "along", 1.0, True, False, None, 10.0, 9.0, "head", 3, 0.5, 1.0, 2.0, 300.0, 0.4)
    rows = summary_metrics([episode])
    rows += balance_rows(
        [
            {
                "balanced_s": 1.0,
                "max_tilt_deg": 2.0,
                "rms_tilt_deg": 1.0,
                "drift_m": 0.1,
                "smoothness": 0.0,
                "first_10deg_s": 0.5,
            }
        ],
        ["fell"],
        40.0,
    )
    rows += ch4_rows(np.array([0.2, -0.1]), np.array([True, False]))
    assert [key for key, _, _ in rows if describe_key(key) is None] == []


@pytest.mark.parametrize("chapter", ["falls", "balance"])
def test_every_training_statistic_of_the_envs_is_documented(chapter):
    """`pop_stats()` keys, stored as `train/<key>` (the trainer's own keys: tests/test_rl.py)."""
    if chapter == "falls":
        env = FallVecEnv(FallTask(PolicySpec(sim=SimSpec(episode_s=0.1)), 2, nthread=1))
    else:
        env = BalanceVecEnv(
            BalanceTask(BalanceSpec(paradigm="planar", sim=BalanceSimSpec(episode_s=0.1)), 2, nthread=1)
        )
    for _ in range(env.max_episode_length):  # every robot's episode ends: the episode/ keys appear
        env.step(torch.zeros(2, env.num_actions))
    keys = [f"train/{key}" for key in env.pop_stats()]
    assert "train/episode/return" in keys
    assert [key for key in keys if describe_key(key) is None] == []
