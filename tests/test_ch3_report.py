"""Tables 3.5-3.12, Figures A.1-A.8 and 3.summary from synthetic results: reductions with their
intervals, row order, missing rows, the thesis' rows with --paper, every output format and the CSV's
numeric columns, the physics guard, figure panels and files; and `ch3_results` from a real SQLite
file: falls paired per seed, the mean over seeds, the choice of physics."""

from __future__ import annotations

import io
from dataclasses import replace
from pathlib import Path

import matplotlib
import numpy as np
import pandas as pd
import pytest
from matplotlib.figure import Figure
from typer.testing import CliRunner

from ballbot_lab.cli.main import app
from ballbot_lab.core import thesis
from ballbot_lab.core.errors import UserError
from ballbot_lab.core.results import JobResult
from ballbot_lab.core.spec import canonical_json, run_id, spec_to_dict
from ballbot_lab.dispatch.core import store_result
from ballbot_lab.experiments import physics_id, spec_from_dict
from ballbot_lab.falls.spec import PolicySpec
from ballbot_lab.humanoid.metrics import HEADERS, METRICS
from ballbot_lab.report.ch3 import (
    EXTRA_METHODS,
    METHODS,
    NUMBER_COLUMNS,
    RESULT_COLUMNS,
    TABLE_IDS,
    ch3_table,
    table_train_test,
)
from ballbot_lab.report.ch3_data import ch3_results
from ballbot_lab.report.ch3_figures import SUMMARY_TABLES, ch3_summary_figure
from ballbot_lab.report.figures import FIGURE_IDS, appendix_a_figure, figure_train_test, save_figure
from ballbot_lab.report.format import FORMATS, Report, render, render_report
from ballbot_lab.report.tables import build_table
from ballbot_lab.store import open_store
from ballbot_lab.store import runs as store_runs

HINT = "sweeps/ch3-quick.toml"
FREE = (8000.0, 8000.0, 6000.0, 7000.0, 7500.0)


PHYSICS = "ph-0000abcd"


def _row(
    method: str,
    values,
    *,
    train="along",
    test="along",
    free=FREE,
    falls=10,
    seeds=1,
    free_episodes=10,
    half_width=5.0,
    physics=PHYSICS,
) -> dict:
    """A result row as `ch3_results` makes it: reductions against `free`, intervals of +- `half_width`."""
    row = {
        "method": method,
        "train": train,
        "test": test,
        "physics": physics,
        "seeds": seeds,
        "falls": falls,
        "episodes": falls * seeds,
        "free_episodes": free_episodes,
    }
    for m, v, f in zip(METRICS, values, free):
        red = (f - v) / f * 100
        row.update(
            {
                m: v,
                f"{m}_lo": 0.9 * v,
                f"{m}_hi": 1.1 * v,
                f"red_{m}": red,
                f"red_{m}_lo": red - half_width,
                f"red_{m}_hi": red + half_width,
                f"free_{m}": f,
            }
        )
    return row


def _results(*rows: dict) -> pd.DataFrame:
    return pd.DataFrame.from_records(list(rows))


def _table(table_id: str, results: pd.DataFrame, paper: bool = False) -> tuple[str, pd.DataFrame, list[str]]:
    report = ch3_table(table_id, results, paper=paper, sweep_hint=HINT)
    return report.title, report.frame, report.notes


def _by_label(frame: pd.DataFrame) -> dict[str, dict]:
    return {r["Method"]: r for r in frame.to_dict("records")}


def test_table_ids_and_configurations():
    assert TABLE_IDS == ("3.5", "3.6", "3.7", "3.8", "3.9", "3.10", "3.11", "3.12")
    assert table_train_test("3.5") == ("along", "along")
    assert table_train_test("3.8") == ("both_bent", "both_bent")
    assert table_train_test("3.10") == ("mixed", "left_bent")
    with pytest.raises(UserError, match="3.5"):
        table_train_test("3.55")


