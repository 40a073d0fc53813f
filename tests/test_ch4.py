"""Chapter 4 methods: the spec, training-pose sampling per method, the curriculum, the cluster-id
observation, the job end to end through the dispatcher on a tiny clustering (real MuJoCo, rsl-rl,
SQLite), and Tables 4.3 / 4.4 in every format."""

from __future__ import annotations

import dataclasses
import datetime
import hashlib
import json
import re
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from ballbot_lab.core import thesis
from ballbot_lab.core.env import DB_ENV
from ballbot_lab.core.errors import UserError
from ballbot_lab.core.seeding import episode_seed
from ballbot_lab.core.spec import canonical_json, run_id, spec_to_dict
from ballbot_lab.dispatch.core import Task
from ballbot_lab.dispatch.local import run_tasks
from ballbot_lab.experiments import EXPERIMENTS, spec_from_dict, spec_from_json
from ballbot_lab.falls.task import OBS_DIM
from ballbot_lab.poses import kmeans
from ballbot_lab.poses.curve import PoseCurve
from ballbot_lab.poses.dataset import build_dataset, dataset_id
from ballbot_lab.poses.grid import interval_bounds, joint_ranges, pose_of
from ballbot_lab.poses.job import check_inputs, chosen_clusters, load_clustering, run_ch4, summary_rows
from ballbot_lab.poses.spec import Ch4PolicySpec, PoseDatasetSpec
from ballbot_lab.poses.task import (
    Ch4FallTask,
    Curriculum,
    curriculum_arms,
    curriculum_of,
    uniform_arms,
)
from ballbot_lab.report.appendix_b import appendix_b_figure
from ballbot_lab.report.ch4 import RESULT_COLUMNS, TABLE_IDS, ch4_results, ch4_table, row_of
from ballbot_lab.report.ch4_learning import ch4_learning_curves, ch4_learning_figure
from ballbot_lab.report.figures import save_figure
from ballbot_lab.report.format import FORMATS, render
from ballbot_lab.rl.train import load_policy
from ballbot_lab.store import open_store
from ballbot_lab.store import results as store_results
from ballbot_lab.store import runs as store_runs
from ballbot_lab.store.poses import ClusteringRecord
from ballbot_lab.sweep import SWEEP_KINDS, load_sweep

SPREAD = (0, 131, 262, 393, 524, 624)
TINY_PPO = {"num_envs": 16, "horizon": 8, "minibatch_size": 64, "hidden": [32, 32], "total_steps": 128}
SWEEPS = Path(__file__).resolve().parents[1] / "sweeps"


def record(labels: dict[int, int], k: int, force: list[float] | None = None) -> ClusteringRecord:
    force = force or [0.0] * k
    return ClusteringRecord(
        id=1,
        name="test",
        dataset_id="d",
        k=k,
        seed=0,
        silhouette=0.3,
        created_at=datetime.datetime.now(datetime.UTC),
        features=kmeans.FEATURES,
        scaler_mean=(0, 0, 0),
        scaler_std=(1, 1, 1),
        centroids=tuple((0.0, 0.0, f) for f in force),
        labels=labels,
    )


ALL = {p: p % 3 for p in range(625)}


# --------------------------------------------------------------------------- spec


def test_spec_defaults_are_table_4_1_and_partial_overrides_keep_them():
    spec = spec_from_dict("ch4_policy", {"method": "single", "ppo": {"total_steps": 29491200}, "sim": {"episode_s": 4}})
    p = spec.ppo
    assert (p.num_envs, p.horizon, p.minibatch_size, p.kl_target, p.hidden, p.activation) == (
        4096,
        24,
        16384,
        8e-3,
        (512, 256, 128),
        "elu",
    )
    assert p.iterations == 300
    assert (spec.sim.sim_hz, spec.sim.control_hz, spec.sim.episode_s) == (200.0, 12.5, 4.0)
    assert spec_from_dict("ch4_policy", {}).ppo.iterations == 5200
    assert (spec.eval_episodes, spec.curriculum_max_episodes, spec.clustering) == (20, 1200, "k12")
    assert (spec.grid, spec.curriculum_cap_unit, spec.curriculum_threshold_unit) == ("centres", "iterations", "N2")
    assert spec_from_json(canonical_json(spec)) == spec
    assert run_id(spec_from_dict("ch4_policy", {"clusters": [3, 1]})) == run_id(
        spec_from_dict("ch4_policy", {"clusters": [1, 3]})
    )
    assert "ch4_policy" in SWEEP_KINDS and EXPERIMENTS["ch4_policy"].run is run_ch4


