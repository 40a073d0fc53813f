"""Chapter 4 clustering: pose grid and intervals, the resumable pose dataset, K-means, the CLI,
the figures, and the schema 1 -> 2 migration. Real MuJoCo, real SQLite files under tmp_path."""

from __future__ import annotations

import hashlib
import json
import sqlite3
from pathlib import Path

import mujoco
import numpy as np
import pytest
from matplotlib.figure import Figure
from typer.testing import CliRunner

from ballbot_lab.cli.main import app
from ballbot_lab.core.errors import UserError
from ballbot_lab.core.spec import canonical_json, run_id, spec_to_dict
from ballbot_lab.experiments import spec_from_dict, spec_from_json, stored_spec
from ballbot_lab.humanoid import constants as C
from ballbot_lab.humanoid.model import load_fall_model
from ballbot_lab.humanoid.spec import PhysicsSpec
from ballbot_lab.poses import kmeans
from ballbot_lab.poses.dataset import build_dataset, dataset_id, dataset_poses
from ballbot_lab.poses.grid import (
    GRIDS,
    N_POSES,
    get_pose,
    grid_values,
    interval_bounds,
    pose_grid,
    pose_id,
    pose_of,
    sample_pose,
    sample_poses,
)
from ballbot_lab.poses.spec import LEGACY_GRID, PoseDatasetSpec
from ballbot_lab.report.ch4_figures import ch4_figure, cluster_scatter_figure, silhouette_figure
from ballbot_lab.store import SCHEMA_VERSION, Store, info, normalize_url, open_store
from ballbot_lab.store import poses as store_poses
from ballbot_lab.store import runs as store_runs

SPREAD = (0, 131, 262, 393, 524, 624)
"""Six poses far apart in the grid: arms overhead, forward, out to the side, bent, behind."""


@pytest.fixture
def store(tmp_path: Path):
    st = open_store(str(tmp_path / "results.sqlite"))
    yield st
    st.close()


def tiny(**kw) -> PoseDatasetSpec:
    return PoseDatasetSpec(episodes_per_pose=2, poses=SPREAD, **kw)


# --------------------------------------------------------------------------- grid and intervals


@pytest.mark.parametrize("grid", GRIDS)
def test_pose_grid_has_625_symmetric_poses_inside_the_joint_ranges(grid):
    poses = pose_grid(grid)
    assert len(poses) == N_POSES == 625
    assert [p.id for p in poses] == list(range(625))
    assert len({p.indices for p in poses}) == 625
    assert [pose_id(p.indices) for p in poses] == list(range(625))
    assert poses[1].indices == (0, 0, 0, 1) and poses[5].indices == (0, 0, 1, 0)  # lexicographic
    assert get_pose(137, grid) == poses[137]

    m = load_fall_model(PhysicsSpec(hz=200.0)).model
    q = np.array([p.qpos14() for p in poses])
    assert np.array_equal(q[:, :7], q[:, 7:])  # same values on both arms
    assert np.all(q[:, 4:7] == 0) and np.all(q[:, 11:14] == 0)  # wrists at 0
    ranges = np.array([m.joint(j).range for j in C.ARM_JOINTS])
    assert np.all(q >= ranges[:, 0] - 1e-12) and np.all(q <= ranges[:, 1] + 1e-12)
    for j in range(4):  # 5 equally spaced values
        assert np.allclose(np.diff(grid_values(grid)[j]), np.diff(grid_values(grid)[j])[0])


def test_centres_grid_is_the_centres_of_5_equal_intervals_and_no_pose_sits_at_a_limit():
    m = load_fall_model(PhysicsSpec(hz=200.0)).model
    r = np.array([m.joint(C.ARM_JOINTS[j]).range for j in range(4)])
    width = (r[:, 1] - r[:, 0]) / 5
    centres = grid_values("centres")
    np.testing.assert_allclose(centres, r[:, :1] + width[:, None] * np.array([0.5, 1.5, 2.5, 3.5, 4.5]))
    low, high = interval_bounds("centres")
    np.testing.assert_allclose(high - low, np.repeat(width[:, None], 5, axis=1), atol=1e-12)  # all alike
    np.testing.assert_allclose((low + high) / 2, centres, atol=1e-12)  # each value is its interval's centre
    np.testing.assert_allclose(low[:, 0], r[:, 0]) and np.testing.assert_allclose(high[:, -1], r[:, 1])

    def at_a_limit(grid: str) -> float:
        q = np.array([p.values for p in pose_grid(grid)])
        return float((np.isclose(q, r[:, 0]) | np.isclose(q, r[:, 1])).any(axis=1).mean())

    assert at_a_limit("centres") == 0.0
    assert at_a_limit("ends") == pytest.approx(1 - 0.6**4)  # the legacy grid: 87 % touch a limit
    ends = grid_values("ends")  # both range ends are values; the end intervals are half as wide
    np.testing.assert_allclose(ends[:, [0, -1]], r)
    lo_e, hi_e = interval_bounds("ends")
    np.testing.assert_allclose((hi_e - lo_e)[:, 0] * 2, (hi_e - lo_e)[:, 1])
    with pytest.raises(UserError, match="did you mean 'centres'"):
        grid_values("centers")


