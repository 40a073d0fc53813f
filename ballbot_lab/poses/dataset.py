"""The pose dataset job (thesis section 4.3.3): free falls from every grid pose, summarised per pose.

The poses are those of the spec's `grid` (`poses/grid.py`); the dataset id hashes the spec, grid
included, so the datasets of the two grids live side by side in one database. Every pose falls
`episodes_per_pose` times with no policy, its arms held in the pose by their servos, from a tilt
drawn per episode (`FallInit`). Per episode we keep the time of impact (when the largest vertical
contact force F_z occurs, the thesis' definition), the body of impact (the MuJoCo body id carrying
that maximum) and the maximum F_z itself; per pose, the mean and median time and body and the mean
and 95th percentile of the force (`store_poses.PoseFeatureRow`).

All episodes of `CHUNK_POSES` poses step together in one `sim.engine.free_falls` batch (500 robots with the
defaults). Each chunk is stored as soon as it is simulated, through its own short session, so an
interrupted build keeps its finished chunks and the next build simulates only the missing poses.
Episode e of pose p always starts from the seed stream (seed, p, e), so the chunking changes
nothing in the results.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from ballbot_lab.core.spec import canonical_json, run_id
from ballbot_lab.humanoid.engine import free_falls, tilt_state
from ballbot_lab.humanoid.model import load_fall_model
from ballbot_lab.poses.grid import N_POSES, get_pose
from ballbot_lab.poses.spec import PoseDatasetSpec
from ballbot_lab.store import Store
from ballbot_lab.store import poses as store_poses
from ballbot_lab.store.poses import PoseFeatureRow

ProgressCallback = Callable[[int, int], None]
"""Called as (poses stored, poses in the dataset): once before the first chunk, then after each."""

CHUNK_POSES = 25
"""Poses simulated in one batch (500 robots) and stored together; a build resumes per chunk. Not
part of the spec: it changes the speed, never the numbers (each episode has its own seed)."""


@dataclass(frozen=True)
class EpisodeImpacts:
    """Per-episode results of a batch of falls, each array (n,)."""

    time: np.ndarray
    """Time of the maximum F_z, seconds."""
    body: np.ndarray
    """MuJoCo body id carrying the maximum F_z."""
    force: np.ndarray
    """Maximum F_z, newtons."""
    flagged: np.ndarray
    """Episodes MuJoCo warned about or that diverged (left out of the statistics)."""


@dataclass(frozen=True)
class BuildResult:
    """What `build_dataset` did."""

    dataset_id: str
    poses: int
    """Poses in the dataset."""
    simulated: int
    """Poses simulated by this build (the others were stored already)."""
    episodes: int
    """Episodes simulated by this build."""
    sim_steps: int
    wall_s: float


def dataset_id(spec: PoseDatasetSpec) -> str:
    """The dataset's id: the run id of its spec."""
    return run_id(spec)


def dataset_poses(spec: PoseDatasetSpec) -> list[int]:
    """The pose ids the dataset covers, in id order."""
    return sorted(spec.poses) if spec.poses else list(range(N_POSES))


def pose_episode_seed(seed: int, pose_id: int, episode: int) -> int:
    """A stable 63-bit seed for episode `episode` of pose `pose_id` of a dataset seeded `seed`."""
    state = np.random.SeedSequence([seed, pose_id, episode]).generate_state(2, np.uint64)[0]
    return int(state >> np.uint64(1))