@pytest.mark.parametrize(
    "data, needle",
    [
        ({"method": "mult"}, "did you mean 'multi'"),
        ({"clusters": [1, 1]}, "twice"),
        ({"clusters": [1], "top_clusters": 1}, "not both"),
        ({"eval_episodes": 0}, "eval_episodes"),
        ({"curriculum_max_episodes": 0}, "curriculum_max_episodes"),
        ({"grid": "centre"}, "did you mean 'centres'"),
        ({"curriculum_cap_unit": "episodes"}, "curriculum_cap_unit"),
        ({"curriculum_threshold_unit": "N"}, "curriculum_threshold_unit"),
        ({"curriculum_threshold": -0.022}, "N\\^2"),
        ({"method": "curriculum", "reward": {"variant": "mean"}}, "baseline and momentum"),
        ({"ppo": {"minibatch_size": 1000}}, "multiple"),
        ({"curve_every": -1}, "curve_every must be >= 0"),
        ({"curve_every": 5, "curve_seed": 1_000_000}, "measured on the test falls"),
    ],
)
def test_spec_rejects_bad_values_naming_the_key(data, needle):
    with pytest.raises(UserError, match=needle):
        spec_from_dict("ch4_policy", data)


def test_the_curriculum_threshold_is_physical_and_follows_the_reward_scale():
    spec = spec_from_dict("ch4_policy", {"method": "curriculum"})
    assert spec.threshold_sc == 4.4e5  # "r_eb <= 2200" read as |w_eb| max S_c = 2200, w_eb = -0.005
    assert spec.threshold_reward == pytest.approx(1e-5 * -0.005 * 4.4e5) == pytest.approx(-0.022)
    rescaled = spec_from_dict("ch4_policy", {"method": "curriculum", "reward": {"scale": 1e-6}})
    assert rescaled.threshold_sc == 4.4e5 and rescaled.threshold_reward == pytest.approx(-0.0022)
    assert curriculum_of(rescaled, 8).threshold == rescaled.threshold_reward


def test_a_spec_stored_before_the_grid_and_units_existed_keeps_its_id_and_what_it_ran():
    old = spec_to_dict(Ch4PolicySpec(method="curriculum", clusters=(2,)))
    for name in (
        "grid",
        "curriculum_cap_unit",
        "curriculum_threshold_unit",
        "observation",
        "curve_every",
        "curve_seed",
    ):
        del old[name]
    del old["ppo"]["bf16"], old["ppo"]["schedule"], old["sim"]["engine"]  # added later too (the LEGACY values)
    old["curriculum_threshold"] = -0.022  # the scaled r_eb it was given in
    text = json.dumps({"kind": "ch4_policy", "spec": old}, sort_keys=True, separators=(",", ":"))
    spec = spec_from_json(text)
    assert run_id(spec) == hashlib.sha256(text.encode()).hexdigest()[:16]
    assert canonical_json(spec) == text
    assert (spec.grid, spec.curriculum_cap_unit, spec.curriculum_threshold_unit) == ("ends", "robot_episodes", "reward")
    assert spec.threshold_reward == -0.022 and spec.threshold_sc == pytest.approx(4.4e5)
    legacy = curriculum_of(spec, 16)
    assert (legacy.max_episodes, legacy.max_steps) == (1200 * 16, 0)  # finished episodes, as it ran
    now = curriculum_of(spec_from_dict("ch4_policy", {"method": "curriculum"}), 16)
    assert (now.max_episodes, now.max_steps) == (0, 1200 * 24)  # 1200 iterations of 24 steps
    assert run_id(Ch4PolicySpec(method="curriculum", clusters=(2,))) != run_id(spec)


