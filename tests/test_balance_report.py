"""The chapter 5 table and Figures 5.5-5.19 from synthetic `balance` runs stored the way the coordinator
stores them (a real SQLite file, real trace files as artifacts): the numbers equal the stored
metrics, missing paradigms are named, the thesis' outcomes with --paper, every format, every figure,
and the CLI; the transcribed captions and outcomes against the thesis text."""

from __future__ import annotations

import hashlib
import json
import re
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

from ballbot_lab.balance import trace
from ballbot_lab.balance.trace import TRACE_ARTIFACT, BalanceTrace
from ballbot_lab.cli.main import app
from ballbot_lab.core.errors import UserError
from ballbot_lab.core.results import Artifact, JobResult
from ballbot_lab.core.spec import canonical_json, spec_to_dict
from ballbot_lab.dispatch.core import store_result
from ballbot_lab.experiments import spec_from_dict
from ballbot_lab.report import balance, ch5_figures
from ballbot_lab.report.balance import (
    BALANCE_SWEEP,
    THESIS_OUTCOMES,
    balance_results,
    balance_table,
)
from ballbot_lab.report.ch5_figures import (
    CAPTIONS,
    FIGURE_IDS,
    FIGURES,
    ch5_figure,
    parse_figure,
)
from ballbot_lab.report.figures import save_figure
from ballbot_lab.report.format import FORMATS, render
from ballbot_lab.report.tables import TABLES, build_table
from ballbot_lab.store import open_store
from ballbot_lab.store import runs as store_runs

THESIS = Path(__file__).resolve().parents[2] / "shared" / "seeds" / "000_db02c05c04cbd4fd.txt"
SWEEP = "ch5-quick"

# (paradigm, controller, seed) -> eval scalars; first_10deg_s left out where the tilt never reached 10 deg
RUNS = {
    ("planar", "ppo", 0): {
        "balanced_s": 40.0,
        "survived": 1.0,
        "fell": 0.0,
        "saturated": 0.0,
        "max_tilt_deg": 4.0,
        "rms_tilt_deg": 2.0,
        "drift_m": 0.5,
        "speed_mps": 0.02,
        "smoothness": 0.02,
        "episodes": 2.0,
    },
    ("planar", "ppo", 1): {
        "balanced_s": 30.0,
        "survived": 0.5,
        "fell": 0.5,
        "saturated": 0.0,
        "max_tilt_deg": 8.0,
        "rms_tilt_deg": 3.0,
        "drift_m": 1.5,
        "speed_mps": 0.04,
        "smoothness": 0.04,
        "first_10deg_s": 29.0,
        "episodes": 2.0,
    },
    ("sphere_rollers", "ppo", 0): {
        "balanced_s": 0.7,
        "survived": 0.0,
        "fell": 0.0,
        "saturated": 0.5,
        "flagged": 0.5,
        "max_tilt_deg": 12.0,
        "rms_tilt_deg": 9.0,
        "drift_m": 0.05,
        "smoothness": 0.3,
        "first_10deg_s": 0.6,
        "episodes": 2.0,
    },
    ("aniso_capsules", "ppo", 0): {
        "balanced_s": 40.0,
        "survived": 1.0,
        "fell": 0.0,
        "saturated": 0.0,
        "max_tilt_deg": 1.5,
        "rms_tilt_deg": 0.5,
        "drift_m": 0.2,
        "smoothness": 0.001,
        "episodes": 2.0,
    },
    ("planar", "lqr", 0): {
        "balanced_s": 40.0,
        "survived": 1.0,
        "fell": 0.0,
        "saturated": 0.0,
        "max_tilt_deg": 0.9,
        "rms_tilt_deg": 0.3,
        "drift_m": 0.1,
        "smoothness": 0.0005,
        "episodes": 2.0,
    },
}
WALL_S = {("planar", 0): 1200.0, ("planar", 1): 1500.0, ("sphere_rollers", 0): 600.0, ("aniso_capsules", 0): 900.0}
STEPS = 100
DT = 0.02