def test_reductions_and_free_fall_row():
    results = _results(_row("Baseline", (2000.0, 2000.0, 3000.0, 7000.0, 9000.0)))
    title, frame, notes = _table("3.5", results)
    assert title.startswith("Table 3.5: ") and "both arms along the body" in title
    rows = _by_label(frame)
    assert rows["Free Fall"][HEADERS["max_force_norm"]] == "8.00e3 N"
    assert rows["Free Fall"]["Episodes"] == "10"
    base = rows["Baseline"]
    assert [base[HEADERS[m]] for m in METRICS] == [
        "2.00e3 N (75.0 % [70.0, 80.0])",
        "2.00e3 N (75.0 % [70.0, 80.0])",
        "3.00e3 N (50.0 % [45.0, 55.0])",
        "7.00e3 N (0.0 % [-5.0, 5.0])",
        "9.00e3 N (-20.0 % [-25.0, -15.0])",
    ]
    assert base["Episodes"] == "10 x 1"
    assert any("95 % bootstrap interval over falls (and training seeds)" in n for n in notes)


def test_cells_show_falls_times_seeds_and_drop_what_is_unknown():
    row = _row("Baseline", (2000.0,) * 5, falls=100, seeds=3)
    row.update({"red_max_fz_best_env_lo": np.nan, "red_max_fz_best_env_hi": np.nan, "red_mean_max_fz": np.nan})
    base = _by_label(ch3_table("3.5", _results(row), paper=False, sweep_hint=HINT).frame)["Baseline"]
    assert base["Episodes"] == "100 x 3"
    assert base[HEADERS["max_fz_best_env"]] == "2.00e3 N (66.7 %)"  # one fall: no interval
    assert base[HEADERS["mean_max_fz"]] == "2.00e3 N"  # no reduction (zero free fall)


def test_rows_of_two_physics_are_refused():
    results = _results(_row("Baseline", (2.0e3,) * 5), _row("Dense", (3.0e3,) * 5, physics="ph-ffff0000"))
    with pytest.raises(UserError, match=r"ph-0000abcd, ph-ffff0000.*--physics"):
        ch3_table("3.5", results, paper=False, sweep_hint=HINT)


def test_row_order_missing_rows_and_extras():
    results = _results(
        _row("Scripted reflex", (1.0e3,) * 5),
        _row("Policy 12.5 Hz", (2.0e3,) * 5),
        _row("Baseline", (3.0e3,) * 5),
        _row("Baseline", (9.9e3,) * 5, test="left_bent"),  # another table's row: ignored
    )
    _, frame, notes = _table("3.5", results)
    assert list(frame["Method"]) == ["Free Fall", *METHODS, "Scripted reflex (extra)"]
    rows = _by_label(frame)
    assert rows["Baseline"][HEADERS["max_force_norm"]] == "3.00e3 N (62.5 % [57.5, 67.5])"
    for missing in ("Momentum-Based", "Mean-Based", "Dense", "Policy 25 Hz"):
        assert set(rows[missing].values()) - {missing} == {"-"}
    note = next(n for n in notes if n.startswith("Missing rows"))
    assert HINT in note and "Momentum-Based" in note and "Baseline" not in note
    assert any(n.startswith("Scripted reflex (extra)") for n in notes)


def test_no_results_at_all():
    title, frame, notes = _table("3.12", pd.DataFrame())
    assert "mixed scenario tested with both arms bent" in title
    assert list(frame["Method"]) == ["Free Fall", *METHODS]
    assert set(frame.drop(columns="Method").to_numpy().ravel()) == {"-"}
    assert any(HINT in n for n in notes)
    assert "Scripted reflex (extra)" not in set(frame["Method"])


def test_paper_rows_carry_the_thesis_numbers():
    results = _results(_row("Dense", (4.0e3,) * 5, train="mixed", test="right_bent"))
    _, frame, notes = _table("3.11", results, paper=True)
    labels = list(frame["Method"])
    expected = ["Free Fall", "Free Fall (thesis)"]
    for m in METHODS:
        expected += [m, f"{m} (thesis)"]
    assert labels == expected
    rows = _by_label(frame)
    published = thesis.CH3_TABLES["3.11"]["rows"]
    assert rows["Free Fall (thesis)"][HEADERS["max_force_norm"]] == "4.55e3 N"
    assert rows["Dense (thesis)"][HEADERS["max_force_norm"]] == "6.94e3 N (-52.63%)"
    assert rows["Policy 12.5 Hz (thesis)"][HEADERS["p95_max_fz"]] == "2.49e3 N (44.54%)"
    assert published["Policy 12.5 Hz"]["reductions"][4] == 44.54
    assert rows["Dense"][HEADERS["max_force_norm"]] == "4.00e3 N (50.0 % [45.0, 55.0])"
    assert any("(thesis)" in n for n in notes)