def test_sweeps_expand():
    quick = load_sweep(SWEEPS / "ch4-quick.toml").runs
    assert [(s.spec.method, s.spec.clustering, s.spec.top_clusters) for s in quick] == [
        ("multi", "k4", 1),
        ("multi", "k12", 1),
        ("multi", "k52", 1),
        ("multi", "k12", 0),
        ("single", "k12", 0),
        ("cluster_obs", "k12", 0),
        ("curriculum", "k12", 0),
    ]
    assert [row_of("4.3", s.spec) for s in quick[:3]] == ["Large", "Medium", "Small"]
    assert [s.spec.curve_every for s in quick] == [0, 0, 0, 5, 5, 5, 5]  # Table 4.4's runs draw their curves
    assert [s.spec.ppo.total_steps for s in quick[:3]] == [368640] * 3
    full = load_sweep(SWEEPS / "ch4.toml").runs
    assert [r.spec.clustering for r in full[:3]] == ["k4", "k12", "k52"]
    assert all(r.spec.ppo.num_envs == 4096 for r in full)


# --------------------------------------------------------------------------- poses per method


def test_multi_samples_stay_in_their_clusters_intervals_and_map_back():
    spec = spec_from_dict("ch4_policy", {"method": "multi", "clusters": [1]})
    task = Ch4FallTask(spec, 2, labels=ALL, k=3, nthread=1, seed=0)
    rng = np.random.default_rng(0)
    arms = np.array([task.draw_arms(rng) for _ in range(300)])
    ids = pose_of(arms, spec.grid)
    assert {ALL[int(p)] for p in ids} == {1}
    assert len(set(ids.tolist())) > 50  # many poses of the cluster, not one
    np.testing.assert_array_equal(arms[:, :7], arms[:, 7:])  # symmetric
    assert np.all(arms[:, [4, 5, 6]] == 0)  # wrists
    low, high = interval_bounds(spec.grid)
    idx = np.stack(np.unravel_index(ids, (5, 5, 5, 5)), axis=1)
    values = arms[:, :4]
    assert np.all((values >= low[np.arange(4), idx]) & (values <= high[np.arange(4), idx]))


def test_uniform_draws_cover_the_ranges_or_the_poses_in_scope():
    r = joint_ranges()
    arms = uniform_arms(np.random.default_rng(1), list(range(625)), "centres", 2000)
    assert np.all((arms[:, :4] >= r[:, 0]) & (arms[:, :4] <= r[:, 1]))
    assert np.allclose(arms[:, :4].mean(axis=0), r.mean(axis=1), atol=0.1 * (r[:, 1] - r[:, 0]).max())
    some = [0, 312, 624]
    for grid in ("centres", "ends"):
        drawn = uniform_arms(np.random.default_rng(2), some, grid, 300)
        assert set(pose_of(drawn, grid).tolist()) == set(some)


def test_curriculum_stages_randomise_the_first_joints_only():
    rng = np.random.default_rng(3)
    for stage in range(1, 5):
        arms = np.array([curriculum_arms(rng, stage) for _ in range(50)])
        assert np.all(arms[:, stage:7] == 0) and np.all(arms[:, :stage].std(axis=0) > 0)
        np.testing.assert_array_equal(arms[:, :7], arms[:, 7:])


def test_curriculum_advances_on_the_threshold_and_on_the_cap():
    c = Curriculum(threshold=-0.022, window=10, max_steps=5)
    assert not c.update(np.full(9, -0.01))  # window not full yet
    assert c.update(np.full(1, -0.01)) and c.stage == 2 and c.advances[-1] == (1, 10, "threshold")
    assert (c.stages[0].windows, c.stages[0].met, c.stages[0].steps) == (1, 1, 2)
    for _ in range(4):
        assert not c.update(np.full(10, -0.5))  # above the damage threshold: stays
    assert c.update(np.full(10, -0.5)) and c.stage == 3 and c.advances[-1] == (2, 50, "cap")
    assert (c.stages[1].windows, c.stages[1].met, c.stages[1].best) == (5, 0, -0.5)
    assert not c.update(np.zeros(0), steps=4) and c.update(np.zeros(0))  # steps alone reach the cap
    assert c.stage == 4 and c.stages[2].ended_by == "cap" and c.stages[2].windows == 0
    for _ in range(3):
        assert not c.update(np.full(10, 0.0))  # the last stage stays, its met windows still counted
    assert c.stage == 4 and c.stages[3].met == 3 and c.stages[3].ended_by == ""
    legacy = Curriculum(threshold=-0.022, window=10, max_episodes=20)  # finished episodes (legacy)
    assert not legacy.update(np.full(10, -0.5), steps=100) and legacy.update(np.full(10, -0.5))


