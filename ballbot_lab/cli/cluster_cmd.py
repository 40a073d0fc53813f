"""The `cluster` command: the chapter 4 pose dataset, K-means on it, the silhouette scan."""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from typing import Annotated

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
from ballbot_lab.poses.grid import GRIDS, N_POSES
from ballbot_lab.poses.spec import PoseDatasetSpec
from ballbot_lab.report.clusters import TITLE, cluster_header, cluster_table, member_lines, scan_table
from ballbot_lab.report.format import FORMATS, render
from ballbot_lab.store import DEFAULT_URL, Store
from ballbot_lab.store import poses as store_poses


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
    grid: Annotated[
        str,
        typer.Option(
            "--grid",
            help=f"Pose grid: {', '.join(GRIDS)} (centres of 5 equal intervals per joint, or the legacy 5 values "
            "with both range ends; docs/ch4.md).",
        ),
    ] = PoseDatasetSpec.grid,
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
    _check_cluster_flags(k, scan, show, rebuild, fmt)
    if show and k is not None:
        _show(open_db(db, create=False, read_only=True), kmeans.clustering_name(k), fmt)
        return
    spec = spec_from_dict(
        "pose_dataset",
        {"grid": grid, "episodes_per_pose": episodes, "seed": dataset_seed, "poses": _parse_poses(poses)},
        where="cluster",
    )
    check_memory(spec, "cluster")
    store = open_db(db, create=True)
    built = _build(store, spec, rebuild, progress)
    with store.session() as s:
        if k is None:
            frame, notes = scan_table(kmeans.scan(s, built.dataset_id, seed=seed), built.poses, seed, spec.grid)
            typer.echo(render(frame, fmt, "Silhouette by k", notes))
            return
        record = kmeans.cluster(s, built.dataset_id, k, seed)
        rows = store_poses.pose_features(s, built.dataset_id)
    typer.echo(
        f"clustering {record.name}: k = {record.k}, seed {record.seed}, "
        f"silhouette {record.silhouette:.3f}, stored in {store.url}"
    )
    typer.echo(render(cluster_table(record, rows), fmt, TITLE.format(record.name), []))


def _check_cluster_flags(k: int | None, scan: bool, show: bool, rebuild: bool, fmt: str) -> None:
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
    if show and rebuild:
        raise UserError("--show only reads the store; drop --rebuild")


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
            f"pose dataset {built.dataset_id} ({spec.grid} grid): simulated {built.simulated} of {built.poses} poses "
            f"({built.episodes} episodes, {built.sim_steps} simulator steps) in {built.wall_s:.1f} s",
            err=True,
        )
    else:
        typer.echo(
            f"pose dataset {built.dataset_id} ({spec.grid} grid): all {built.poses} poses stored already", err=True
        )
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
        grid = kmeans.clustering_grid(s, record)
    typer.echo(cluster_header(record, len(rows), grid))
    typer.echo(render(cluster_table(record, rows), fmt, TITLE.format(record.name), []))
    typer.echo("\n".join(member_lines(record, grid)))
