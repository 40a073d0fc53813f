"""The chapter 4 job: train a method on many initial arm poses, then test it pose by pose (Tables 4.3, 4.4).

Training (`poses/task.py` draws the poses): `multi` trains one policy per cluster in scope, each in
`run_dir/cluster_<c>/` with the full PPO budget; every other method trains one policy in
`run_dir/train/`. The cluster-size study is `multi` restricted to the highest-force `clusters`.

The clustering is read from the database by name; its dataset must be of the spec's `grid`
(`stored_clustering`), else the run stops before training with a UserError, and so does a sweep of
such runs before any starts (`check_inputs`).

Evaluation (thesis section 4.3.3): for every grid pose in scope (the poses of `spec.clusters`, or all
the clustering's poses), `eval_episodes` falls from the exact grid pose (no noise), episode e with the
tilt drawn from (eval_seed, e), run with the policy (for multi: the one of the pose's cluster) and as
a free fall from the same states. Mcf is an episode's largest floor F_z over time and counted bodies
(eq. 4.6); per pose its mean over the unflagged episodes. Delta-M = (free - policy) / free is a
fraction, as in eq. 4.7 (the tables print T-Delta-M and TS in percent); success: policy < free.
Standard deviations are population ones (ddof = 0; the thesis does not say).

Metric rows: `pose/<id>/mcf`, `pose/<id>/free_mcf`, `pose/<id>/delta`, `pose/<id>/success` (0/1),
`pose/<id>/cluster`, `pose/<id>/flagged`; `summary/t_delta_m`, `summary/ts`, `summary/s_delta_m`,
`summary/s_delta_std`, `summary/f_delta_m`, `summary/f_delta_std` (absent when there are no
successes / failures), `summary/poses`, `summary/successes`; `policy/cluster_<c>` = c for each
member (which policy serves which cluster; artifacts `cluster_<c>/policy_torchscript` ...), training
curves `train/<key>` (multi: `train/cluster_<c>/<key>`); with `curve_every`, the method's learning
curve `curve/t_delta_m` and `curve/env_steps` (step = iteration, `poses/curve.py`); for the
curriculum `curriculum/threshold_sc` (the threshold as a max S_c, N^2),
`curriculum/threshold_reward` (the same in r_eb units), per stage (step = stage)
`curriculum/iterations` (PPO iterations it ran), `curriculum/episodes` (finished episodes, all
robots), `curriculum/windows` (threshold tests, windows of `ppo.num_envs` finished episodes),
`curriculum/threshold_met` (windows that met it), `curriculum/best_sc` (the lowest window mean of
max S_c, N^2; absent without a window), for each stage left `curriculum/advance` (value = finished
episodes it ran) and `curriculum/by_threshold` (1: the threshold, 0: the cap ended it), and
`curriculum/final_stage`.
"""

from __future__ import annotations

import dataclasses
import functools
import os
import time
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np
from sqlalchemy.orm import Session

from ballbot_lab.core.env import DB_ENV
from ballbot_lab.core.errors import UserError
from ballbot_lab.core.results import Artifact, JobResult
from ballbot_lab.core.seeding import episode_seed
from ballbot_lab.falls.task import ACT_DIM, run_episodes
from ballbot_lab.poses.curve import KEY, curve_rows, pose_curve
from ballbot_lab.poses.kmeans import clustering_grid
from ballbot_lab.poses.spec import Ch4PolicySpec, training_spec
from ballbot_lab.poses.task import Ch4FallTask, Curriculum, scope_poses
from ballbot_lab.store import poses as store_poses
from ballbot_lab.store.poses import ClusteringRecord

EVAL_BATCH = 256
"""Test falls stepped together."""

Rows = list[tuple[str, int, float]]
Policy = Callable[[np.ndarray], np.ndarray]


def cluster_command(name: str, grid: str) -> str:
    """The command that stores clustering `name` on `grid`."""
    k = name[1:] if name.startswith("k") and name[1:].isdigit() else "K"
    return f"ballbot-lab cluster --k {k}" + ("" if grid == Ch4PolicySpec.grid else f" --grid {grid}")