def test_curriculum_task_feeds_finished_episodes_and_draws_from_the_current_stage():
    spec = spec_from_dict(
        "ch4_policy", {"method": "curriculum", "curriculum_max_episodes": 1000, "curriculum_threshold": 1e30}
    )
    task = Ch4FallTask(spec, 4, labels=ALL, k=3, nthread=1, seed=0)
    task.reset()
    assert np.all(task.observe()[:, 1:7] == 0)  # stage 1: only shoulder sagittal of the left arm set
    while task.curriculum.stage == 1:
        done = task.step(np.zeros((4, 14))).done
        task.reset(np.flatnonzero(done))
    assert task.curriculum.advances[0][2] == "threshold"
    first = task.curriculum.stages[0]
    assert first.windows == first.met == 1 and first.episodes >= 4 and first.steps >= 1
    task.step(np.zeros((2, 14)), np.array([0, 1]))  # a subset (test falls) is no control step of the batch
    assert task.curriculum.stages[1].steps == 0


def test_cluster_obs_appends_the_one_hot_cluster():
    spec = spec_from_dict("ch4_policy", {"method": "cluster_obs"})
    task = Ch4FallTask(spec, 8, labels=ALL, k=3, nthread=1, seed=0)
    task.reset()
    obs = task.observe()
    assert obs.shape == (8, OBS_DIM + 3) == (8, task.obs_dim)
    clusters = [ALL[int(p)] for p in pose_of(obs[:, :14], spec.grid)]
    np.testing.assert_array_equal(obs[:, OBS_DIM:].argmax(axis=1), clusters)
    assert np.all(obs[:, OBS_DIM:].sum(axis=1) == 1)
    assert task.step(np.zeros((8, 14))).obs.shape == (8, OBS_DIM + 3)
    single = Ch4FallTask(spec_from_dict("ch4_policy", {"method": "single"}), 2, labels=ALL, k=3, nthread=1)
    single.reset()
    assert single.observe().shape == (2, OBS_DIM)


def test_top_clusters_are_the_highest_force_centroids():
    rec = record(ALL, 3, force=[0.5, 2.0, -1.0])
    assert chosen_clusters(spec_from_dict("ch4_policy", {"top_clusters": 2}), rec) == (0, 1)
    with pytest.raises(UserError, match="exceeds"):
        chosen_clusters(spec_from_dict("ch4_policy", {"top_clusters": 4}), rec)


def test_summary_metrics():
    rows = {k: v for k, _, v in summary_rows(np.array([0.5, 0.1, -0.2, -0.4]), np.array([1, 1, 0, 0], bool))}
    assert rows["summary/t_delta_m"] == pytest.approx(0.0)
    assert rows["summary/ts"] == 0.5
    assert rows["summary/s_delta_m"] == pytest.approx(0.3) and rows["summary/s_delta_std"] == pytest.approx(0.2)
    assert rows["summary/f_delta_m"] == pytest.approx(-0.3) and rows["summary/f_delta_std"] == pytest.approx(0.1)


# --------------------------------------------------------------------------- the job, end to end


def test_missing_clustering_names_the_command(tmp_path: Path):
    url = str(tmp_path / "results.sqlite")
    open_store(url).close()
    with pytest.raises(UserError, match=r"ballbot-lab cluster --k 12`"):
        load_clustering(Ch4PolicySpec(), url)
    with pytest.raises(UserError, match=r"ballbot-lab cluster --k 12 --grid ends"):
        load_clustering(Ch4PolicySpec(grid="ends"), url)