def _trace(path: Path, paradigm: str, seed: int) -> None:
    rng = np.random.default_rng(seed)
    e, t = 2, STEPS
    time = np.arange(t) * DT
    length = np.array([t, t // 2])

    def nan_past(x):
        x = np.array(x, float)
        x[1, length[1] :] = np.nan
        return x

    actions = np.clip(rng.normal(0, 0.3, (e, t, 3)), -1, 1)
    commanded = 20.0 * actions
    names = ("ball_roll", "ball_pitch", "ball_yaw") if paradigm == "planar" else ("wheel_0", "wheel_1", "wheel_2")
    trace.save(
        path,
        BalanceTrace(
            t=time,
            tilt_deg=nan_past(5 + rng.normal(0, 1, (e, t))),
            speed_xy=nan_past(np.abs(rng.normal(0, 0.1, (e, t)))),
            yaw_rate=nan_past(rng.normal(0, 0.2, (e, t))),
            actions=nan_past(actions),
            commanded=nan_past(commanded),
            measured=nan_past(commanded + rng.normal(0, 0.5, (e, t, 3))),
            ball_xy=nan_past(rng.normal(0, 0.1, (e, t, 2))),
            gravity=nan_past(np.broadcast_to([0.0, 0.0, -1.0], (e, t, 3))),
            qpos=nan_past(rng.normal(0, 0.1, (e, t, 7))),
            reward=nan_past(rng.normal(0, 1, (e, t))),
            length=length,
            ended=("time_out", "fell"),
            action_names=names,
            paradigm=paradigm,
            control_dt=DT,
        ),
    )


def _stored_json(spec, before_version_2: bool) -> str:
    """The spec JSON a run stores; `before_version_2`: as a run stored before `model_version` existed."""
    if not before_version_2:
        return canonical_json(spec)
    data = spec_to_dict(spec)
    del data["model_version"]
    return json.dumps({"kind": "balance", "spec": data}, sort_keys=True, separators=(",", ":"))


def _store_runs(
    url: str,
    root: Path,
    runs: dict,
    sweep: str = SWEEP,
    *,
    before_version_2: bool = False,
    fields: dict[tuple, dict] | None = None,
) -> dict[tuple, str]:
    """Register `runs` as one sweep and store each result as the coordinator does; their ids. The specs'
    test episodes are 40 s, the length the synthetic metrics below were written for; `fields` adds spec
    fields to some runs (by key)."""
    ids = {}
    with open_store(url) as store:
        texts = {
            key: _stored_json(
                spec_from_dict(
                    "balance",
                    {
                        "paradigm": key[0],
                        "controller": key[1],
                        "seed": key[2],
                        "eval": {"duration_s": 40.0},
                        **(fields or {}).get(key, {}),
                    },
                ),
                before_version_2,
            )
            for key in runs
        }
        with store.session() as s:
            sweep_id = store_runs.upsert_sweep(s, sweep, f"sweeps/{sweep}.toml", "")
            store_runs.register_runs(
                s, sweep_id, [(hashlib.sha256(t.encode()).hexdigest()[:16], "balance", t) for t in texts.values()]
            )
        for key, values in runs.items():
            paradigm, controller, seed = key
            rid = ids[key] = hashlib.sha256(texts[key].encode()).hexdigest()[:16]
            with store.session() as s:
                assert store_runs.claim_run(s, rid, host="test", pid=1)
            run_dir = root / rid
            run_dir.mkdir(parents=True)
            path = run_dir / f"{TRACE_ARTIFACT}.npz"
            _trace(path, paradigm, seed)
            data = path.read_bytes()
            metrics = [(f"eval/{k}", 0, v) for k, v in values.items()]
            metrics += [("eval/episode_balanced_s", i, values["balanced_s"]) for i in range(2)]
            if controller == "ppo":
                metrics += [("train/wall_s", 0, WALL_S.get((paradigm, seed), 60.0)), ("train/iterations", 0, 60.0)]
                metrics += [("train/episode/return", i, 10.0 + i + seed) for i in range(3, 60)]
                metrics += [("train/reward/mean", i, 0.5) for i in range(60)]
            artifact = Artifact(TRACE_ARTIFACT, path, hashlib.sha256(data).hexdigest(), len(data))
            store_result(store, rid, JobResult(metrics=metrics, artifacts=[artifact]), root)
    return ids


@pytest.fixture(scope="module")
def stored(tmp_path_factory) -> tuple[str, Path, dict[tuple, str]]:
    root = tmp_path_factory.mktemp("ch5")
    url = str(root / "results.sqlite")
    ids = _store_runs(url, root / "runs", RUNS)
    return url, root, ids


def _table(url: str, paper: bool = False, sweep: str | None = None):
    with open_store(url, create=False) as store, store.session() as s:
        return build_table(s, "balance", sweep=sweep, paper=paper)


def _rows(frame) -> dict[tuple[str, str], dict]:
    return {(r["Paradigm"], r["Controller"]): r for r in frame.to_dict("records")}


def _pm(values: list[float], fmt: str) -> str:
    v = np.array(values)
    return format(v.mean(), fmt) if len(v) == 1 else f"{format(v.mean(), fmt)} +- {format(v.std(), fmt)}"


# --------------------------------------------------------------------------- the table


def test_table_rows_equal_the_stored_metrics(stored):
    url, _, _ = stored
    assert "balance" in TABLES
    report = _table(url)
    frame = report.frame
    assert list(frame.columns) == [
        "Paradigm",
        "Controller",
        "Runs (seeds)",
        "Balanced (s)",
        "Ended by (time-out / fell / saturated)",
        "First 10 deg (s)",
        "Max tilt after 5 s (deg)",
        "RMS tilt (deg)",
        "Drift (m)",
        "Speed after 10 s (m/s)",
        "Smoothness",
        "Training (min)",
    ]
    assert [tuple(r) for r in frame[["Paradigm", "Controller"]].itertuples(index=False)] == [
        ("planar", "PPO"),
        ("sphere_rollers", "PPO"),
        ("aniso_capsules", "PPO"),
        ("ideal_omni", "PPO"),
        ("planar_fixed", "PPO"),
        ("planar", "LQR (planar design)"),
        ("aniso_capsules", "LQR (planar design)"),
        ("ideal_omni", "LQR (planar design)"),
        ("planar_fixed", "LQR (planar design)"),
    ]
    rows = _rows(frame)
    planar = rows[("planar", "PPO")]
    a, b = RUNS[("planar", "ppo", 0)], RUNS[("planar", "ppo", 1)]
    assert planar["Runs (seeds)"] == "2 (0, 1)"
    assert planar["Balanced (s)"] == f"{_pm([a['balanced_s'], b['balanced_s']], '.1f')} of 40" == "35.0 +- 5.0 of 40"
    assert planar["Ended by (time-out / fell / saturated)"] == "3 / 1 / 0"
    assert planar["First 10 deg (s)"] == "29.00 (1 of 2 runs)"
    assert planar["Max tilt after 5 s (deg)"] == _pm([4.0, 8.0], ".2f") == "6.00 +- 2.00"
    assert planar["RMS tilt (deg)"] == "2.50 +- 0.50"
    assert planar["Drift (m)"] == "1.000 +- 0.500"
    assert planar["Speed after 10 s (m/s)"] == "0.030 +- 0.010"
    assert planar["Smoothness"] == _pm([0.02, 0.04], ".3g") == "0.03 +- 0.01"
    assert planar["Training (min)"] == _pm([20.0, 25.0], ".1f") == "22.5 +- 2.5"
    sphere = rows[("sphere_rollers", "PPO")]
    assert sphere["Speed after 10 s (m/s)"] == "-"  # it fell before 10 s: no speed stored
    assert (
        sphere["Balanced (s)"],
        sphere["Ended by (time-out / fell / saturated)"],
        sphere["First 10 deg (s)"],
        sphere["Training (min)"],
    ) == ("0.7 of 40", "0 / 0 / 1", "0.60", "10.0")
    aniso = rows[("aniso_capsules", "PPO")]
    assert (aniso["First 10 deg (s)"], aniso["Smoothness"], aniso["Max tilt after 5 s (deg)"]) == (
        "never",
        "0.001",
        "1.50",
    )
    lqr = rows[("planar", "LQR (planar design)")]
    assert (lqr["Training (min)"], lqr["RMS tilt (deg)"], lqr["Runs (seeds)"]) == ("none (designed)", "0.30", "1 (0)")


def test_missing_paradigms_are_named_with_the_sweep(stored):
    url, _, _ = stored
    report = _table(url)
    rows = _rows(report.frame)
    lqr = "LQR (planar design)"
    for key in (("ideal_omni", "PPO"), ("planar_fixed", "PPO"), ("aniso_capsules", lqr), ("planar_fixed", lqr)):
        assert rows[key]["Runs (seeds)"] == "no run stored"
        assert set(rows[key].values()) - {"no run stored", *key} == {"-"}
    note = next(n for n in report.notes if n.startswith("No runs stored"))
    assert BALANCE_SWEEP in note and "ideal_omni PPO" in note and "aniso_capsules LQR" in note
    assert "planar_fixed PPO" in note and "planar PPO" not in note
    assert any(n.startswith("1 test episode ended flagged") for n in report.notes)


def test_results_frame_is_one_row_per_run_and_the_sweep_restricts(stored, tmp_path):
    url, _, ids = stored
    with open_store(url, create=False) as store, store.session() as s:
        results = balance_results(s)
        assert set(results["run_id"]) == set(ids.values())
        assert balance_results(s, SWEEP).shape == results.shape
        with pytest.raises(UserError, match="nope"):
            balance_results(s, "nope")
    empty = balance_table(results.iloc[:0], paper=False)
    assert set(empty[1]["Runs (seeds)"]) == {"no run stored"}


def test_a_row_averages_the_seeds_of_one_training_only(tmp_path):
    url = str(tmp_path / "results.sqlite")
    runs = {key: RUNS[key] for key in (("planar", "ppo", 0), ("planar", "ppo", 1))}
    runs[("planar", "ppo", 2)] = {**RUNS[("planar", "ppo", 0)], "balanced_s": 5.0}
    runs[("planar", "lqr", 0)] = RUNS[("planar", "ppo", 0)]
    runs[("planar", "lqr", 1)] = RUNS[("planar", "ppo", 1)]
    budget = {"ppo": {"total_steps": 12345}}
    _store_runs(url, tmp_path / "runs", runs, fields={("planar", "ppo", 2): budget, ("planar", "lqr", 1): budget})
    report = _table(url)
    rows = _rows(report.frame)
    ppo, lqr = rows[("planar", "PPO")], rows[("planar", "LQR (planar design)")]
    assert ppo["Runs (seeds)"] == "2 (0, 1)" and ppo["Balanced (s)"].startswith("35.0 +-")
    assert lqr["Runs (seeds)"] == "2 (0, 1)"  # the LQR reads no ppo field: one design
    assert [n for n in report.notes if "different trainings" in n] == [
        "planar PPO: runs of 2 different trainings; counted those with ppo.total_steps=49152000 (2 seeds), "
        "left out 1 trained with ppo.total_steps=12345; pick one with --sweep."
    ]


def test_a_speed_from_only_some_runs_says_how_many(tmp_path):
    """A run whose test episodes all ended before 10 s stores no speed: the cell averages the others
    and says so, as First 10 deg does."""
    url = str(tmp_path / "results.sqlite")
    early = {**RUNS[("sphere_rollers", "ppo", 0)], "balanced_s": 1.0}
    late = {**RUNS[("planar", "ppo", 0)], "speed_mps": 0.009}
    _store_runs(url, tmp_path / "runs", {("sphere_rollers", "ppo", 0): early, ("sphere_rollers", "ppo", 1): late})
    sphere = _rows(_table(url).frame)[("sphere_rollers", "PPO")]
    assert sphere["Speed after 10 s (m/s)"] == "0.009 (1 of 2 runs)"
    assert sphere["First 10 deg (s)"] == "0.60 (1 of 2 runs)"
    assert sphere["Runs (seeds)"] == "2 (0, 1)"


def test_equal_values_print_a_zero_spread():
    """Three LQR runs repeat one result: their spread is 0, not the 1e-22 of rounding in np.std."""
    v = pd.Series([9.22e-07] * 3)
    assert np.std(v.to_numpy()) > 0  # the mean of three equal values is off by one rounding
    assert balance._pm(v, ".3g") == "9.22e-07 +- 0"
    assert balance._pm(pd.Series([1.0, 3.0]), ".1f") == "2.0 +- 1.0"


def test_paper_rows_carry_the_thesis_outcomes(stored):
    url, _, _ = stored
    report = _table(url, paper=True)
    labels = list(report.frame["Paradigm"])
    assert labels[:8] == [
        "planar",
        "planar (thesis 5.3.1)",
        "sphere_rollers",
        "sphere_rollers (thesis 5.3.2)",
        "aniso_capsules",
        "aniso_capsules (thesis 5.3.3)",
        "ideal_omni",
        "ideal_omni (thesis)",
    ]
    rows = {r["Paradigm"]: r for r in report.frame.to_dict("records")}
    assert rows["sphere_rollers (thesis 5.3.2)"]["First 10 deg (s)"] == "0.6"
    assert rows["aniso_capsules (thesis 5.3.3)"]["Training (min)"] == "94"
    assert rows["ideal_omni (thesis)"]["Runs (seeds)"] == "(ours: not in the thesis)"
    text = "\n".join(report.notes)
    for paradigm, outcome in THESIS_OUTCOMES.items():
        assert (outcome.summary if outcome else f"{paradigm}: ours") in text
    assert rows["planar_fixed (thesis)"]["Runs (seeds)"] == "(ours: not in the thesis)"
    assert len(_table(url).frame) == 9


def test_a_planar_run_stored_before_the_hinge_chain_counts_as_planar_fixed(tmp_path):
    # Stored before model_version 2, "planar" was the trunk-fixed model: the table and the figures
    # must show it as planar_fixed (and its test as the 40 s it ran), not as the thesis' planar.
    url = str(tmp_path / "results.sqlite")
    old = _store_runs(url, tmp_path / "runs", {("planar", "ppo", 0): RUNS[("planar", "ppo", 0)]}, before_version_2=True)
    with open_store(url, create=False) as store, store.session() as s:
        results = balance_results(s)
        assert results[["paradigm", "duration_s"]].values.tolist() == [["planar_fixed", 40.0]]
        rows = _rows(build_table(s, "balance").frame)
        assert rows[("planar_fixed", "PPO")]["Balanced (s)"] == "40.0 of 40"
        assert rows[("planar", "PPO")]["Runs (seeds)"] == "no run stored"
        assert old[("planar", "ppo", 0)] in ch5_figure(s, "balance-planar_fixed-tilt").get_suptitle()
        with pytest.raises(UserError, match="no finished balance run of planar with PPO"):
            ch5_figure(s, "5.5")


@pytest.mark.parametrize("fmt", FORMATS)
def test_every_format_renders(stored, fmt):
    url, _, _ = stored
    report = _table(url, paper=True)
    text = render(report.frame, fmt, report.title, report.notes)
    assert "35.0 +- 5.0" in text and "22.5 +- 2.5" in text
    assert "aniso" in text and ("LQR (planar design)" in text)
    if fmt != "csv":
        assert BALANCE_SWEEP in text


# --------------------------------------------------------------------------- figures


def _lines(ax, label: str):
    return [ln for ln in ax.get_lines() if ln.get_label() == label]


@pytest.mark.parametrize("figure_id", FIGURE_IDS)
def test_every_thesis_figure_builds_and_saves(stored, figure_id, tmp_path):
    url, root, ids = stored
    paradigm, panel = FIGURES[figure_id]
    with open_store(url, create=False) as store, store.session() as s:
        fig = ch5_figure(s, figure_id)
    axes = fig.get_axes()
    assert len(axes) == {"tilt": 1, "motion": 2, "actions": 3, "tracking": 4, "reward": 1}[panel]
    title = fig.get_suptitle()
    source = ids[(paradigm, "ppo", 1 if paradigm == "planar" else 0)]  # the latest run: planar's seed 1
    assert title.startswith(f"Figure {figure_id}:") and source in title
    assert all(ax.get_title() for ax in axes)
    if panel == "reward":
        ax = axes[0]
        raw = _lines(ax, "raw")[0]
        assert list(raw.get_xdata()) == list(range(3, 60))
        np.testing.assert_array_equal(raw.get_ydata(), [10.0 + i + (paradigm == "planar") for i in range(3, 60)])
        assert "mean of the last 25" in ax.get_ylabel() and "episode return" in ax.get_ylabel()
    else:
        stored_trace = trace.load(root / "runs" / source / f"{TRACE_ARTIFACT}.npz")
        main = [_lines(ax, "episode 0")[0] for ax in axes]
        assert all(len(_lines(ax, "other episodes")) == 1 for ax in axes)  # episode 1, lighter
        if panel == "tilt":
            limit = [ln for ln in axes[0].get_lines() if ln.get_linestyle() == "--"]
            assert len(limit) == 1 and set(limit[0].get_ydata()) == {10.0}
            np.testing.assert_array_equal(main[0].get_ydata(), stored_trace.tilt_deg[0])
        if panel == "tracking":
            error = stored_trace.commanded[0] - stored_trace.measured[0]
            for j in range(3):
                np.testing.assert_allclose(main[j].get_ydata(), error[:, j])
            np.testing.assert_allclose(main[3].get_ydata(), np.linalg.norm(error, axis=1))
            short = _lines(axes[0], "other episodes")[0]
            assert len(short.get_xdata()) == STEPS // 2  # episode 1 ended half way
        if panel == "actions":
            np.testing.assert_allclose(main[0].get_ydata(), stored_trace.commanded[0, :, 0])
            limits = [ln for ln in axes[0].get_lines() if ln.get_label() == "action limit (|a| = 1)"]
            assert len(limits) == 1 and np.allclose(limits[0].get_ydata(), 20.0)
            assert ("ball roll" if paradigm == "planar" else "wheel 0") in axes[0].get_title()
        if panel == "motion":
            np.testing.assert_array_equal(main[0].get_ydata(), stored_trace.speed_xy[0])
            np.testing.assert_array_equal(main[1].get_ydata(), stored_trace.yaw_rate[0])
    paths = save_figure(fig, tmp_path / f"figure_{figure_id}")
    assert [p.suffix for p in paths] == [".png", ".pdf"] and all(p.stat().st_size > 0 for p in paths)


def test_figures_by_name_for_any_paradigm_and_controller(stored):
    url, _, ids = stored
    with open_store(url, create=False) as store, store.session() as s:
        fig = ch5_figure(s, "balance-planar-lqr-tracking")
        assert len(fig.get_axes()) == 4 and ids[("planar", "lqr", 0)] in fig.get_suptitle()
        assert len(ch5_figure(s, "balance-aniso_capsules-motion").get_axes()) == 2
        with pytest.raises(UserError, match=re.escape(BALANCE_SWEEP)):
            ch5_figure(s, "balance-ideal_omni-tilt")
    assert parse_figure("balance-ideal_omni-lqr-actions") == (None, "ideal_omni", "lqr", "actions")
    for bad, needle in (
        ("balance-planar-lqr-reward", "no reward panel"),
        ("balance-planr-tilt", "planar"),
        ("balance-planar-tlt", "tilt"),
        ("balance-sphere_rollers-lqr-tilt", "LQR"),
        ("5.20", "5.5"),
    ):
        with pytest.raises(UserError, match=re.escape(needle)):
            parse_figure(bad)


def test_latest_run_is_the_figures_source_and_the_sweep_restricts(tmp_path):
    url, runs = str(tmp_path / "results.sqlite"), tmp_path / "runs"
    first = _store_runs(url, runs, {("aniso_capsules", "ppo", 0): RUNS[("aniso_capsules", "ppo", 0)]})
    later = _store_runs(url, runs, {("aniso_capsules", "ppo", 7): RUNS[("aniso_capsules", "ppo", 0)]}, sweep="other")
    with open_store(url, create=False) as store, store.session() as s:
        assert later[("aniso_capsules", "ppo", 7)] in ch5_figure(s, "5.15").get_suptitle()
        assert first[("aniso_capsules", "ppo", 0)] in ch5_figure(s, "5.15", SWEEP).get_suptitle()
        with pytest.raises(UserError, match="in sweep 'other'"):
            ch5_figure(s, "5.5", "other")


def test_a_changed_trace_file_is_refused(tmp_path):
    planar = ("planar", "ppo", 0)
    ids = _store_runs(str(tmp_path / "results.sqlite"), tmp_path / "runs", {planar: RUNS[planar]})
    path = tmp_path / "runs" / ids[planar] / f"{TRACE_ARTIFACT}.npz"
    path.write_bytes(path.read_bytes() + b"x")
    with open_store(str(tmp_path / "results.sqlite"), create=False) as store, store.session() as s:
        with pytest.raises(UserError, match="checksum"):
            ch5_figure(s, "5.5")
        assert len(ch5_figure(s, "5.9").get_axes()) == 1  # the reward figure reads metrics only


# --------------------------------------------------------------------------- CLI


def test_cli_table_and_figure(stored, tmp_path, monkeypatch):
    url, _, _ = stored
    monkeypatch.chdir(tmp_path)
    runner = CliRunner()
    table = runner.invoke(
        app, ["report", "--table", "balance", "--paper", "--format", "markdown", "--db", url], catch_exceptions=False
    )
    assert table.exit_code == 0, table.output
    assert "| planar | PPO | 2 (0, 1) | 35.0 +- 5.0 of 40 |" in table.output and "thesis 5.3.3" in table.output
    figure = runner.invoke(app, ["report", "--figure", "5.15", "--db", url], catch_exceptions=False)
    assert figure.exit_code == 0, figure.output
    assert (tmp_path / "figures" / "figure_5.15.png").is_file() and (tmp_path / "figures" / "figure_5.15.pdf").is_file()
    named = runner.invoke(app, ["report", "--figure", "balance-planar-lqr-tilt", "--out", "x/tilt", "--db", url])
    assert named.exit_code == 0, named.output
    assert (tmp_path / "x" / "tilt.png").is_file()
    missing = runner.invoke(app, ["report", "--figure", "balance-ideal_omni-reward", "--db", url])
    assert missing.exit_code == 2 and BALANCE_SWEEP in missing.output
    bad = runner.invoke(app, ["report", "--figure", "5.55", "--db", url])
    assert bad.exit_code == 2 and "5.5" in bad.output
    assert "5.19" in runner.invoke(app, ["report", "--help"]).output


# --------------------------------------------------------------------------- transcriptions


def _thesis_text() -> str:
    if not THESIS.is_file():
        pytest.skip(f"thesis text not found at {THESIS} (expected a copy of shared/ beside the repository)")
    return THESIS.read_text(encoding="utf-8")


def _plain(text: str) -> str:
    """The thesis' markup as our transcriptions spell it, whitespace dropped: $10^\\circ$ -> 10°
    (captions) or 10 deg (quotes), $z$ -> z, curly apostrophes straight."""
    text = text.replace("’", "'").replace("$", "").replace("^\\circ", "°")
    return re.sub(r"\s+", "", text)


def test_captions_match_the_thesis_text():
    text = _thesis_text()
    printed = dict(re.findall(r"^Figure (5\.(?:[5-9]|1[0-9])): (.+)$", text, flags=re.MULTILINE))
    assert sorted(printed, key=lambda f: int(f.split(".")[1])) == list(FIGURE_IDS)
    for figure_id, caption in CAPTIONS.items():
        assert _plain(caption) == _plain(printed[figure_id]), figure_id


def _section(text: str, section: str) -> str:
    start = text.index(f"### {section} ")
    end = text.find("\n## ", start)
    nxt = text.find("\n### ", start + 1)
    return text[start : min(e for e in (end, nxt) if e > 0)]


def test_thesis_outcomes_are_quoted_from_their_sections():
    text = _thesis_text()
    number = re.compile(r"\d+(?:\.\d+)?")
    for paradigm, outcome in THESIS_OUTCOMES.items():
        if outcome is None:
            assert paradigm in ("ideal_omni", "planar_fixed")  # ours
            continue
        body = _section(text, outcome.section)
        plain = _plain(body).replace("°", "deg")
        for quote in outcome.quotes:
            assert _plain(quote) in plain, (paradigm, quote)
        printed = set(number.findall(body))
        stated = number.findall(outcome.summary + " " + " ".join(outcome.cells.values()))
        assert stated and set(stated) <= printed, (paradigm, set(stated) - printed)
        assert set(outcome.cells) <= set(balance.COLUMNS)
    assert set(THESIS_OUTCOMES) == set(balance.PARADIGMS)
    assert set(ch5_figures.FIGURES.values()) == {
        (p, panel) for p in ("planar", "sphere_rollers", "aniso_capsules") for panel in ch5_figures.PANELS
    }


def test_reward_curve_line_is_broken_where_iterations_have_no_value():
    from ballbot_lab.report.ch5_figures import broken_at_gaps, reward_figure

    x, y = broken_at_gaps(np.array([0.0, 1.0, 2.0, 40.0, 41.0]), np.array([1.0, 2.0, 3.0, 9.0, 8.0]))
    np.testing.assert_array_equal(x, [0.0, 1.0, 2.0, np.nan, 40.0, 41.0])
    np.testing.assert_array_equal(y, [1.0, 2.0, 3.0, np.nan, 9.0, 8.0])
    assert np.isnan(broken_at_gaps(np.array([0.0, 3.0, 9.0]), np.zeros(3), gap=5.0)[0]).sum() == 1
    fig = reward_figure(np.array([0.0, 1.0, 5.0, 100.0]), np.array([1.0, 2.0, 4.0, 3.0]))
    lines = {line.get_label(): line for line in fig.axes[0].get_lines()}
    assert np.isnan(lines["raw"].get_ydata()).sum() == 2  # after 1 and after 5
    assert np.isnan(next(v for k, v in lines.items() if k.startswith("smoothed")).get_ydata()).sum() == 1