def test_free_fall_from_rows_that_differ():
    results = _results(
        _row("Baseline", (2.0e3,) * 5, free=(8000.0,) * 5),
        _row("Dense", (2.0e3,) * 5, free=(4000.0,) * 5, free_episodes=20),
    )
    _, frame, notes = _table("3.5", results)
    rows = _by_label(frame)
    assert rows["Free Fall"][HEADERS["mean_max_fz"]] == "6.00e3 N"
    assert rows["Free Fall"]["Episodes"] == "10-20"
    # each reduction against the free fall of its own row's falls
    assert rows["Baseline"][HEADERS["mean_max_fz"]] == "2.00e3 N (75.0 % [70.0, 80.0])"
    assert rows["Dense"][HEADERS["mean_max_fz"]] == "2.00e3 N (50.0 % [45.0, 55.0])"
    assert any("differ" in n and "mean" in n for n in notes)


def test_free_fall_from_identical_rows_takes_the_first_method():
    results = _results(_row("Dense", (2.0e3,) * 5), _row("Baseline", (3.0e3,) * 5))
    _, frame, notes = _table("3.5", results)
    assert _by_label(frame)["Free Fall"][HEADERS["max_force_norm"]] == "8.00e3 N"
    assert any("Baseline row" in n for n in notes)


def test_missing_columns_and_duplicate_rows_are_errors():
    with pytest.raises(ValueError, match="free_episodes"):
        ch3_table(
            "3.5", _results(_row("Baseline", (1.0,) * 5)).drop(columns="free_episodes"), paper=False, sweep_hint=HINT
        )
    with pytest.raises(ValueError, match="Baseline"):
        ch3_table(
            "3.5", _results(_row("Baseline", (1.0,) * 5), _row("Baseline", (2.0,) * 5)), paper=False, sweep_hint=HINT
        )


@pytest.mark.parametrize("fmt", [f for f in FORMATS if f != "csv"])
def test_every_text_format_renders_value_reduction_and_interval(fmt):
    results = _results(
        _row("Baseline", (5600.0, 5600.0, 1800.0, 3500.0, 3000.0), falls=100, seeds=3),
        _row("Scripted reflex", (1.0e3,) * 5),
    )
    out = render_report(ch3_table("3.5", results, paper=True, sweep_hint=HINT), fmt)
    assert "Baseline (thesis)" in out and "Scripted reflex (extra)" in out and "100 x 3" in out
    words = " ".join(out.replace(r"\%", "%").split())  # the terminal wraps long notes
    # LaTeX numbers the table itself: the thesis' number becomes its label
    assert ("tab:3.5" if fmt == "latex" else "Table 3.5") in out
    assert HINT in out and "95 % bootstrap interval over falls (and training seeds)" in words
    percent = r"\%" if fmt == "latex" else "%"
    assert f"5.60e3 N (30.0 {percent} [25.0, 35.0])" in out  # ours
    assert f"5.62e3 N (30.06{percent})" in out  # the thesis' row, as printed


def test_csv_has_one_numeric_column_per_quantity():
    results = _results(
        _row("Baseline", (5600.0, 5600.0, 1800.0, 3500.0, 3000.0), falls=100, seeds=3),
        _row("Scripted reflex", (1.0e3,) * 5),
    )
    report = ch3_table("3.5", results, paper=True, sweep_hint=HINT)
    back = pd.read_csv(io.StringIO(render_report(report, "csv")))
    assert list(back.columns) == list(NUMBER_COLUMNS) and len(back) == len(report.frame)
    rows = {(r["method"], r["source"]): r for r in back.to_dict("records")}
    ours = rows[("Baseline", "ours")]
    assert (ours["falls"], ours["seeds"], ours["physics"]) == (100, 3, PHYSICS)
    assert ours["mean_max_fz"] == 3500.0 and ours["red_mean_max_fz"] == pytest.approx(50.0)
    assert (ours["red_mean_max_fz_lo"], ours["red_mean_max_fz_hi"]) == pytest.approx((45.0, 55.0))
    assert (ours["mean_max_fz_lo"], ours["mean_max_fz_hi"]) == pytest.approx((3150.0, 3850.0))
    paper = rows[("Baseline", "thesis")]
    assert paper["max_force_norm"] == 5.62e3 and paper["red_max_force_norm"] == 30.06
    assert np.isnan(paper["red_max_force_norm_lo"]) and np.isnan(paper["seeds"])
    free = rows[("Free Fall", "ours")]
    assert free["mean_max_fz"] == 7000.0 and np.isnan(free["red_mean_max_fz"]) and free["falls"] == 10
    assert np.isnan(rows[("Dense", "ours")]["mean_max_fz"])  # not measured: empty fields
    assert rows[("Scripted reflex", "ours")]["falls"] == 10