def test_job_end_to_end_stores_per_pose_rows_and_the_summary(tmp_path: Path, monkeypatch):
    url = str(tmp_path / "results.sqlite")
    store = open_store(url)
    dataset = PoseDatasetSpec(episodes_per_pose=1, poses=SPREAD)
    build_dataset(store, dataset, nthread=1)
    with store.session() as s:
        kmeans.cluster(s, dataset_id(dataset), k=2, name="k12")  # a tiny stand-in for k12
    monkeypatch.setenv(DB_ENV, url)  # the worker reads the clustering from here
    specs = [
        spec_from_dict("ch4_policy", {"method": m, "eval_episodes": 1, "ppo": TINY_PPO})
        for m in ("multi", "cluster_obs")
    ]
    with store.session() as s:
        for spec in specs:
            store_runs.register_run(s, run_id(spec), spec.kind, canonical_json(spec))
    outcome = run_tasks(
        store, [Task(run_id(sp), sp) for sp in specs], tmp_path / "runs", jobs=1, nthread=1, progress=False
    )
    with store.session() as s:
        for spec in specs:
            assert store_runs.get_run(s, run_id(spec)).status == "done", outcome
        multi = {k: v for k, _, v in store_results.get_metrics(s, run_id(specs[0]))}
        results = ch4_results(s, "4.4")
        names = {a.name for a in store_results.list_artifacts(s, run_id(specs[0]))}
    store.close()
    for p in SPREAD:
        free, ours = multi[f"pose/{p}/free_mcf"], multi[f"pose/{p}/mcf"]
        assert free > 0 and ours > 0
        assert multi[f"pose/{p}/delta"] == pytest.approx((free - ours) / free)
        assert multi[f"pose/{p}/success"] == float(ours < free)
    deltas = [multi[f"pose/{p}/delta"] for p in SPREAD]
    assert multi["summary/t_delta_m"] == pytest.approx(np.mean(deltas))
    assert multi["summary/ts"] == pytest.approx(np.mean([d > 0 for d in deltas]))
    assert multi["summary/poses"] == len(SPREAD)
    assert {multi["policy/cluster_0"], multi["policy/cluster_1"]} == {0.0, 1.0}
    assert {"cluster_0/policy_torchscript", "cluster_1/policy_torchscript"} <= names
    assert sorted(results["method"]) == ["cluster_obs", "multi"] and results.attrs["other_grid"] == 0
    _, frame, notes = ch4_table("4.4", results, paper=False, sweep_hint="sweeps/ch4-quick.toml")
    assert frame.iloc[0, 1] != "-" and frame.iloc[3, 1] == "-"
    assert any("sweeps/ch4-quick.toml" in n for n in notes)

    # a run on the other grid is refused before it trains (its clustering's labels are other poses),
    # and a sweep of such runs before any starts
    ends = spec_from_dict("ch4_policy", {"method": "single", "grid": "ends", "eval_episodes": 1, "ppo": TINY_PPO})
    with pytest.raises(UserError, match=r"'centres' grid, but the run's grid is 'ends'.*--grid ends"):
        run_ch4(ends, tmp_path / "ends_run", nthread=1)
    assert not (tmp_path / "ends_run").exists()
    with open_store(url) as again, again.session() as s:
        problems = check_inputs(s, [ends, specs[0], spec_from_dict("ch4_policy", {"clustering": "k4"})])
    assert len(problems) == 2
    assert "k4 are not stored: run `ballbot-lab cluster --k 4`" in problems[0] and "'ends'" in problems[1]

    # a finished run of the other grid fills no row: left out and counted
    with open_store(url) as again:
        with again.session() as s:
            store_runs.register_run(s, run_id(ends), ends.kind, canonical_json(ends))
            attempt = store_runs.claim_run(s, run_id(ends), host="test", pid=1)
            store_runs.finish_run(s, run_id(ends), versions={}, run_dir=None, attempt=attempt)
            store_results.add_metrics(s, run_id(ends), [("summary/t_delta_m", 0, 0.5), ("summary/ts", 0, 1.0)])
        with again.session() as s:
            mixed = ch4_results(s, "4.4")
    assert mixed.attrs["other_grid"] == 1 and run_id(ends) not in set(mixed["run_id"])
    assert mixed.loc[mixed["method"] == "single"].empty
    notes = ch4_table("4.4", mixed, paper=False, sweep_hint="sweeps/ch4-quick.toml")[2]
    assert any("Left out: 1 finished run(s) on another pose grid" in n for n in notes)

    # Appendix B film strips from the stored policies (and the free fall); a method not run is named
    with open_store(url) as again, again.session() as s:
        for figure_id in ("B.1", "B.2", "B.3"):
            fig = appendix_b_figure(s, figure_id)
            paths = save_figure(fig, tmp_path / "fig" / figure_id)
            assert all(p.stat().st_size > 5_000 for p in paths)
            assert fig.axes[0].images and fig.axes[0].images[0].get_array().std() > 0
        with pytest.raises(UserError, match="no finished curriculum run"):
            appendix_b_figure(s, "B.5")