def stored_clustering(session: Session, spec: Ch4PolicySpec) -> ClusteringRecord | None:
    """The clustering `spec` names, or None if it is not stored; UserError if its dataset was built
    on another grid than the spec's (its labels would belong to other poses)."""
    record = store_poses.get_clustering(session, spec.clustering)
    if record is None:
        return None
    grid = clustering_grid(session, record)
    if grid != spec.grid:
        raise UserError(
            f"clustering {record.name} was made from pose dataset {record.dataset_id} on the {grid!r} grid, "
            f"but the run's grid is {spec.grid!r}: run `{cluster_command(record.name, spec.grid)}` "
            f"(it replaces {record.name}) or set grid = {grid!r}"
        )
    return record


def check_inputs(session: Session, specs: Sequence[Ch4PolicySpec]) -> list[str]:
    """What the runs `specs` need from the database and lack: the clusterings they name, stored from a
    dataset of their grid; one sentence per problem (none: every run can start)."""
    problems: list[str] = []
    missing: dict[str, str] = {}
    for spec in specs:
        try:
            if stored_clustering(session, spec) is None:
                missing.setdefault(spec.clustering, spec.grid)
        except UserError as e:
            problems.append(str(e))
    if missing:
        commands = "; ".join(cluster_command(n, g) for n, g in sorted(missing.items()))
        problems.insert(0, f"the clustering(s) {', '.join(sorted(missing))} are not stored: run `{commands}` first")
    return list(dict.fromkeys(problems))


def load_clustering(spec: Ch4PolicySpec, url: str | None = None) -> ClusteringRecord:
    """The stored clustering of `spec` (`stored_clustering`); UserError naming the command that stores
    it if it is absent or of another grid."""
    from ballbot_lab.store import DEFAULT_URL, open_store

    url = url or os.environ.get(DB_ENV) or DEFAULT_URL
    with open_store(url, create=False, read_only=True) as store, store.session() as session:
        record = stored_clustering(session, spec)
    if record is None:
        raise UserError(
            f"no clustering {spec.clustering!r} in {url}: run `{cluster_command(spec.clustering, spec.grid)}` first"
        )
    return record


def chosen_clusters(spec: Ch4PolicySpec, clustering: ClusteringRecord) -> tuple[int, ...]:
    """`spec.clusters`, or the `top_clusters` of highest force (centroid force_p95), label order."""
    if not spec.top_clusters:
        return spec.clusters
    if spec.top_clusters > clustering.k:
        raise UserError(f"top_clusters = {spec.top_clusters} exceeds the {clustering.k} clusters of {clustering.name}")
    if "force_p95" not in clustering.features:
        raise UserError(f"clustering {clustering.name} has no force_p95 feature to rank its clusters by")
    force = np.array(clustering.centroids)[:, clustering.features.index("force_p95")]
    return tuple(sorted(int(c) for c in np.argsort(-force, kind="stable")[: spec.top_clusters]))


def members(spec: Ch4PolicySpec, clustering: ClusteringRecord) -> list[int]:
    """Clusters a multi-policy trains one member for: `spec.clusters`, or all of the clustering's."""
    return list(spec.clusters) if spec.clusters else sorted(set(clustering.labels.values()))