def test_reports_without_numbers_render_their_cells_as_csv():
    frame = pd.DataFrame({"a": ["1 N"], "b": ["x"]})
    assert render_report(Report("t", frame, []), "csv") == render(frame, "csv", "t", [])


# Figures


def _trace(peaks: dict[str, float], steps: int = 50, dt: float = 0.02):
    t = np.linspace(0.0, 1.0, steps)
    fz = np.stack([p * np.exp(-(((t - 0.5) / 0.1) ** 2)) for p in peaks.values()], axis=1)
    return fz, tuple(peaks), dt


def test_figure_ids_and_configurations():
    assert FIGURE_IDS == tuple(f"A.{i}" for i in range(1, 9))
    assert figure_train_test("A.1") == ("along", "along")
    assert figure_train_test("A.4") == ("both_bent", "both_bent")
    assert figure_train_test("A.7") == ("mixed", "right_bent")
    with pytest.raises(UserError):
        figure_train_test("A.9")


def test_figure_panels_bodies_and_missing_runs():
    backend = matplotlib.get_backend()
    traces = {
        "Baseline": _trace({"head": 900.0, "left_hand": 250.0, "right_ear": 40.0}),
        "Dense": _trace({"trunk": 3000.0}),
    }
    fig = appendix_a_figure("A.1", traces)
    assert isinstance(fig, Figure)
    assert matplotlib.get_backend() == backend
    axes = fig.get_axes()
    assert len(axes) == len(METHODS)
    assert [a.get_title().split(" ", 1)[1].split(":")[0] for a in axes] == list(METHODS)
    base = axes[METHODS.index("Baseline")]
    labels = [t.get_text() for t in base.get_legend().get_texts()]
    assert labels == ["head", "left_hand"]  # right_ear peaks at 40 N < 100 N
    assert len(base.get_lines()) == 2
    assert base.get_xlabel() == "time [s]" and base.get_ylabel() == "F_z [N]"
    empty = axes[METHODS.index("Mean-Based")]
    assert not empty.get_lines() and any(t.get_text() == "no run stored" for t in empty.texts)


def test_figure_free_fall_and_extra_panels():
    traces = {"Free Fall": _trace({"trunk": 8000.0}), "Scripted reflex": _trace({"head": 500.0})}
    axes = appendix_a_figure("A.8", traces).get_axes()
    assert len(axes) == 1 + len(METHODS) + len(EXTRA_METHODS)
    assert axes[0].get_title().startswith("Free Fall") and axes[-1].get_title().startswith("Scripted reflex")
    other = appendix_a_figure("A.8", {"Policy 10 Hz": _trace({"head": 500.0})}).get_axes()
    assert len(other) == len(METHODS) + 1 and other[-1].get_title() == "Policy 10 Hz (extra, not in the thesis)"


def test_figure_rejects_bad_traces():
    with pytest.raises(ValueError, match="shape"):
        appendix_a_figure("A.2", {"Baseline": (np.zeros((10, 3)), ("a", "b"), 0.01)})


def test_save_figure_writes_png_and_pdf(tmp_path):
    fig = appendix_a_figure("A.5", {"Baseline": _trace({"head": 900.0})})
    paths = save_figure(fig, tmp_path / "figs" / "figure_A.5")
    assert [p.name for p in paths] == ["figure_A.5.png", "figure_A.5.pdf"]
    assert paths[0].read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert paths[1].read_bytes()[:5] == b"%PDF-"


# Figure 3.summary


