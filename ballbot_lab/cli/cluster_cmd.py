"""The `cluster` command: the chapter 4 pose dataset, K-means on it, the silhouette scan."""

from __future__ import annotations

import math
from collections.abc import Iterable, Iterator
from contextlib import contextmanager
from typing import Annotated

import numpy as np
import pandas as pd
import typer
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

from ballbot_lab.cli.common import Db, exit_interrupted, open_db, user_errors
from ballbot_lab.cli.common import Progress as ProgressOption
from ballbot_lab.core.errors import UserError, closest
from ballbot_lab.core.spec import check_memory
from ballbot_lab.experiments import spec_from_dict
from ballbot_lab.poses import kmeans
from ballbot_lab.poses.dataset import BuildResult, ProgressCallback, build_dataset
from ballbot_lab.poses.grid import GRID_SUFFIXES, N_POSES, get_pose, grid_values
from ballbot_lab.poses.spec import PoseDatasetSpec
from ballbot_lab.report.format import FORMATS, render
from ballbot_lab.store import DEFAULT_URL, Store
from ballbot_lab.store import poses as store_poses

_TITLE = "Clusters of {}, highest contact force first"


@user_errors
def cluster(
    k: Annotated[
        int | None,
        typer.Option(
            "--k",
            help=f"Clusters (2..{N_POSES - 1}): build or resume the pose dataset, "
            "run K-means and store the clustering as kK.",
        ),
    ] = None,
    scan: Annotated[
        bool,
        typer.Option(
            "--scan",
            help="Silhouette score for k = 2, 4, ..., 68 on the pose dataset, stored; names the best three k's.",
        ),
    ] = False,
    show: Annotated[
        bool,
        typer.Option(
            "--show",
            help="With --k: show the stored clustering kK (sizes, mean features, member poses); simulates nothing.",
        ),
    ] = False,
    rebuild: Annotated[
        bool,
        typer.Option(
            "--rebuild",
            help="Simulate the pose dataset again, discarding its stored "
            "features and the clusterings and scan made from them.",
        ),
    ] = False,
    seed: Annotated[int, typer.Option("--seed", min=0, help="Seed of K-means (random_state).")] = 0,
    dataset_seed: Annotated[
        int, typer.Option("--dataset-seed", min=0, help="Seed of the free falls of the dataset.")
    ] = 0,
    episodes: Annotated[int, typer.Option("--episodes", min=1, help="Free falls per pose (thesis: 20).")] = 20,
    poses: Annotated[
        str,
        typer.Option(
            "--poses",
            hidden=True,
            help="Only these pose ids, e.g. 0-99 or 3,7,12 (tests and quick looks); default: all 625.",
        ),
    ] = "",
    fmt: Annotated[str, typer.Option("--format", help=f"Tables as: {', '.join(FORMATS)}.")] = "table",
    progress: ProgressOption = True,
    db: Db = DEFAULT_URL,
) -> None:
    """Cluster the 625 initial arm poses by how the robot falls from them (thesis section 4.3.3).

    The pose dataset (free falls from every pose) is built once, stored chunk by chunk and resumed if interrupted.

    K-means on its standardised features (median time/body of impact, p95 of max contact force) is stored as kK.

    Example: ballbot-lab cluster --k 12
    """
    if fmt not in FORMATS:
        raise UserError(f"--format {fmt!r}: choose one of {', '.join(FORMATS)}")
    if show and k is None:
        raise UserError("--show needs --k K: which stored clustering to show")
    if k is None and not scan:
        raise UserError("give --k K (cluster into K clusters) or --scan (silhouette for k = 2, 4, ..., 68)")
    if k is not None and scan:
        raise UserError("--k and --scan do one thing each: run them as two commands")
    if k is not None and not 2 <= k <= N_POSES - 1:
        raise UserError(f"--k {k}: choose 2 <= k <= {N_POSES - 1}")
    if show and k is not None:  # --show without --k was refused above
        if rebuild:
            raise UserError("--show only reads the store; drop --rebuild")
        _show(open_db(db, create=False), kmeans.clustering_name(k), fmt)
        return

    spec = spec_from_dict(
        "pose_dataset",
        {"episodes_per_pose": episodes, "seed": dataset_seed, "poses": _parse_poses(poses)},
        where="cluster",
    )
    check_memory(spec, "cluster")
    store = open_db(db, create=True)
    built = _build(store, spec, rebuild, progress)
    if k is not None:
        with store.session() as s:
            record = kmeans.cluster(s, built.dataset_id, k, seed)
            rows = store_poses.pose_features(s, built.dataset_id)
        typer.echo(
            f"clustering {record.name}: k = {record.k}, seed {record.seed}, "
            f"silhouette {record.silhouette:.3f}, stored in {store.url}"
        )
        typer.echo(render(_cluster_table(record, rows), fmt, _TITLE.format(record.name), []))
        return
    with store.session() as s:
        result = kmeans.scan(s, built.dataset_id, seed=seed)
    frame = pd.DataFrame({"k": [r.k for r in result.rows], "silhouette": [f"{r.silhouette:.4f}" for r in result.rows]})
    notes = [
        f"best k: {', '.join(map(str, result.best))} (silhouette "
        f"{', '.join(f'{next(r.silhouette for r in result.rows if r.k == b):.3f}' for b in result.best)})"
    ]
    if result.skipped:
        notes.append(f"skipped k = {', '.join(map(str, result.skipped))}: the dataset has {built.poses} poses")
    notes.append(f"dataset {built.dataset_id}, K-means seed {seed}; stored")
    typer.echo(render(frame, fmt, "Silhouette by k", notes))