def test_same_values_on_both_arms_give_mirrored_hands():
    """The right arm's axes are mirrored (docs/model.md): hands at (x, y, z) and (x, -y, z)."""
    m = load_fall_model(PhysicsSpec(hz=200.0)).model
    d = mujoco.MjData(m)
    adr = [m.joint(j).qposadr[0] for j in C.ARM_JOINTS]
    left, right = (m.body(b).id for b in C.HAND_BODIES)
    for grid in GRIDS:
        for p in (pose_grid(grid)[i] for i in SPREAD + (77, 318)):
            d.qpos[:] = m.qpos0
            d.qpos[adr] = p.qpos14()
            mujoco.mj_kinematics(m, d)
            assert np.allclose(d.xpos[left] * [1, -1, 1], d.xpos[right], atol=1e-9), p


@pytest.mark.parametrize("grid", GRIDS)
def test_samples_stay_in_their_intervals_and_map_back_to_their_pose(grid):
    rng = np.random.default_rng(0)
    ids = np.repeat(np.arange(625), 40)
    angles = sample_poses(rng, ids, grid)
    assert angles.shape == (len(ids), 14)
    assert np.array_equal(pose_of(angles, grid), ids)
    low, high = interval_bounds(grid)
    idx = np.array([p.indices for p in pose_grid(grid)])[ids]
    for j in range(4):
        x = angles[:, j]
        assert np.all(x >= low[j, idx[:, j]]) and np.all(x <= high[j, idx[:, j]])
        assert np.all(x[idx[:, j] < 4] < high[j, idx[idx[:, j] < 4, j]])  # inner upper bounds are open
    assert np.array_equal(angles[:, :7], angles[:, 7:])
    # noise fills the interval: not just the grid value
    assert np.ptp(angles[ids == 312, 0]) > 0.5 * (high[0, 2] - low[0, 2])
    single = sample_pose(rng, get_pose(312, grid), grid)
    assert single.shape == (14,) and pose_of(single, grid) == 312
    assert pose_of(pose_grid(grid)[99].qpos14(), grid) == 99
    # a midpoint belongs to the upper pose; values beyond the range to the end poses
    edge = get_pose(0, grid).qpos14()
    edge[0] = high[0, 0]
    assert pose_of(edge, grid) == get_pose(0, grid).id + 125
    edge[0] = -10.0
    assert pose_of(edge, grid) == 0
    with pytest.raises(ValueError, match="grid"):
        get_pose(get_pose(3, grid), next(g for g in GRIDS if g != grid))


# --------------------------------------------------------------------------- spec and dataset


def test_pose_dataset_spec_round_trips_and_validates():
    data = {"episodes_per_pose": 2, "poses": [5, 1]}
    spec = spec_from_dict("pose_dataset", data)
    assert spec.poses == (1, 5) and spec.sim.sim_hz == 200.0 and spec.sim.control_hz == 200.0
    assert spec_from_json(canonical_json(spec)) == spec
    assert run_id(spec) == run_id(spec_from_dict("pose_dataset", {"episodes_per_pose": 2, "poses": [1, 5]}))
    assert PoseDatasetSpec().episodes_per_pose == 20 and len(dataset_poses(PoseDatasetSpec())) == 625
    assert spec.grid == "centres" and run_id(spec) != run_id(spec_from_dict("pose_dataset", {**data, "grid": "ends"}))
    for bad, needle in (
        ({"grid": "end"}, "did you mean 'ends'"),
        ({"poses": [625]}, "625"),
        ({"episodes_per_pose": 0}, "episodes_per_pose"),
        ({"pose": [1]}, "poses"),
    ):
        with pytest.raises(UserError, match=needle):
            spec_from_dict("pose_dataset", bad)