def test_summary_figure_panels_bars_intervals_and_thesis_markers(tmp_path):
    results = _results(
        _row("Baseline", (2.0e3,) * 5, falls=100, seeds=3),
        _row("Scripted reflex", (1.0e3,) * 5),
        _row("Dense", (9.0e3,) * 5, train="left_bent", test="left_bent", free=(5.0e3,) * 5),
        _row("Dense", (1.0e3,) * 5, train="mixed", test="along"),  # Table 3.9: not a panel
    )
    fig = ch3_summary_figure(results)
    assert isinstance(fig, Figure) and SUMMARY_TABLES == ("3.5", "3.6", "3.7", "3.8")
    along, left, right, both = fig.get_axes()
    assert along.get_title().startswith("Table 3.5") and both.get_title().startswith("Table 3.8")
    labels = [t.get_text().split("\n")[0] for t in along.get_yticklabels()]
    assert labels == [*METHODS, "Scripted reflex (extra)"]
    assert "100 falls x 3 seeds" in along.get_yticklabels()[0].get_text()
    bars = {round(p.get_width(), 6) for p in along.patches}
    assert bars == {round(100 * (7000.0 - 2000.0) / 7000.0, 6), round(100 * 6.0 / 7.0, 6)}
    assert len(along.collections) >= 2  # one error bar per measured method
    column = METRICS.index("mean_max_fz")
    markers = [line for line in along.get_lines() if line.get_marker() == "D"]
    assert sorted(float(m.get_xdata()[0]) for m in markers) == sorted(
        thesis.CH3_TABLES["3.5"]["rows"][m]["reductions"][column] for m in METHODS
    )
    assert [p.get_width() for p in left.patches] == [pytest.approx(-80.0)]  # more force than the free fall
    for empty in (right, both):
        assert not empty.patches and any(t.get_text() == "no runs stored" for t in empty.texts)
        assert len([line for line in empty.get_lines() if line.get_marker() == "D"]) == len(METHODS)
    assert PHYSICS in fig.get_suptitle()
    paths = save_figure(fig, tmp_path / "figure_3.summary")
    assert paths[0].name == "figure_3.summary.png" and paths[0].stat().st_size > 10_000


def test_summary_figure_without_results_and_with_two_physics():
    axes = ch3_summary_figure(pd.DataFrame(columns=list(RESULT_COLUMNS))).get_axes()
    assert all(any(t.get_text() == "no runs stored" for t in ax.texts) for ax in axes)
    mixed = _results(
        _row("Baseline", (2.0e3,) * 5),
        _row("Dense", (2.0e3,) * 5, test="left_bent", train="left_bent", physics="ph-other"),
    )
    with pytest.raises(UserError, match="--physics"):
        ch3_summary_figure(mixed)


# ch3_results from a real SQLite file

FALLS = 5
FREE_FZ = np.array([6000.0, 7000.0, 8000.0, 9000.0, 10000.0])


def _store(url: str, root: Path, runs: list[tuple[dict | PolicySpec, np.ndarray, set[int]]]) -> list[str]:
    """Store policy runs, one after the other, as the coordinator does: each (spec overrides or the
    spec itself, the policy's max F_z per fall, falls flagged for the policy); the free fall is FREE_FZ."""
    ids = []
    with open_store(url) as store:
        for overrides, policy_fz, flagged in runs:
            spec = (
                overrides
                if isinstance(overrides, PolicySpec)  # as stored, not normalised again
                else spec_from_dict("policy", {"arms": "along", "eval": {"episodes": FALLS}, **overrides})
            )
            rid = run_id(spec)
            with store.session() as s:
                store_runs.register_runs(
                    s, store_runs.upsert_sweep(s, "ch3", "sweeps/ch3.toml", ""), [(rid, "policy", canonical_json(spec))]
                )
            with store.session() as s:
                assert store_runs.claim_run(s, rid, host="test", pid=1)
            metrics = []
            for prefix, fz, skip in (("free", FREE_FZ, set()), ("eval", policy_fz, flagged)):
                metrics += [(f"{prefix}/along/episode_max_fz", i, v) for i, v in enumerate(fz) if i not in skip]
                metrics += [
                    (f"{prefix}/along/episode_max_force_norm", i, 1.1 * v) for i, v in enumerate(fz) if i not in skip
                ]
            store_result(store, rid, JobResult(metrics=metrics), root)
            ids.append(rid)
    return ids