# --------------------------------------------------------------------------- tables


def _store_summary_run(store, spec: Ch4PolicySpec, deltas: dict[int, float]) -> str:
    """A finished run with the per-pose rows and the summary `poses/job.py` stores, for `deltas`."""
    rid = run_id(spec)
    values = np.array(list(deltas.values()))
    rows = [(f"pose/{p}/delta", 0, d) for p, d in deltas.items()]
    rows += [(f"pose/{p}/success", 0, float(d > 0)) for p, d in deltas.items()]
    rows += summary_rows(values, values > 0)
    with store.session() as s:
        store_runs.register_run(s, rid, spec.kind, canonical_json(spec))
        attempt = store_runs.claim_run(s, rid, host="test", pid=1)
        store_runs.finish_run(s, rid, versions={}, run_dir=None, attempt=attempt)
        store_results.add_metrics(s, rid, rows)
    return rid


def test_a_row_is_the_mean_over_seeds_with_intervals_over_seeds_and_poses(tmp_path: Path):
    rng = np.random.default_rng(0)
    poses = range(40)
    seed0 = {p: 0.1 + 0.2 * rng.standard_normal() for p in poses}
    seed1 = {p: d + 0.1 for p, d in seed0.items() if p != 7}  # pose 7 not measured in seed 1
    with open_store(str(tmp_path / "results.sqlite")) as store:
        for seed, deltas in ((0, seed0), (1, seed1)):
            _store_summary_run(store, Ch4PolicySpec(method="single", seed=seed), deltas)
        other = Ch4PolicySpec(method="single", seed=2, ppo=dataclasses.replace(Ch4PolicySpec().ppo, learning_rate=1e-4))
        _store_summary_run(store, other, {p: 0.9 for p in poses})  # another training, one seed: left out
        with store.session() as s:
            results = ch4_results(s, "4.4")
    row = results.to_dict("records")[0]
    common = [p for p in poses if p != 7]
    per_seed = [np.mean([seed0[p] for p in common]), np.mean([seed1[p] for p in common])]
    assert (row["seeds"], row["poses"]) == (2, 39)
    assert row["t_delta_m"] == pytest.approx(np.mean(per_seed))
    assert row["t_delta_m_lo"] < row["t_delta_m"] < row["t_delta_m_hi"]
    half = np.std([seed0[p] for p in common]) / np.sqrt(39) * 1.96  # about the poses' standard error
    assert 0.5 * half < (row["t_delta_m_hi"] - row["t_delta_m_lo"]) / 2 < 3 * half
    success = np.mean([np.mean([seed0[p] > 0 for p in common]), np.mean([seed1[p] > 0 for p in common])])
    assert row["ts"] == pytest.approx(success) and row["ts_lo"] <= row["ts"] <= row["ts_hi"]
    _, frame, notes = ch4_table("4.4", results, paper=False, sweep_hint="sweeps/ch4-quick.toml")
    cells = frame.set_index("Method").loc["Single-policy w/o clustering information"]
    assert cells["T-Delta-M (%)"] == (
        f"{row['t_delta_m'] * 100:+.2f} [{row['t_delta_m_lo'] * 100:+.2f}, {row['t_delta_m_hi'] * 100:+.2f}]"
    )
    assert cells["Poses"] == "39 x 2"
    assert "Single-policy w/o clustering information: runs of 2 different trainings; counted those with " in notes[1]
    assert notes[1].endswith("(2 seeds), left out 1 trained with ppo.learning_rate=0.0001; pick one with --sweep.")


