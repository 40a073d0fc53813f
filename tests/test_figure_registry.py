"""report/figure_registry: a figure name routes to its chapter, an unknown one is refused with the
choices; an Appendix A figure from a real SQLite file shares one F_z axis, says how many test falls each
panel is the worst of, and one with nothing to draw exits 2 naming the sweep that fills it."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from ballbot_lab.cli.main import app
from ballbot_lab.core.errors import UserError
from ballbot_lab.core.results import Artifact, JobResult
from ballbot_lab.core.spec import canonical_json, run_id
from ballbot_lab.dispatch.core import store_result
from ballbot_lab.experiments import spec_from_dict
from ballbot_lab.report.figure_registry import FIGURES, build_figure, check_figure
from ballbot_lab.store import open_store
from ballbot_lab.store import runs as store_runs


@pytest.mark.parametrize(
    "name", ["3.summary", "A.1", "silhouette", "clusters-k12", "B.3", "5.15", "balance-planar-tilt"]
)
def test_every_kind_of_figure_name_is_accepted(name):
    check_figure(name)


def test_an_unknown_figure_names_the_choices():
    with pytest.raises(UserError) as err:
        check_figure("A.9")
    assert "unknown figure 'A.9'" in str(err.value)
    assert ", ".join(FIGURES) in str(err.value)


def test_an_appendix_a_figure_of_an_empty_database_says_what_to_run(tmp_path):
    with open_store(str(tmp_path / "r.sqlite")) as store, store.session() as s, pytest.raises(UserError) as err:
        build_figure(s, "A.1")
    assert str(err.value) == (
        "figure A.1: no evaluation traces stored for train along, test along; "
        "run `ballbot-lab sweep sweeps/ch3-quick.toml`"
    )


FALLS = 5


def _store_policy_runs(url: str, root: Path, runs: tuple = ((0, 1.0, {}), (1, 3.0, {}))) -> None:
    """Two Baseline seeds trained and tested on `along`, FALLS test falls each (fall 4 of seed 1
    flagged), with their trace files: what a quickstart database holds for Figure A.1 and not A.2.
    `runs`: (seed, scale of the peak force, more spec fields) of each run."""
    bodies = np.array(["head", "trunk"])
    with open_store(url) as store:
        for seed, scale, fields in runs:
            spec = spec_from_dict("policy", {"arms": "along", "seed": seed, "eval": {"episodes": FALLS}, **fields})
            rid = run_id(spec)
            with store.session() as s:
                sweep = store_runs.upsert_sweep(s, "quickstart", "sweeps/quickstart.toml", "")
                store_runs.register_runs(s, sweep, [(rid, "policy", canonical_json(spec))])
            with store.session() as s:
                assert store_runs.claim_run(s, rid, host="test", pid=1)
            run_dir = root / rid
            run_dir.mkdir(parents=True)
            fz = np.zeros((40, 2))
            fz[20] = (500.0 * scale, 200.0)
            np.savez_compressed(run_dir / "eval_along.npz", policy_fz=fz, free_fz=4 * fz, bodies=bodies, dt=0.0025)
            measured = range(FALLS - 1) if seed == 1 else range(FALLS)
            metrics = [("eval/along/episode_max_fz", i, 100.0 * (i + 1)) for i in measured]
            metrics += [("free/along/episode_max_fz", i, 400.0 * (i + 1)) for i in range(FALLS)]
            artifacts = [Artifact.of("eval_traces/along", run_dir / "eval_along.npz")]
            assert store_result(store, rid, JobResult(metrics=metrics, artifacts=artifacts), root)


def test_appendix_a_panels_share_one_force_axis_and_say_how_many_falls_they_are_the_worst_of(tmp_path):
    url = str(tmp_path / "r.sqlite")
    _store_policy_runs(url, tmp_path / "runs")
    with open_store(url, create=False) as store, store.session() as s:
        fig, _ = build_figure(s, "A.1")
    titles = {ax.get_title().split("\n")[0].split(" (")[0].split(") ")[-1].split(":")[0]: ax for ax in fig.get_axes()}
    base, free, empty = titles["Baseline"], titles["Free Fall"], titles["Dense"]
    assert base.get_title().endswith("worst of 9 test falls")  # 5 + 4 unflagged, two seeds
    assert free.get_title().endswith("worst of 5 test falls")  # the same 5 starts in both runs
    assert "no run stored" in [t.get_text() for t in empty.texts]
    assert "each panel the worst of its test falls" in fig.get_suptitle()
    fig.canvas.draw()
    assert base.get_ylim() == free.get_ylim() == empty.get_ylim()
    for panel in (base, free):  # each drawn panel has its own scale, the right column's too
        assert [t.get_text() for t in panel.get_yticklabels() if t.get_visible() and t.get_text()]
    assert base.get_ylim()[1] >= 4 * 1500.0  # the free fall's peak shows on the Baseline's panel too
    assert base.get_ylim()[1] < 2 * 4 * 1500.0


def test_appendix_a_draws_the_worst_fall_of_one_training(tmp_path):
    url = str(tmp_path / "r.sqlite")
    other = (2, 9.0, {"ppo": {"learning_rate": 5e-4}})  # a third Baseline run, trained otherwise, worst of all
    _store_policy_runs(url, tmp_path / "runs", ((0, 1.0, {}), (1, 3.0, {}), other))
    with open_store(url, create=False) as store, store.session() as s:
        fig, notes = build_figure(s, "A.1")
    base = next(ax for ax in fig.get_axes() if "Baseline" in ax.get_title())
    assert base.get_title().endswith("worst of 9 test falls")  # the two seeds of one training only
    assert max(line.get_ydata().max() for line in base.get_lines()) == pytest.approx(3.0 * 500.0)
    assert any("Baseline (along -> along): runs of 2 different trainings" in n for n in notes)


def test_appendix_a_figure_with_every_panel_empty_exits_2_naming_the_sweep(tmp_path, monkeypatch):
    url = str(tmp_path / "r.sqlite")
    _store_policy_runs(url, tmp_path / "runs")
    monkeypatch.chdir(tmp_path)
    result = CliRunner().invoke(app, ["report", "--figure", "A.2", "--db", url])
    assert result.exit_code == 2
    assert result.output.strip() == (
        "error: figure A.2: no evaluation traces stored for train left_bent, test left_bent; "
        "run `ballbot-lab sweep sweeps/ch3-quick.toml`"
    )
    assert not (tmp_path / "figures").exists()
    drawn = CliRunner().invoke(app, ["report", "--figure", "A.1", "--db", url])
    assert drawn.exit_code == 0, drawn.output
    assert (tmp_path / "figures" / "figure_A.1.png").stat().st_size > 10_000