def _results_of(url: str, physics: str | None = None) -> tuple[pd.DataFrame, list[str]]:
    with open_store(url, create=False) as store, store.session() as s:
        return ch3_results(s, "along", "along", physics=physics)


@pytest.fixture(scope="module")
def stored(tmp_path_factory) -> tuple[str, dict[str, str]]:
    root = tmp_path_factory.mktemp("ch3")
    url = str(root / "results.sqlite")
    other = {"physics": {"hz": 800.0}}
    _store(
        url,
        root / "runs",
        [
            ({"seed": 0, "ppo": {"save_interval": 7}}, 0.9 * FREE_FZ, set()),  # replaced by the next run
            ({"seed": 0}, 0.5 * FREE_FZ, set()),
            ({"seed": 1}, 0.7 * FREE_FZ, {3}),  # fall 3 flagged: left out of both seeds
            ({"seed": 0, "controller": "reflex"}, 0.8 * FREE_FZ, set()),
            ({"seed": 0, **other}, 0.1 * FREE_FZ, set()),  # another physics, finished last
            ({"seed": 2, "ppo": {"learning_rate": 5e-4}}, 0.2 * FREE_FZ, set()),  # another training, 1 seed
        ],
    )
    ids = {
        "default": physics_id("policy", spec_to_dict(spec_from_dict("policy", {"arms": "along"}))),
        "other": physics_id("policy", spec_to_dict(spec_from_dict("policy", {"arms": "along", **other}))),
    }
    return url, ids


def test_results_pair_falls_per_seed_and_average_the_seeds(stored):
    url, ids = stored
    results, notes = _results_of(url, physics=ids["default"])
    assert list(results.columns) == list(RESULT_COLUMNS)
    rows = {r["method"]: r for r in results.to_dict("records")}
    assert set(rows) == {"Baseline", "Scripted reflex"}
    base = rows["Baseline"]
    assert (base["seeds"], base["falls"], base["episodes"], base["physics"]) == (2, 4, 8, ids["default"])
    kept = FREE_FZ[[0, 1, 2, 4]]
    assert base["mean_max_fz"] == pytest.approx((0.5 + 0.7) / 2 * kept.mean())
    assert base["red_mean_max_fz"] == pytest.approx(40.0)  # the mean of 50 % and 30 %
    assert base["red_mean_max_fz_lo"] <= 30.0 + 1e-9 and base["red_mean_max_fz_hi"] >= 50.0 - 1e-9
    assert base["free_mean_max_fz"] == pytest.approx(kept.mean()) and base["free_episodes"] == 4
    assert base["max_force_norm"] == pytest.approx(1.1 * 0.6 * kept.max())
    reflex = rows["Scripted reflex"]
    assert (reflex["seeds"], reflex["falls"]) == (1, FALLS)
    # the policy is the free fall x 0.8 on every fall: each resample reduces by 20 % exactly
    assert [reflex[f"red_p95_max_fz{s}"] for s in ("", "_lo", "_hi")] == pytest.approx([20.0] * 3)
    assert any("1 older runs of an already measured (method, seed)" in n for n in notes)
    assert any(
        "Baseline (along -> along): runs of 2 different trainings; counted those with ppo.learning_rate=0.001 "
        "(2 seeds), left out 1 trained with ppo.learning_rate=0.0005; pick one with --sweep." in n
        for n in notes
    )
    assert any("Baseline" in n and "1 falls not measured in all 2 seeds" in n for n in notes)
    assert any(f"Left out: 1 runs of other physics ({ids['other']} (1))" in n for n in notes)


def test_two_trainings_of_one_method_are_never_averaged_as_seeds(tmp_path):
    url = str(tmp_path / "results.sqlite")
    _store(
        url,
        tmp_path / "runs",
        [
            ({"seed": 0, "ppo": {"init_noise_std": 0.5}}, 0.5 * FREE_FZ, set()),
            ({"seed": 1, "ppo": {"init_noise_std": 1.0}}, 0.9 * FREE_FZ, set()),  # one seed each: the latest counts
        ],
    )
    results, notes = _results_of(url)
    rows = {r["method"]: r for r in results.to_dict("records")}
    assert rows["Baseline"]["seeds"] == 1 and rows["Baseline"]["red_mean_max_fz"] == pytest.approx(10.0)
    assert [n for n in notes if "different trainings" in n] == [
        "Baseline (along -> along): runs of 2 different trainings; counted those with ppo.init_noise_std=1.0 "
        "(1 seeds), left out 1 trained with ppo.init_noise_std=0.5; pick one with --sweep."
    ]