def run_ch4(
    spec: Ch4PolicySpec,
    run_dir: Path,
    nthread: int = 0,
    *,
    clustering: ClusteringRecord | None = None,
    train: bool = True,
) -> JobResult:
    """Train `spec`'s method (unless `train` is false: use the policies in run_dir) and evaluate it
    on every pose in scope; returns the rows and files to store. `clustering`: the record itself
    (tests, callers holding a session, who check its grid with `stored_clustering`), else read by
    name from the database (`load_clustering`, which refuses one of another grid)."""
    from ballbot_lab.rl.train import load_policy

    clustering = clustering or load_clustering(spec)
    run_dir = Path(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    labels, k = clustering.labels, clustering.k
    spec = dataclasses.replace(spec, clusters=chosen_clusters(spec, clustering))
    scope = scope_poses(labels, spec.clusters)
    base = training_spec(spec)
    metrics: list[tuple[str, int, float]] = []
    artifacts: list[Artifact] = []

    jobs = (
        [(f"cluster_{c}", dataclasses.replace(base, clusters=(c,)), c) for c in members(spec, clustering)]
        if spec.method == "multi"
        else [("train", base, None)]
    )
    policies: dict[int | None, Policy] = {}
    curves: list[tuple[int, dict[int, float]]] = []  # per training: (its poses, its learning curve)
    for folder, member, cluster in jobs:
        if train:
            rows, files, curve = _train_member(member, run_dir, folder, cluster, labels, k, nthread)
            metrics += rows
            artifacts += files
            curves.append(curve)
        if cluster is not None:
            metrics.append((f"policy/cluster_{cluster}", 0, float(cluster)))
        policies[cluster] = load_policy(run_dir / folder)
    if spec.curve_every and curves:
        metrics += curve_rows(curves, spec.ppo.num_envs * spec.ppo.horizon)

    start = time.perf_counter()
    metrics += evaluate(spec, scope, labels, k, policies, nthread=nthread)
    metrics.append(("eval/wall_s", 0, time.perf_counter() - start))
    return JobResult(metrics=metrics, artifacts=artifacts)


def _train_member(
    member: Ch4PolicySpec,
    run_dir: Path,
    folder: str,
    cluster: int | None,
    labels: dict[int, int],
    k: int,
    nthread: int,
) -> tuple[Rows, list[Artifact], tuple[int, dict[int, float]]]:
    """Train one policy of the method (the only one, or cluster `cluster`'s) in run_dir/folder: its
    curves and totals under train/ (train/<folder>/ for a cluster's), its files, the curriculum's
    stage advances, and its learning curve: (poses it trains on, {iteration: percent}),
    `poses/curve.py`, the dict empty without one."""
    from ballbot_lab.falls.vecenv import fall_env
    from ballbot_lab.rl.train import train as train_ppo

    prefix = "train" if cluster is None else f"train/{folder}"
    poses = scope_poses(labels, member.clusters)
    tasks: list[Ch4FallTask] = []
    result = train_ppo(
        member,
        run_dir / folder,
        nthread=nthread,
        env_factory=functools.partial(fall_env, task_factory=_factory(labels, k, tasks)),
        validation=pose_curve(member, poses, labels, k, nthread),
    )
    curve = (len(poses), {step: value for key, step, value in result.curves if key == KEY})
    rows = [(f"{prefix}/{key}", step, value) for key, step, value in result.curves]
    rows += [(f"{prefix}/iterations", 0, float(result.iterations)), (f"{prefix}/wall_s", 0, result.wall_s)]
    art = "" if cluster is None else f"{folder}/"
    files = [
        Artifact.of(f"{art}{name}", path)
        for name, path in (
            ("checkpoint", result.checkpoint),
            ("policy_torchscript", result.torchscript),
            ("policy_onnx", result.onnx),
        )
    ]
    curriculum = tasks[-1].curriculum if tasks else None
    if curriculum is not None:
        rows += curriculum_rows(member, curriculum)
    return rows, files, curve


def curriculum_rows(spec: Ch4PolicySpec, curriculum: Curriculum) -> Rows:
    """The curriculum's threshold and, per stage, how long it ran, how often its windows met the
    threshold and how it ended (the module docstring lists the keys)."""
    to_sc = spec.threshold_sc / spec.threshold_reward
    rows: Rows = [
        ("curriculum/threshold_sc", 0, spec.threshold_sc),
        ("curriculum/threshold_reward", 0, spec.threshold_reward),
    ]
    for log in curriculum.stages:
        rows += [
            ("curriculum/iterations", log.stage, log.steps / spec.ppo.horizon),
            ("curriculum/episodes", log.stage, float(log.episodes)),
            ("curriculum/windows", log.stage, float(log.windows)),
            ("curriculum/threshold_met", log.stage, float(log.met)),
        ]
        if log.windows:
            rows.append(("curriculum/best_sc", log.stage, log.best * to_sc))
        if log.ended_by:
            rows += [
                ("curriculum/advance", log.stage, float(log.episodes)),
                ("curriculum/by_threshold", log.stage, float(log.ended_by == "threshold")),
            ]
    rows.append(("curriculum/final_stage", 0, float(curriculum.stage)))
    return rows


def evaluate(
    spec: Ch4PolicySpec,
    scope: list[int],
    labels: dict[int, int],
    k: int,
    policies: dict[int | None, Policy],
    nthread: int = 0,
) -> list[tuple[str, int, float]]:
    """Per-pose and summary rows of policy against free fall on the poses `scope`. `policies` maps
    a cluster to its policy (multi) or holds one policy under None."""
    groups: dict[int | None, list[int]] = {}
    for p in scope:
        groups.setdefault(labels[p] if None not in policies else None, []).append(p)
    mcf: dict[int, list[float]] = {}
    free: dict[int, list[float]] = {}
    flagged: dict[int, int] = {}
    tasks: dict[int, Ch4FallTask] = {}
    for cluster, poses in groups.items():
        if cluster not in policies:
            raise UserError(f"no policy for cluster {cluster}")
        pairs = [(p, ep) for p in poses for ep in range(spec.eval_episodes)]
        for lo in range(0, len(pairs), EVAL_BATCH):
            chunk = pairs[lo : lo + EVAL_BATCH]
            if len(chunk) not in tasks:
                tasks[len(chunk)] = Ch4FallTask(training_spec(spec), len(chunk), labels=labels, k=k, nthread=nthread)
            ours, theirs, bad = _paired_falls(tasks[len(chunk)], spec, chunk, policies[cluster])
            for i, (p, _) in enumerate(chunk):
                flagged[p] = flagged.get(p, 0) + int(bad[i])
                if not bad[i]:
                    mcf.setdefault(p, []).append(ours[i])
                    free.setdefault(p, []).append(theirs[i])
    return _pose_rows(scope, labels, mcf, free, flagged)


def _paired_falls(
    task: Ch4FallTask, spec: Ch4PolicySpec, chunk: list[tuple[int, int]], policy: Policy
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Max F_z with the policy and in free fall from the same test states (pose, episode), and
    whether either fall was flagged."""
    states = [_test_state(task, spec, p, ep) for p, ep in chunk]
    ours, ours_bad = _falls(task, states, policy)
    theirs, theirs_bad = _falls(task, states, lambda obs: np.zeros((len(obs), ACT_DIM)))
    return ours, theirs, np.logical_or(ours_bad, theirs_bad)


def _pose_rows(
    scope: list[int],
    labels: dict[int, int],
    mcf: dict[int, list[float]],
    free: dict[int, list[float]],
    flagged: dict[int, int],
) -> Rows:
    """Per pose: cluster, flagged falls, mean max F_z with policy and free, Delta and success; then
    the summary over poses."""
    rows: list[tuple[str, int, float]] = []
    deltas, success = [], []
    for p in scope:
        rows += [(f"pose/{p}/cluster", 0, float(labels[p])), (f"pose/{p}/flagged", 0, float(flagged.get(p, 0)))]
        if p not in mcf:
            continue
        m, f = float(np.mean(mcf[p])), float(np.mean(free[p]))
        d = (f - m) / f
        deltas.append(d)
        success.append(m < f)
        rows += [
            (f"pose/{p}/mcf", 0, m),
            (f"pose/{p}/free_mcf", 0, f),
            (f"pose/{p}/delta", 0, d),
            (f"pose/{p}/success", 0, float(m < f)),
        ]
    rows += summary_rows(np.array(deltas), np.array(success, bool))
    return rows


def summary_rows(deltas: np.ndarray, success: np.ndarray) -> list[tuple[str, int, float]]:
    """T-Delta-M, TS and the success / failure means and standard deviations (fractions)."""
    rows = [("summary/poses", 0, float(len(deltas))), ("summary/successes", 0, float(success.sum()))]
    if not len(deltas):
        return rows
    rows += [("summary/t_delta_m", 0, float(deltas.mean())), ("summary/ts", 0, float(success.mean()))]
    for name, part in (("s", deltas[success]), ("f", deltas[~success])):
        if len(part):
            rows += [
                (f"summary/{name}_delta_m", 0, float(part.mean())),
                (f"summary/{name}_delta_std", 0, float(part.std())),
            ]
    return rows


def _factory(labels: dict[int, int], k: int, made: list[Ch4FallTask]) -> Callable[..., Ch4FallTask]:
    """`train`'s task factory: a `Ch4FallTask` on the clustering, kept in `made` (its curriculum is read)."""

    def factory(spec: Ch4PolicySpec, n: int, *, nthread: int = 0, seed: int | None = None) -> Ch4FallTask:
        made.append(Ch4FallTask(spec, n, labels=labels, k=k, nthread=nthread, seed=seed))
        return made[-1]

    return factory


def _falls(task: Ch4FallTask, states: list, policy: Policy) -> tuple[np.ndarray, np.ndarray]:
    """(Mcf, flagged) per robot of `task` run from `states` until its episode ends (no traces kept)."""
    flagged = run_episodes(task, states, policy)
    return task.acc.on_host().max_fz.copy(), flagged


def _test_state(task: Ch4FallTask, spec: Ch4PolicySpec, pose: int, episode: int) -> tuple[np.ndarray, np.ndarray, str]:
    return task.pose_state(pose, np.random.default_rng(episode_seed(spec.eval_seed, episode)))