def old_run_id(kind: str, data: dict) -> str:
    """The run id the code before a field existed gave a spec: the hash of its JSON without it."""
    text = json.dumps({"kind": kind, "spec": data}, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def test_a_dataset_stored_before_the_grid_field_is_the_ends_grid_and_keeps_its_id():
    old = spec_to_dict(PoseDatasetSpec(episodes_per_pose=3))
    del old["grid"], old["sim"]["engine"]  # sim.engine came later too (core.spec.SimSpec.LEGACY)
    spec = stored_spec("pose_dataset", old)
    assert spec.grid == LEGACY_GRID == "ends"
    assert dataset_id(spec) == old_run_id("pose_dataset", old)
    assert json.loads(canonical_json(spec))["spec"] == json.loads(json.dumps(old))  # stored as before
    assert spec_from_json(canonical_json(spec)) == spec
    new = PoseDatasetSpec(episodes_per_pose=3)
    assert new.grid == "centres" and dataset_id(new) != dataset_id(spec)
    assert json.loads(canonical_json(new))["spec"]["grid"] == "centres"


def test_interrupted_build_resumes_and_matches_an_uninterrupted_one(tmp_path: Path, store: Store):
    spec = tiny()
    calls = []

    def stop_after_first_chunk(stored: int, total: int) -> None:
        calls.append((stored, total))
        if stored >= 2:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        build_dataset(store, spec, on_chunk=stop_after_first_chunk, chunk_poses=2)
    assert calls == [(0, 6), (2, 6)]
    with store.session() as s:
        assert store_poses.stored_pose_ids(s, dataset_id(spec)) == set(SPREAD[:2])
        assert not store_poses.get_pose_dataset(s, dataset_id(spec)).complete

    resumed = build_dataset(store, spec, chunk_poses=2)
    assert (resumed.simulated, resumed.episodes, resumed.poses) == (4, 8, 6)
    assert build_dataset(store, spec).simulated == 0  # complete: nothing left to do
    with store.session() as s:
        record = store_poses.get_pose_dataset(s, dataset_id(spec))
        assert record.complete and record.poses_stored == 6
        features = store_poses.pose_features(s, dataset_id(spec))

    # Other chunks, other batch sizes, another file: the same numbers (each episode has its own seed).
    with open_store(str(tmp_path / "other.sqlite")) as other:
        assert build_dataset(other, spec, chunk_poses=4).simulated == 6
        with other.session() as s:
            assert store_poses.pose_features(s, dataset_id(spec)) == features

    fm = load_fall_model(spec.physics)
    assert [f.pose_id for f in features] == list(SPREAD)
    for f in features:
        assert f.values == get_pose(f.pose_id, spec.grid).values
        assert (f.episodes, f.flagged) == (2, 0)
        assert 0.2 < f.time_median < spec.sim.episode_s and f.time_mean == pytest.approx(f.time_median)
        assert f.body_median in fm.body_ids or f.body_median * 2 == int(f.body_median * 2)
        assert f.force_p95 >= f.force_mean > 300.0  # a fall hits harder than the robot's weight

    # --rebuild starts over, dropping what was computed from the old features
    with store.session() as s:
        kmeans.cluster(s, dataset_id(spec), 2)
    rebuilt = build_dataset(store, spec, rebuild=True)
    assert rebuilt.simulated == 6
    with store.session() as s:
        assert store_poses.get_clustering(s, "k2") is None
        assert store_poses.pose_features(s, dataset_id(spec)) == features


# --------------------------------------------------------------------------- K-means


def synthetic_dataset(store: Store) -> str:
    """All 625 poses with features in four blobs (faster than simulating 12,500 falls)."""
    rng = np.random.default_rng(3)
    centres = np.array([[0.6, 7, 2000], [0.8, 13, 4500], [1.1, 22, 3000], [0.7, 1, 6000]])
    spec = PoseDatasetSpec(seed=12345)
    did = dataset_id(spec)
    rows = []
    for p in pose_grid(spec.grid):
        t, b, f = centres[p.id % 4] + rng.normal(0, [0.03, 1.0, 150.0])
        rows.append(
            store_poses.PoseFeatureRow(
                pose_id=p.id,
                values=p.values,
                episodes=20,
                flagged=0,
                time_mean=t,
                time_median=t,
                body_mean=b,
                body_median=b,
                force_mean=f * 0.9,
                force_p95=f,
            )
        )
    with store.session() as s:
        store_poses.upsert_pose_dataset(s, did, canonical_json(spec))
        store_poses.add_pose_features(s, did, rows)
        store_poses.set_pose_dataset_complete(s, did)
    return did


def test_clustering_is_stored_deterministic_and_looked_up_by_pose(store: Store):
    did = synthetic_dataset(store)
    with store.session() as s:
        first = kmeans.cluster(s, did, 4, seed=7)
        again = kmeans.cluster(s, did, 4, seed=7)
        assert [c.name for c in store_poses.list_clusterings(s)] == ["k4"]  # replaced, not duplicated
    assert first.labels == again.labels and first.centroids == again.centroids
    assert sorted(first.labels) == list(range(625)) and set(first.labels.values()) == {0, 1, 2, 3}
    assert (first.name, first.k, first.seed, first.dataset_id) == ("k4", 4, 7, did)
    assert first.features == kmeans.FEATURES and len(first.centroids) == 4 and len(first.scaler_std) == 3
    assert 0.5 < first.silhouette <= 1.0  # four well separated blobs
    blob = {p: p % 4 for p in range(625)}  # the clusters are the blobs, whatever their numbering
    assert len({(blob[p], lab) for p, lab in first.labels.items()}) == 4

    rng = np.random.default_rng(1)
    ids = rng.integers(0, 625, 500)
    with store.session() as s:
        grid = kmeans.clustering_grid(s, first)
    assert grid == "centres"
    angles = sample_poses(rng, ids, grid)
    assert np.array_equal(kmeans.cluster_of(first, angles, grid), [first.labels[p] for p in ids])
    assert kmeans.cluster_of(first, angles[0], grid) == first.labels[int(ids[0])]
    with store.session() as s:
        k12 = kmeans.cluster(s, did, 12, seed=0)
    assert -1.0 <= k12.silhouette <= 1.0 and set(k12.labels.values()) == set(range(12))


def test_scan_stores_a_silhouette_per_k_and_names_the_best(store: Store):
    did = synthetic_dataset(store)
    with store.session() as s:
        result = kmeans.scan(s, did, ks=range(2, 12, 2), seed=0)
        stored_id, rows = store_poses.silhouette_scan(s)
    assert stored_id == did and rows == result.rows
    assert [r.k for r in rows] == [2, 4, 6, 8, 10]
    assert all(-1.0 <= r.silhouette <= 1.0 for r in rows)
    assert result.best[0] == 4 and len(result.best) == 3  # the four blobs
    with store.session() as s:
        assert kmeans.scan(s, did, ks=[4, 700]).skipped == [700]
        with pytest.raises(UserError, match="no pose dataset"):
            kmeans.scan(s, "nope")


# --------------------------------------------------------------------------- figures


def test_figures_from_the_store(store: Store):
    did = synthetic_dataset(store)
    with store.session() as s:
        with pytest.raises(UserError, match="cluster --scan"):
            ch4_figure(s, "silhouette")
        kmeans.scan(s, did, ks=range(2, 8, 2))
        kmeans.cluster(s, did, 4)
        figures = [ch4_figure(s, "silhouette"), ch4_figure(s, "clusters-k4")]
        with pytest.raises(UserError, match="cluster --k 5"):
            ch4_figure(s, "clusters-k5")
        with pytest.raises(UserError, match="silhouette or clusters-kK"):
            ch4_figure(s, "clusters")
    for fig in figures + [
        silhouette_figure([store_poses.ScanRow(2, 0.3, 0)]),
        cluster_scatter_figure(np.random.default_rng(0).random((40, 3)), np.arange(40) % 30, 30),
    ]:
        assert isinstance(fig, Figure) and fig.axes
        fig.canvas.draw()
    assert sum(len(c.get_offsets()) for c in figures[1].axes[0].collections) == 625


# --------------------------------------------------------------------------- CLI


def invoke(*args: str):
    return CliRunner().invoke(app, list(args), catch_exceptions=False)


def test_cli_cluster_show_and_scan_on_a_tiny_dataset(tmp_path: Path):
    db = str(tmp_path / "cli.sqlite")
    common = ("--poses", "0-23", "--episodes", "1", "--no-progress", "--db", db)
    first = invoke("cluster", "--k", "3", *common)
    assert first.exit_code == 0, first.output
    assert "clustering k3: k = 3" in first.output and "silhouette" in first.output
    assert "simulated 24 of 24 poses" in first.output
    again = invoke("cluster", "--k", "3", *common)
    assert "all 24 poses stored already" in again.output  # reused, not simulated again
    show = invoke("cluster", "--k", "3", "--show", "--db", db)
    assert show.exit_code == 0, show.output
    assert "cluster 0 (" in show.output and "0[0000]" in show.output and "centres grid" in show.output
    assert "shoulder_sagittal: 0=-153  1=-99  2=-45  3=9  4=63" in show.output  # range -180..90, 54 deg apart
    scan = invoke("cluster", "--scan", *common)
    assert scan.exit_code == 0, scan.output
    assert "best k:" in scan.output and "skipped k = 24, 26" in scan.output
    ends = invoke("cluster", "--k", "3", "--grid", "ends", *common)  # the legacy grid: its own dataset
    assert ends.exit_code == 0, ends.output
    assert "(ends grid): simulated 24 of 24 poses" in ends.output
    shown = invoke("cluster", "--k", "3", "--show", "--db", db).output
    assert "ends grid" in shown and "shoulder_sagittal: 0=-180" in shown  # k3 now of the ends dataset
    con = sqlite3.connect(db)
    try:
        assert con.execute("SELECT count(*) FROM cluster_labels").fetchone()[0] == 24
        assert con.execute("SELECT count(*) FROM silhouette_scans").fetchone()[0] == 11  # k = 2..22
        assert con.execute("SELECT count(*) FROM pose_datasets").fetchone()[0] == 2
    finally:
        con.close()


@pytest.mark.parametrize(
    "args, needle",
    [
        (("--k", "1"), "2 <= k <= 624"),
        (("--k", "625"), "2 <= k <= 624"),
        ((), "--k K"),
        (("--k", "4", "--scan"), "--scan"),
        (("--show",), "--show needs --k"),
        (("--k", "5", "--show"), "no clustering k5"),
        (("--k", "30", "--poses", "0-9", "--episodes", "1"), "2 <= k <= 9"),
        (("--k", "3", "--poses", "0-700"), "pose ids are 0..624"),
        (("--k", "3", "--format", "html"), "--format"),
    ],
)
def test_cli_bad_input_exits_2_naming_the_problem(tmp_path: Path, args, needle):
    db = tmp_path / "bad.sqlite"
    open_store(str(db)).close()
    result = CliRunner().invoke(app, ["cluster", *args, "--no-progress", "--db", str(db)])
    assert result.exit_code == 2, result.output
    assert needle in result.output


def test_cli_cluster_has_help_with_an_example():
    result = invoke("cluster", "--help")
    assert result.exit_code == 0 and "Example: ballbot-lab cluster --k 12" in result.output
    for option in ("--k", "--scan", "--show", "--rebuild", "--seed", "--episodes", "--grid", "--db"):
        assert option in result.output


# --------------------------------------------------------------------------- migration


def test_a_version_1_database_is_upgraded_to_2(tmp_path: Path):
    from alembic import command

    from ballbot_lab.store.db import _alembic_config, make_engine

    path = tmp_path / "v1.sqlite"
    url = normalize_url(str(path))
    engine = make_engine(url)
    config = _alembic_config(url)
    with engine.begin() as conn:  # exactly what a version 1 ballbot-lab created
        config.attributes["connection"] = conn
        command.upgrade(config, "0001")
    engine.dispose()
    con = sqlite3.connect(path)
    con.execute(
        "INSERT INTO runs (id, kind, spec_json, status, attempts, created_at) "
        "VALUES ('r1', 'freefall', '{}', 'done', 1, '2025-01-01 00:00:00')"
    )
    con.commit()
    assert con.execute("SELECT version FROM schema_info").fetchall() == [(1,)]
    con.close()

    with pytest.raises(UserError, match=r"schema version 1, older .* run `ballbot-lab db upgrade`"):
        open_store(str(path))
    result = invoke("db", "upgrade", "--db", str(path))
    assert result.exit_code == 0, result.output
    with open_store(str(path), create=False) as st:
        facts = info(st)
        assert (facts.schema_version, facts.alembic_revision) == (SCHEMA_VERSION, f"{SCHEMA_VERSION:04d}")
        with st.session() as s:
            assert store_runs.get_run(s, "r1").status == "done"  # old rows survive
            assert store_poses.silhouette_scan(s) == (None, [])
    con = sqlite3.connect(path)
    tables = {r[0] for r in con.execute("SELECT name FROM sqlite_master WHERE type = 'table'")}
    con.close()
    assert {"pose_datasets", "pose_features", "clusterings", "cluster_labels", "silhouette_scans"} <= tables