def test_a_reflex_stored_under_several_seeds_counts_once(tmp_path):
    """Reflex runs stored before its seed left the run id (one per seed, the same controller on the
    same falls) are one sample, not three seeds; whatever their ppo fields said."""
    url = str(tmp_path / "results.sqlite")
    reflex = spec_from_dict("policy", {"arms": "along", "controller": "reflex", "eval": {"episodes": FALLS}})
    legacy = [replace(reflex, seed=seed) for seed in (2, 0, 1)]
    ppo = replace(reflex, seed=1, ppo=replace(reflex.ppo, init_noise_std=0.5))
    _store(url, tmp_path / "runs", [(spec, 0.8 * FREE_FZ, set()) for spec in [*legacy, ppo]])
    results, notes = _results_of(url)
    (row,) = results.to_dict("records")
    assert (row["method"], row["seeds"], row["falls"]) == ("Scripted reflex", 1, FALLS)
    assert row["red_mean_max_fz"] == pytest.approx(20.0)
    assert "Scripted reflex (along -> along): does not learn, so its runs of seeds 1, 2 repeat seed 0's " in " ".join(
        notes
    )


def test_results_default_to_the_default_specs_physics(stored):
    url, ids = stored
    results, notes = _results_of(url)
    assert set(results["method"]) == {"Baseline", "Scripted reflex"} and set(results["physics"]) == {ids["default"]}
    assert notes[0].startswith(f"Physics {ids['default']} (the default specs'): 400 Hz")
    assert any(f"Left out: 1 runs of other physics ({ids['other']} (1))" in n for n in notes)
    empty, notes = _results_of(url, physics="ph-nothere")
    assert empty.empty and "ph-nothere" in notes[0] and ids["default"] in notes[0]


def test_without_default_physics_runs_the_latest_runs_physics_is_shown(tmp_path):
    url = str(tmp_path / "results.sqlite")
    other = {"physics": {"hz": 800.0}}
    _store(url, tmp_path / "runs", [({"seed": 0, **other}, 0.1 * FREE_FZ, set())])
    results, notes = _results_of(url)
    pid = physics_id("policy", spec_to_dict(spec_from_dict("policy", {"arms": "along", **other})))
    assert list(results["method"]) == ["Baseline"] and set(results["physics"]) == {pid}
    assert results["red_mean_max_fz"].iloc[0] == pytest.approx(90.0)
    assert notes[0].startswith(f"Physics {pid} (that of the most recently finished run): 800 Hz")


def test_table_from_the_database_shows_seeds_and_the_physics_note(stored):
    url, ids = stored
    with open_store(url, create=False) as store, store.session() as s:
        report = build_table(s, "3.5", physics=ids["default"])
    base = _by_label(report.frame)["Baseline"]
    assert base["Episodes"] == "4 x 2" and base[HEADERS["mean_max_fz"]] == "4.65e3 N (40.0 % [30.0, 50.0])"
    assert any(n.startswith(f"Physics {ids['default']}:") for n in report.notes)


def test_cli_draws_the_summary_and_prints_the_table_as_csv(stored, tmp_path):
    url, ids = stored
    runner = CliRunner()
    drawn = runner.invoke(app, ["report", "--figure", "3.summary", "--out", str(tmp_path / "summary"), "--db", url])
    assert drawn.exit_code == 0, drawn.output
    assert "wrote" in drawn.output and (tmp_path / "summary.png").stat().st_size > 10_000
    assert f"Left out: 1 runs of other physics ({ids['other']} (1))" in drawn.output
    csv = runner.invoke(app, ["report", "--table", "3.5", "--format", "csv", "--physics", ids["other"], "--db", url])
    assert csv.exit_code == 0, csv.output
    back = pd.read_csv(io.StringIO(csv.output))
    assert list(back.columns) == list(NUMBER_COLUMNS)
    base = back[(back["method"] == "Baseline") & (back["source"] == "ours")].iloc[0]
    assert (base["falls"], base["seeds"], base["physics"]) == (FALLS, 1, ids["other"])
    assert base["red_mean_max_fz"] == pytest.approx(90.0)