def initial_states(spec: PoseDatasetSpec, pose_ids: Sequence[int]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(qpos, qvel, ctrl) of every episode of `pose_ids`, pose-major: the arms in the pose, the servo
    targets holding it, the trunk tilted as drawn from the episode's seed."""
    fm = load_fall_model(spec.physics)
    n = len(pose_ids) * spec.episodes_per_pose
    qpos, qvel = np.empty((n, fm.model.nq)), np.empty((n, fm.model.nv))
    ctrl = np.zeros((n, fm.model.nu))
    i = 0
    for p in pose_ids:
        arms = get_pose(p, spec.grid).qpos14()
        for e in range(spec.episodes_per_pose):
            q, v = tilt_state(fm, np.random.default_rng(pose_episode_seed(spec.seed, p, e)), spec.init)
            q[fm.arm_qpos_adr] = arms
            qpos[i], qvel[i] = q, v
            ctrl[i, fm.arm_actuator_ids] = arms
            i += 1
    return qpos, qvel, ctrl


def simulate_poses(spec: PoseDatasetSpec, pose_ids: Sequence[int], nthread: int = 0) -> tuple[EpisodeImpacts, int]:
    """Every episode of `pose_ids` in one batch; (impacts pose-major, simulator steps run)."""
    fm = load_fall_model(spec.physics)
    falls = free_falls(
        fm,
        *initial_states(spec, pose_ids),
        spec.physics.max_steps(spec.sim),
        spec.ground,
        count_ball=spec.count_ball,
        nthread=nthread,
        engine=spec.sim.engine,
    )
    a = falls.acc
    impacts = EpisodeImpacts(
        time=a.max_fz_step * fm.model.opt.timestep,
        body=fm.body_ids[a.max_fz_body].astype(int),
        force=a.max_fz.copy(),
        flagged=np.array([o.flagged for o in falls.outcomes], bool),
    )
    return impacts, falls.sim_steps


def summarise(pose_id: int, impacts: EpisodeImpacts, grid: str) -> PoseFeatureRow:
    """The features of one pose of `grid` from its episodes; NaN where every episode was flagged."""
    ok = ~impacts.flagged
    t, b, f = impacts.time[ok], impacts.body[ok].astype(float), impacts.force[ok]

    def stat(fn: Callable[[np.ndarray], float], x: np.ndarray) -> float:
        return float(fn(x)) if len(x) else float("nan")

    return PoseFeatureRow(
        pose_id=pose_id,
        values=get_pose(pose_id, grid).values,
        episodes=int(ok.sum()),
        flagged=int((~ok).sum()),
        time_mean=stat(np.mean, t),
        time_median=stat(np.median, t),
        body_mean=stat(np.mean, b),
        body_median=stat(np.median, b),
        force_mean=stat(np.mean, f),
        force_p95=stat(lambda x: np.percentile(x, 95), f),
    )


def features_of_poses(
    spec: PoseDatasetSpec, pose_ids: Sequence[int], nthread: int = 0
) -> tuple[list[PoseFeatureRow], int]:
    """Simulate `pose_ids` in one batch and summarise each; (rows, simulator steps)."""
    impacts, steps = simulate_poses(spec, pose_ids, nthread)
    e = spec.episodes_per_pose
    rows = []
    for j, p in enumerate(pose_ids):
        part = slice(j * e, (j + 1) * e)
        rows.append(
            summarise(
                p,
                EpisodeImpacts(impacts.time[part], impacts.body[part], impacts.force[part], impacts.flagged[part]),
                spec.grid,
            )
        )
    return rows, steps


def build_dataset(
    store: Store,
    spec: PoseDatasetSpec,
    *,
    rebuild: bool = False,
    nthread: int = 0,
    on_chunk: ProgressCallback | None = None,
    chunk_poses: int = CHUNK_POSES,
) -> BuildResult:
    """Make the dataset of `spec` complete in `store`, simulating only the poses not stored yet.

    `rebuild` first deletes the stored features and everything computed from them (clusterings
    and scans of this dataset). Each chunk of poses is stored in its own session as soon as it is
    simulated; an exception (KeyboardInterrupt included) loses at most the chunk in progress.
    """
    t0 = time.perf_counter()
    did = dataset_id(spec)
    wanted = dataset_poses(spec)
    with store.session() as s:
        store_poses.upsert_pose_dataset(s, did, canonical_json(spec))
        if rebuild:
            store_poses.clear_pose_dataset(s, did)
        stored = store_poses.stored_pose_ids(s, did)
    missing = [p for p in wanted if p not in stored]
    done = len(wanted) - len(missing)
    if on_chunk is not None:
        on_chunk(done, len(wanted))
    steps = 0
    for start in range(0, len(missing), chunk_poses):
        chunk = missing[start : start + chunk_poses]
        rows, n = features_of_poses(spec, chunk, nthread)
        steps += n
        with store.session() as s:
            store_poses.add_pose_features(s, did, rows)
        done += len(chunk)
        if on_chunk is not None:
            on_chunk(done, len(wanted))
    with store.session() as s:
        store_poses.set_pose_dataset_complete(s, did, True)
    return BuildResult(
        dataset_id=did,
        poses=len(wanted),
        simulated=len(missing),
        episodes=len(missing) * spec.episodes_per_pose,
        sim_steps=steps,
        wall_s=time.perf_counter() - t0,
    )
