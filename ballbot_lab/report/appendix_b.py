"""Appendix B: film strips of one fall per chapter 4 method, all from the same start (both arms
stretched out in front of the body, as in the thesis), drawn offscreen from the stored policies.

B.1 is the free fall (no policy), B.2 the multi-policy, B.3 the single policy with cluster
information, B.4 the single policy without it, B.5 the curriculum. The policy of a method is the
one of its latest finished `ch4_policy` run on the default pose grid (`Ch4PolicySpec.grid`) in the
database; the fall's tilt is episode 0 of that run's test falls.
"""

from __future__ import annotations

import dataclasses

import numpy as np
from matplotlib.figure import Figure
from sqlalchemy.orm import Session

from ballbot_lab.core.errors import UserError
from ballbot_lab.core.seeding import episode_seed
from ballbot_lab.experiments import stored_spec
from ballbot_lab.falls.task import ACT_DIM, run_episodes
from ballbot_lab.humanoid import constants as C
from ballbot_lab.humanoid.engine import tilt_state
from ballbot_lab.poses.grid import pose_of
from ballbot_lab.poses.job import cluster_command, stored_clustering
from ballbot_lab.poses.spec import Ch4PolicySpec, stored_grid, training_spec
from ballbot_lab.poses.task import Ch4FallTask
from ballbot_lab.rl.config import POLICY_ARTIFACT
from ballbot_lab.store import results as store_results
from ballbot_lab.store import runs as store_runs
from ballbot_lab.store.files import RunFiles, default_files

FIGURES = {"B.1": None, "B.2": "multi", "B.3": "cluster_obs", "B.4": "single", "B.5": "curriculum"}
CAPTIONS = {
    "B.1": "without any control policy",
    "B.2": "with the multi-policy approach",
    "B.3": "with the single-policy approach with clustering information",
    "B.4": "with the single-policy approach without clustering information",
    "B.5": "with the curriculum learning approach",
}
FRAMES = 8


def arms_outstretched() -> np.ndarray:
    """Both shoulders swung forward to horizontal, everything else at 0 (the thesis' start)."""
    arms = np.zeros(len(C.ARM_JOINTS))
    for side in C.ARM_SIDES:
        arms[C.ARM_JOINTS.index(f"{side}_shoulder_sagittal")] = -np.pi / 2
    return arms


def appendix_b_figure(s: Session, figure_id: str, sweep: str | None = None, files: RunFiles | None = None) -> Figure:
    """Figure `figure_id` (B.1 ... B.5) as a film strip of the fall, one row of frames; the method's
    policy is read under `files`' run root (default beside the database) once its checksum is the
    stored one."""
    from ballbot_lab.render import film_strip, render_frames
    from ballbot_lab.rl.train import load_policy

    method = FIGURES[figure_id]
    record = _latest_run(s, method, sweep)
    spec = stored_spec("ch4_policy", record.spec["spec"]) if record else Ch4PolicySpec(method="single")
    clustering = stored_clustering(s, spec)
    if clustering is None:
        raise UserError(
            f"no clustering {spec.clustering!r} stored; run `{cluster_command(spec.clustering, spec.grid)}` first"
        )
    arms = arms_outstretched()
    cluster = clustering.labels.get(int(pose_of(arms, spec.grid)), 0)
    train_spec = training_spec(dataclasses.replace(spec, clusters=()))
    task = Ch4FallTask(train_spec, 1, labels=clustering.labels, k=clustering.k, nthread=1)
    qpos, qvel = tilt_state(task.fm, np.random.default_rng(episode_seed(spec.eval_seed, 0)), spec.init)
    qpos[task.fm.arm_qpos_adr] = arms
    if method is None or record is None:  # B.1; a method's run is always found (`_latest_run` raises)
        policy = lambda obs: np.zeros((len(obs), ACT_DIM))  # noqa: E731 - the free fall
    else:
        files = files or default_files(s)
        folder = f"cluster_{cluster}" if method == "multi" else "train"
        name = f"{folder}/{POLICY_ARTIFACT}" if method == "multi" else POLICY_ARTIFACT
        if not files.verify(record, store_results.list_artifacts(s, record.id), [name]):
            raise UserError(f"run {record.id} stored no {name!r} artifact: its policy cannot be loaded")
        policy = load_policy(files.run_dir(record) / folder)
    task.qpos_log = []
    run_episodes(task, [(qpos, qvel, "ch4")], policy)
    first = qpos
    trajectory = np.concatenate([first[None]] + [chunk[0] for chunk in task.qpos_log], axis=0)
    # only the frames the strip shows are drawn (a 5 s fall at 200 Hz has 1000 states)
    shown = np.unique(np.linspace(0, len(trajectory) - 1, FRAMES).round().astype(int))
    strip = film_strip(render_frames(task.fm.model, trajectory[shown], width=480, height=360), n=len(shown))
    dt = task.fm.model.opt.timestep
    fig = Figure(figsize=(16, 16 * strip.shape[0] / strip.shape[1] + 0.8))
    ax = fig.add_subplot()
    ax.imshow(strip)
    ax.set_axis_off()
    source = f"run {record.id}" if record else "no policy"
    ax.set_title(
        f"Figure {figure_id}: the ballbot falling from both arms outstretched, {CAPTIONS[figure_id]} "
        f"({len(trajectory) * dt:.2f} s, {FRAMES} frames; {source})",
        fontsize=10,
    )
    fig.tight_layout()
    return fig


def _latest_run(s: Session, method: str | None, sweep: str | None) -> store_runs.RunRecord | None:
    runs = [
        r
        for r in store_runs.list_runs(s, sweep=sweep, status="done", kind="ch4_policy")
        if method is None or r.spec["spec"]["method"] == method
    ]
    ours = [r for r in runs if stored_grid(r.spec["spec"]) == Ch4PolicySpec.grid]
    if not ours:
        if method is None:
            return None
        other = f" ({len(runs)} on another pose grid)" if runs else ""
        raise UserError(
            f"no finished {method} run on the {Ch4PolicySpec.grid} pose grid stored{other}; "
            "run `ballbot-lab sweep sweeps/ch4-quick.toml`"
        )
    return max(ours, key=lambda r: r.ended_at or r.created_at)