@pytest.mark.parametrize("table_id", TABLE_IDS)
@pytest.mark.parametrize("fmt", FORMATS)
def test_tables_render_in_every_format(table_id, fmt):
    row = "Medium" if table_id == "4.3" else "Curriculum learning"
    results = pd.DataFrame(
        [
            {
                "row": row,
                "run_id": "r",
                "method": "multi",
                "clustering": "k12",
                "eval_episodes": 20,
                "t_delta_m": 0.1379,
                "ts": 0.72,
                "s_delta_m": 0.34,
                "s_delta_std": 0.18,
                "f_delta_m": -0.37,
                "f_delta_std": None,
                "poses": 625,
            }
        ],
        columns=list(RESULT_COLUMNS),
    )
    for paper in (False, True):
        title, frame, notes = ch4_table(table_id, results, paper=paper, sweep_hint="sweeps/ch4.toml")
        text = render(frame, fmt, title, notes)
        assert "+13.79" in text and "72.00" in text
        assert ("(thesis)" in text) == paper
        assert len(frame) == (3 if table_id == "4.3" else 4) * (2 if paper else 1)
    empty = ch4_table(table_id, pd.DataFrame(columns=list(RESULT_COLUMNS)), paper=False, sweep_hint="sweeps/ch4.toml")
    assert set(empty[1].iloc[:, 1]) == {"-"} and any("sweeps/ch4.toml" in n for n in empty[2])


# --------------------------------------------------------------------------- transcribed thesis values

THESIS = Path(__file__).resolve().parents[2] / "shared" / "seeds" / "000_db02c05c04cbd4fd.txt"
NUMBER = re.compile(r"[-+]?\d+(?:\.\d+)?")


def _printed_rows(table_id: str) -> dict[str, tuple[float | None, ...]]:
    """{row label: six numbers} of the thesis' Table 4.3 / 4.4 (tab-separated lines after the caption)."""
    if not THESIS.is_file():
        pytest.skip(f"thesis text not found at {THESIS} (expected a copy of shared/ beside the repository)")
    lines = THESIS.read_text(encoding="utf-8").splitlines()
    start = next(i for i, line in enumerate(lines) if line.startswith(f"Table {table_id}:"))
    rows: dict[str, tuple[float | None, ...]] = {}
    for line in lines[start + 3 :]:
        if "\t" not in line:
            if rows:
                break
            continue
        label, *cells = line.split("\t")
        values: list[float | None] = []
        for column, cell in enumerate(cells):
            found: list[float | None] = [float(n) for n in NUMBER.findall(cell)]
            if column >= 2:  # "mean +- std"; a lone "-" where no std is printed
                found += [None] * (2 - len(found))
            values += found
        rows[label.strip()] = tuple(values)
    return rows


@pytest.mark.parametrize("table_id", ["4.3", "4.4"])
def test_transcribed_ch4_tables_match_the_thesis_text(table_id):
    printed = _printed_rows(table_id)
    ours = thesis.CH4_TABLES[table_id]["rows"]
    assert list(printed) == list(ours)
    for label, values in ours.items():
        assert len(values) == len(thesis.CH4_COLUMNS)
        assert printed[label] == values, label
    text = THESIS.read_text(encoding="utf-8")
    assert f"Table {table_id}: {thesis.CH4_CAPTIONS[table_id]}" in text


def test_curriculum_job_records_its_stages(tmp_path: Path):
    spec = spec_from_dict(
        "ch4_policy",
        {
            "method": "curriculum",
            "eval_episodes": 1,
            "curriculum_max_episodes": 1,  # one PPO iteration per stage
            "curriculum_threshold": 1.0,  # 1 N^2: never met, the cap ends every stage
            "ppo": {**TINY_PPO, "total_steps": 16 * 8 * 7},
        },
    )
    rows = run_ch4(spec, tmp_path / "run", nthread=1, clustering=record({p: 0 for p in SPREAD[:2]}, 1)).metrics
    values = {(k, step): v for k, step, v in rows}
    assert values[("curriculum/final_stage", 0)] == 4
    assert [values[("curriculum/iterations", s)] for s in (1, 2, 3, 4)] == [1, 1, 1, 4]  # the last: the rest
    assert [values[("curriculum/by_threshold", s)] for s in (1, 2, 3)] == [0, 0, 0]
    assert all(values[("curriculum/threshold_met", s)] == 0 for s in (1, 2, 3, 4))
    assert values[("curriculum/threshold_sc", 0)] == 1.0
    assert values[("curriculum/threshold_reward", 0)] == pytest.approx(1e-5 * -0.005)
    assert ("curriculum/advance", 4) not in values and values[("curriculum/advance", 1)] >= 0
    windows = [s for s in (1, 2, 3, 4) if values[("curriculum/windows", s)]]
    assert all(values[("curriculum/best_sc", s)] > 1.0 for s in windows)  # a fall's max S_c, N^2
    assert values[("summary/poses", 0)] == 2