def _parse_poses(text: str) -> list[int]:
    """'0-3,7' -> [0, 1, 2, 3, 7]; '' -> [] (all poses)."""
    out: list[int] = []
    for part in filter(None, (p.strip() for p in text.split(","))):
        try:
            if "-" in part:
                lo, hi = (int(v) for v in part.split("-", 1))
                out.extend(range(lo, hi + 1))
            else:
                out.append(int(part))
        except ValueError:
            raise UserError(f"--poses {text!r}: {part!r} is not a pose id or a range like 0-99") from None
    if any(not 0 <= p < N_POSES for p in out):
        raise UserError(f"--poses {text!r}: pose ids are 0..{N_POSES - 1}")
    return sorted(set(out))


def _build(store: Store, spec: PoseDatasetSpec, rebuild: bool, progress: bool) -> BuildResult:
    try:
        with _progress_bar(progress, spec.episodes_per_pose) as on_chunk:
            built = build_dataset(store, spec, rebuild=rebuild, on_chunk=on_chunk)
    except KeyboardInterrupt:
        exit_interrupted(
            "interrupted: finished chunks of the pose dataset are stored; "
            "run the same command to resume from the missing poses"
        )
        raise
    if built.simulated:
        typer.echo(
            f"pose dataset {built.dataset_id}: simulated {built.simulated} of {built.poses} poses "
            f"({built.episodes} episodes, {built.sim_steps} simulator steps) in {built.wall_s:.1f} s",
            err=True,
        )
    else:
        typer.echo(f"pose dataset {built.dataset_id}: all {built.poses} poses stored already", err=True)
    return built


@contextmanager
def _progress_bar(enabled: bool, episodes: int) -> Iterator[ProgressCallback | None]:
    if not enabled:
        yield None
        return
    bar = Progress(
        TextColumn("[bold]pose dataset"),
        BarColumn(),
        MofNCompleteColumn(),
        TextColumn("poses"),
        TimeElapsedColumn(),
        TextColumn("ETA"),
        TimeRemainingColumn(),
        console=Console(stderr=True),
    )
    task = bar.add_task("poses", total=None)

    def on_chunk(stored: int, total: int) -> None:
        bar.update(task, completed=stored, total=total)

    with bar:
        yield on_chunk


def _cluster_table(record: store_poses.ClusteringRecord, rows: list[store_poses.PoseFeatureRow]) -> pd.DataFrame:
    """One row per cluster: size and mean features, the clusters by decreasing mean force."""
    by_pose = {r.pose_id: r for r in rows}
    out = []
    for label in range(record.k):
        members = [by_pose[p] for p, lab in record.labels.items() if lab == label and p in by_pose]
        out.append(
            {
                "cluster": label,
                "poses": len(members),
                "time of impact (median, s)": _mean(r.time_median for r in members),
                "body of impact (median id)": _mean(r.body_median for r in members),
                "max F_z p95 (N)": _mean(r.force_p95 for r in members),
                "max F_z mean (N)": _mean(r.force_mean for r in members),
            }
        )
    frame = pd.DataFrame(out)
    frame = frame.sort_values("max F_z p95 (N)", ascending=False, kind="stable")
    return frame.assign(
        **{
            "time of impact (median, s)": frame["time of impact (median, s)"].map("{:.3f}".format),
            "body of impact (median id)": frame["body of impact (median id)"].map("{:.1f}".format),
            "max F_z p95 (N)": frame["max F_z p95 (N)"].map("{:.0f}".format),
            "max F_z mean (N)": frame["max F_z mean (N)"].map("{:.0f}".format),
        }
    )


def _show(store: Store, name: str, fmt: str) -> None:
    with store.session() as s:
        record = store_poses.get_clustering(s, name)
        if record is None:
            names = [c.name for c in store_poses.list_clusterings(s)]
            stored = f"; stored: {', '.join(names)}" if names else ""
            raise UserError(
                f"no clustering {name} in {store.url}{closest(name, names)}{stored}; "
                f"make it with `ballbot-lab cluster --k {name[1:]}`"
            )
        rows = store_poses.pose_features(s, record.dataset_id)
    typer.echo(
        f"clustering {record.name}: k = {record.k}, seed {record.seed}, silhouette {record.silhouette:.3f}, "
        f"dataset {record.dataset_id} ({len(rows)} poses), made {record.created_at:%Y-%m-%d %H:%M} UTC"
    )
    typer.echo(render(_cluster_table(record, rows), fmt, _TITLE.format(record.name), []))
    values = np.degrees(grid_values())
    typer.echo("Members as id[abcd]: grid index a..d of " + ", ".join(GRID_SUFFIXES) + "; grid values in degrees:")
    for j, joint in enumerate(GRID_SUFFIXES):
        typer.echo(f"  {joint}: " + "  ".join(f"{i}={v:.0f}" for i, v in enumerate(values[j])))
    for label in range(record.k):
        members = sorted(p for p, lab in record.labels.items() if lab == label)
        compact = " ".join(f"{p}[{''.join(map(str, get_pose(p).indices))}]" for p in members)
        typer.echo(f"cluster {label} ({len(members)} poses): {compact}")


def _mean(values: Iterable[float]) -> float:
    xs = [float(v) for v in values]
    return float(np.mean(xs)) if xs else math.nan
