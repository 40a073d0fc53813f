"""Tables 3.5-3.12 and Figures A.1-A.8 from synthetic results: reductions, row order, missing rows,
the thesis' rows with --paper, every output format, figure panels and files."""

from __future__ import annotations

import io

import matplotlib
import numpy as np
import pandas as pd
import pytest
from matplotlib.figure import Figure

from ballbot_lab.errors import UserError
from ballbot_lab.report import thesis
from ballbot_lab.report.ch3 import EXTRA_METHODS, METHODS, TABLE_IDS, ch3_table, table_train_test
from ballbot_lab.report.figures import FIGURE_IDS, appendix_a_figure, figure_train_test, save_figure
from ballbot_lab.report.format import FORMATS, render
from ballbot_lab.report.metrics import HEADERS, METRICS

HINT = "sweeps/ch3-quick.toml"
FREE = (8000.0, 8000.0, 6000.0, 7000.0, 7500.0)


def _row(method: str, values, *, train="along", test="along", free=FREE, episodes=10, free_episodes=10) -> dict:
    row = {"method": method, "train": train, "test": test, "episodes": episodes, "free_episodes": free_episodes}
    row.update(zip(METRICS, values))
    row.update({f"free_{m}": v for m, v in zip(METRICS, free)})
    return row


def _results(*rows: dict) -> pd.DataFrame:
    return pd.DataFrame.from_records(list(rows))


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
    title, frame, notes = ch3_table("3.5", results, paper=False, sweep_hint=HINT)
    assert title.startswith("Table 3.5: ") and "both arms along the body" in title
    rows = _by_label(frame)
    assert rows["Free Fall"][HEADERS["max_force_norm"]] == "8.00e3 N"
    assert rows["Free Fall"]["Episodes"] == "10"
    base = rows["Baseline"]
    assert [base[HEADERS[m]] for m in METRICS] == [
        "2.00e3 N (75.00%)", "2.00e3 N (75.00%)", "3.00e3 N (50.00%)", "7.00e3 N (0.00%)", "9.00e3 N (-20.00%)"]
    assert base["Episodes"] == "10"


def test_row_order_missing_rows_and_extras():
    results = _results(
        _row("Scripted reflex", (1.0e3,) * 5),
        _row("Policy 12.5 Hz", (2.0e3,) * 5),
        _row("Baseline", (3.0e3,) * 5),
        _row("Baseline", (9.9e3,) * 5, test="left_bent"),  # another table's row: ignored
    )
    _, frame, notes = ch3_table("3.5", results, paper=False, sweep_hint=HINT)
    assert list(frame["Method"]) == ["Free Fall", *METHODS, "Scripted reflex (extra)"]
    rows = _by_label(frame)
    assert rows["Baseline"][HEADERS["max_force_norm"]] == "3.00e3 N (62.50%)"
    for missing in ("Momentum-Based", "Mean-Based", "Dense", "Policy 25 Hz"):
        assert set(rows[missing].values()) - {missing} == {"-"}
    note = next(n for n in notes if n.startswith("Missing rows"))
    assert HINT in note and "Momentum-Based" in note and "Baseline" not in note
    assert any(n.startswith("Scripted reflex (extra)") for n in notes)


def test_no_results_at_all():
    title, frame, notes = ch3_table("3.12", pd.DataFrame(), paper=False, sweep_hint=HINT)
    assert "mixed scenario tested with both arms bent" in title
    assert list(frame["Method"]) == ["Free Fall", *METHODS]
    assert set(frame.drop(columns="Method").to_numpy().ravel()) == {"-"}
    assert any(HINT in n for n in notes)
    assert "Scripted reflex (extra)" not in set(frame["Method"])


def test_paper_rows_carry_the_thesis_numbers():
    results = _results(_row("Dense", (4.0e3,) * 5, train="mixed", test="right_bent"))
    _, frame, notes = ch3_table("3.11", results, paper=True, sweep_hint=HINT)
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
    assert rows["Dense"][HEADERS["max_force_norm"]] == "4.00e3 N (50.00%)"
    assert any("(thesis)" in n for n in notes)


def test_free_fall_from_rows_that_differ():
    results = _results(
        _row("Baseline", (2.0e3,) * 5, free=(8000.0,) * 5),
        _row("Dense", (2.0e3,) * 5, free=(4000.0,) * 5, free_episodes=20),
    )
    _, frame, notes = ch3_table("3.5", results, paper=False, sweep_hint=HINT)
    rows = _by_label(frame)
    assert rows["Free Fall"][HEADERS["mean_max_fz"]] == "6.00e3 N"
    assert rows["Free Fall"]["Episodes"] == "10-20"
    # each reduction against the free fall measured with its own seeds
    assert rows["Baseline"][HEADERS["mean_max_fz"]] == "2.00e3 N (75.00%)"
    assert rows["Dense"][HEADERS["mean_max_fz"]] == "2.00e3 N (50.00%)"
    assert any("differ" in n and "mean" in n for n in notes)


def test_free_fall_from_identical_rows_takes_the_first_method():
    results = _results(_row("Dense", (2.0e3,) * 5), _row("Baseline", (3.0e3,) * 5))
    _, frame, notes = ch3_table("3.5", results, paper=False, sweep_hint=HINT)
    assert _by_label(frame)["Free Fall"][HEADERS["max_force_norm"]] == "8.00e3 N"
    assert any("Baseline row" in n for n in notes)


def test_missing_columns_and_duplicate_rows_are_errors():
    with pytest.raises(ValueError, match="free_episodes"):
        ch3_table("3.5", _results(_row("Baseline", (1.0,) * 5)).drop(columns="free_episodes"),
                  paper=False, sweep_hint=HINT)
    with pytest.raises(ValueError, match="Baseline"):
        ch3_table("3.5", _results(_row("Baseline", (1.0,) * 5), _row("Baseline", (2.0,) * 5)),
                  paper=False, sweep_hint=HINT)


@pytest.mark.parametrize("fmt", FORMATS)
def test_every_format_renders(fmt):
    results = _results(_row("Baseline", (5620.0, 5620.0, 1840.0, 3400.0, 3130.0)),
                       _row("Scripted reflex", (1.0e3,) * 5))
    title, frame, notes = ch3_table("3.5", results, paper=True, sweep_hint=HINT)
    out = render(frame, fmt, title, notes)
    assert "5.62e3 N" in out and "Baseline (thesis)" in out and "Scripted reflex (extra)" in out
    reduction = {"latex": r"(29.75\%)"}.get(fmt, "(29.75%)")
    assert reduction in out
    if fmt != "csv":
        assert "Table 3.5" in out and HINT in out
    if fmt == "csv":
        back = pd.read_csv(io.StringIO(out))
        assert list(back.columns) == list(frame.columns) and len(back) == len(frame)


# Figures

def _trace(peaks: dict[str, float], steps: int = 50, dt: float = 0.02):
    t = np.linspace(0.0, 1.0, steps)
    fz = np.stack([p * np.exp(-((t - 0.5) / 0.1) ** 2) for p in peaks.values()], axis=1)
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