# --------------------------------------------------------------------------- learning curve


def test_the_learning_curve_is_the_members_pose_weighted_mean_on_their_own_starts(tmp_path: Path):
    labels = {0: 0, 131: 0, 262: 0, 393: 1}  # 3 poses in cluster 0, 1 in cluster 1
    spec = spec_from_dict(
        "ch4_policy",
        {"method": "multi", "eval_episodes": 1, "curve_every": 2, "ppo": {**TINY_PPO, "total_steps": 16 * 8 * 3}},
    )
    rows = run_ch4(spec, tmp_path / "run", nthread=1, clustering=record(labels, 2)).metrics
    values = {(k, step): v for k, step, v in rows}
    members = {c: {it: values[(f"train/cluster_{c}/validation/t_delta_m", it)] for it in (1, 2)} for c in (0, 1)}
    for it in (1, 2):  # after iteration 2 (every 2nd) and after the last (3rd)
        assert values[("curve/t_delta_m", it)] == pytest.approx((3 * members[0][it] + members[1][it]) / 4)
        assert values[("curve/env_steps", it)] == (it + 1) * 16 * 8 * 2  # both members' steps
    assert ("curve/t_delta_m", 0) not in values
    # the last point is the exported policies on the curve's own starts: pose p tilted from (curve_seed, p)
    for c, poses in ((0, [0, 131, 262]), (1, [393])):
        member = dataclasses.replace(spec, clusters=(c,))
        curve = PoseCurve(member, poses, labels, 2, nthread=1)
        assert curve(load_policy(tmp_path / "run" / f"cluster_{c}")) == pytest.approx(members[c][2], abs=1e-9)
        assert -100.0 < members[c][2] < 100.0
        for p, (qpos, _, _) in zip(poses, curve.states, strict=True):  # not a test fall's start
            test_qpos = curve.task.pose_state(p, np.random.default_rng(episode_seed(spec.eval_seed, 0)))[0]
            assert np.array_equal(qpos[curve.task.fm.arm_qpos_adr], test_qpos[curve.task.fm.arm_qpos_adr])
            assert not np.array_equal(qpos, test_qpos)


def test_the_ch4_learning_figure_draws_each_rows_stored_curve(tmp_path: Path):
    with open_store(str(tmp_path / "results.sqlite")) as store:
        for seed in (0, 1):
            spec = Ch4PolicySpec(method="single", seed=seed, curve_every=5)
            rid = _store_summary_run(store, spec, {p: 0.1 for p in range(4)})
            with store.session() as s:
                store_results.add_metrics(
                    s,
                    rid,
                    [("curve/t_delta_m", it, 2.0 * it + seed) for it in (4, 9)]
                    + [("curve/env_steps", it, 100.0 * (it + 1)) for it in (4, 9)],
                )
        _store_summary_run(store, Ch4PolicySpec(method="multi"), {p: 0.2 for p in range(4)})  # no curve: not drawn
        with store.session() as s:
            curves = ch4_learning_curves(s)
            fig = ch4_learning_figure(curves)
    with pytest.raises(UserError, match="no finished chapter 4 run in sweep ch4-quick has a learning curve"):
        ch4_learning_figure(curves.iloc[0:0], "ch4-quick")
    assert sorted(set(curves["row"])) == ["Single-policy w/o clustering information"]
    assert curves["t_delta_m"].tolist() == [8.0, 18.0, 9.0, 19.0]
    assert curves["env_steps"].tolist() == [500.0, 1000.0] * 2
    assert curves["test_t_delta_m"].tolist() == pytest.approx([10.0] * 4)
    assert fig.axes[0].lines[0].get_ydata().tolist() == [8.5, 18.5]  # the mean over the two seeds
    assert all(p.stat().st_size > 5_000 for p in save_figure(fig, tmp_path / "fig"))
