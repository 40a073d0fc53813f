"""Commands that execute runs: `sweep` and `freefall`."""

from __future__ import annotations

import json
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Annotated, Any

import typer
from rich.console import Console
from rich.markup import escape
from rich.progress import BarColumn, MofNCompleteColumn, TextColumn, TimeElapsedColumn, TimeRemainingColumn
from rich.progress import Progress as ProgressBar

from ballbot_lab.cli.common import (
    Db,
    Device,
    Engine,
    Progress,
    RunRoot,
    StaleAfter,
    TrustChanged,
    check_run_id,
    check_run_root,
    exit_interrupted,
    open_db,
    run_root_for,
    user_errors,
)
from ballbot_lab.cli.sweep_options import (
    AllowLargeOption,
    CpusPerRunOption,
    ExecutorOption,
    ForceOption,
    GpusPerRunOption,
    JobsOption,
    MaxRetriesOption,
    RayAddressOption,
    RetryFailedOption,
    RetryStaleOption,
    SlurmArrayParallelismOption,
    SlurmPartitionOption,
    SlurmTimeOption,
    WaitOption,
)
from ballbot_lab.core.errors import UserError
from ballbot_lab.core.spec import check_memory, flat_fields, spec_to_dict
from ballbot_lab.dispatch.executors import EXECUTORS, ExecutorChoice, prepare
from ballbot_lab.dispatch.executors import run as run_executor
from ballbot_lab.dispatch.plan import STALE_AFTER_S, preview, tasks_to_run
from ballbot_lab.dispatch.ray_exec import RayOptions
from ballbot_lab.dispatch.single import reevaluate, run_one
from ballbot_lab.dispatch.slurm_exec import SlurmOptions
from ballbot_lab.engines.base import require
from ballbot_lab.experiments import experiment, spec_from_dict
from ballbot_lab.report.format import FORMATS, render
from ballbot_lab.report.tables import freefall_table
from ballbot_lab.store import DEFAULT_URL, mask_url, normalize_url, open_store
from ballbot_lab.store import results as store_results
from ballbot_lab.store import runs as store_runs
from ballbot_lab.sweep import ProgressCallback, load_spec_file, load_sweep

"""Longest Slurm time limit accepted, minutes (a year; clusters cap it far lower)."""


@user_errors
def sweep(
    # escape(): Typer renders help as Rich markup, where "[grid]" would be a style tag and vanish
    path: Annotated[Path, typer.Argument(help=escape("Sweep file (TOML): [grid], [[cases]], seeds, [base]."))],
    dry_run: Annotated[
        bool, typer.Option("--dry-run", help="List the expanded runs and their stored status; run nothing.")
    ] = False,
    jobs: JobsOption = None,
    retry_failed: RetryFailedOption = False,
    retry_stale: RetryStaleOption = False,
    stale_after: StaleAfter = STALE_AFTER_S,
    force: ForceOption = False,
    executor: ExecutorOption = "local",
    ray_address: RayAddressOption = None,
    cpus_per_run: CpusPerRunOption = 1,
    gpus_per_run: GpusPerRunOption = 0,
    max_retries: MaxRetriesOption = 2,
    slurm_partition: SlurmPartitionOption = None,
    slurm_time: SlurmTimeOption = 240.0,
    slurm_array_parallelism: SlurmArrayParallelismOption = 16,
    wait: WaitOption = True,
    allow_large: AllowLargeOption = False,
    engine: Engine = None,
    device: Device = None,
    run_root: RunRoot = None,
    progress: Progress = True,
    db: Db = DEFAULT_URL,
) -> None:
    """Expand a sweep file into runs and execute those not done yet; finished runs are never re-run.

    Example: ballbot-lab sweep sweeps/freefall.toml --jobs 2 ;
    ballbot-lab sweep sweeps/ch3.toml --executor ray --ray-address auto --db postgresql+psycopg://me@dbhost/ballbot
    """
    # where the runs execute on this machine, each must fit its memory (Ray and Slurm nodes may have more)
    here = executor in ("local", "slurm-local") or (executor == "ray" and ray_address is None)
    with _expansion_bar(progress) as on_progress:
        plan = load_sweep(path, allow_large=allow_large, check_memory=here, on_progress=on_progress, engine=engine)
    for note in plan.notes:
        typer.echo(f"warning: {note}", err=True)
    _check_engines(run.spec for run in plan.runs)
    choice = _executor_choice(
        executor,
        jobs,
        ray_address,
        cpus_per_run,
        gpus_per_run,
        max_retries,
        slurm_partition,
        slurm_time,
        slurm_array_parallelism,
        wait,
    )
    if dry_run:
        _print_dry_run(plan, db)
        return
    root = check_run_root(db, run_root)
    prepare(choice)
    _check_inputs(db, plan)  # before the database is created: a refused sweep leaves nothing behind
    store = open_db(db, create=True)
    if executor == "slurm" and store.engine.dialect.name == "sqlite":
        typer.echo(
            "warning: Slurm jobs write the database themselves, from their nodes; SQLite on a shared "
            "filesystem is not safe for that: use PostgreSQL (docs/cluster.md)",
            err=True,
        )
    tasks = tasks_to_run(
        store,
        plan,
        retry_failed=retry_failed,
        force=force,
        retry_stale=retry_stale,
        stale_after_s=stale_after,
        run_root=root,
    )
    already = len(plan.runs) - len(tasks)
    typer.echo(
        f"sweep {plan.name}: {len(plan.runs)} runs, {already} already stored, {len(tasks)} to run"
        + (f" ({executor})" if executor != "local" else ""),
        err=True,
    )
    try:
        out = run_executor(choice, store, tasks, root, progress=progress, label=plan.name)
    except KeyboardInterrupt:
        exit_interrupted(f"interrupted: finished runs are stored; rerun `ballbot-lab sweep {path}` to finish the rest")
        return
    if executor == "slurm" and not wait:
        typer.echo(f"submitted; follow with `ballbot-lab status --sweep {plan.name}`", err=True)
        return
    typer.echo(f"done {out.done}, failed {out.failed}, skipped (claimed elsewhere) {out.skipped}", err=True)
    if out.failed:
        typer.echo(f"see `ballbot-lab runs --sweep {plan.name} --status failed`; rerun with --retry-failed", err=True)
        raise typer.Exit(1)


def _print_dry_run(plan: Any, db: str) -> None:
    """The expanded runs, their stored status (none stored: "new") and, for trained ones, their budget."""
    store = open_db(db, create=False, read_only=True) if _exists(db) else None
    rows = preview(store, plan) if store else None
    typer.echo(f"sweep {plan.name}: {len(plan.runs)} runs ({plan.kind})")
    for i, r in enumerate(plan.runs):
        status = rows[i].status if rows else "new"
        method = getattr(r.spec, "method", None)
        label = f"{method}  " if method else ""
        budget = ""
        if experiment(r.spec.kind).trains(r.spec):
            p = r.spec.ppo
            steps = p.num_envs * p.horizon * p.iterations
            budget = f"  [{p.num_envs} envs x {p.horizon} steps x {p.iterations} it = {steps:.3g} steps]"
        typer.echo(f"  {r.id}  {status:<11}  {label}{_summary(r.spec, r.factors)}{budget}")


@user_errors
def freefall(
    arms: Annotated[str, typer.Option(help="Arm configuration: along, left_bent, right_bent, both_bent.")] = "along",
    episodes: Annotated[int, typer.Option(help="Number of falls.")] = 10,
    seed: Annotated[int, typer.Option(help="Seed of the fall initiation.")] = 0,
    physics_hz: Annotated[
        float | None,
        typer.Option("--physics-hz", help="Physics rate, Hz (default: the specs' converged rate, docs/fall.md)."),
    ] = None,
    count_ball: Annotated[
        bool, typer.Option("--count-ball/--no-count-ball", help="Count the ball's floor contact in the metrics.")
    ] = False,
    fmt: Annotated[str, typer.Option("--format", help=f"Output: {', '.join(FORMATS)}.")] = "table",
    run_root: RunRoot = None,
    db: Db = DEFAULT_URL,
) -> None:
    """Run one free-fall job (no policy) and store it; the same settings again reuse the stored run.

    Example: ballbot-lab freefall --arms along --episodes 10
    """
    if fmt not in FORMATS:
        raise UserError(f"--format {fmt!r}: choose one of {', '.join(FORMATS)}")
    fields: dict[str, Any] = {"arms": arms, "episodes": episodes, "seed": seed, "count_ball": count_ball}
    if physics_hz is not None:
        fields["physics"] = {"hz": physics_hz}
    spec = spec_from_dict("freefall", fields, where="freefall")
    check_memory(spec, "freefall")
    root = check_run_root(db, run_root)
    store = open_db(db, create=True)
    try:
        record = run_one(store, spec, root)
    except KeyboardInterrupt:
        exit_interrupted("interrupted: the run is marked interrupted; run the same command to redo it")
        return
    if record.status != "done":
        raise typer.Exit(_fail(record))
    rid = record.id
    with store.session() as s:
        episodes_rows = store_results.freefall_episodes(s, [rid])[rid]
    typer.echo(f"run {rid}: {len(episodes_rows)} episodes stored in {store.url}")
    for e in episodes_rows:
        typer.echo(
            f"  episode {e.episode}: max F_z {e.max_fz:8.1f} N on {e.max_fz_body} at {e.max_fz_time:.3f} s"
            f"{f'  FLAGGED: {e.flag_reason}' if e.flagged else ''}"
        )
    with store.session() as s:
        report = freefall_table(s)
    mine = report.frame[report.frame["Arms"] == arms]
    typer.echo(render(mine, fmt, f"All stored free falls, arms {arms}", report.notes[:1]))


@user_errors
def train(
    path: Annotated[
        Path,
        typer.Argument(
            help=escape(
                "A run's spec (TOML): a policy run (arms, controller, [sim], [reward], [ppo], [eval]) or, with "
                'kind = "balance", a balancing run (paradigm, controller, ...).'
            )
        ),
    ],
    engine: Engine = None,
    device: Device = None,
    run_root: RunRoot = None,
    db: Db = DEFAULT_URL,
) -> None:
    """Train one chapter 3 policy (PPO, or the scripted reflex) or one chapter 5 balancing
    controller (PPO, or the LQR) and evaluate it; stored as one run.

    Example: ballbot-lab train my_policy.toml   (then: ballbot-lab evaluate RUN_ID)
    """
    spec = load_spec_file(path, ("policy", "balance"), engine=engine)
    _check_engines([spec])
    root = check_run_root(db, run_root)
    store = open_db(db, create=True)

    def announce(rid: str, status: str) -> None:
        if status == "done":
            typer.echo(f"run {rid} is already stored (done); `ballbot-lab evaluate {rid}` evaluates it again", err=True)
        else:
            typer.echo(f"run {rid}: {experiment(spec.kind).describe(spec)}", err=True)

    try:
        record = run_one(store, spec, root, on_start=announce)
    except KeyboardInterrupt:
        exit_interrupted("interrupted: the run is marked interrupted; the same command resumes its training")
        return
    if record.status != "done":
        raise typer.Exit(_fail(record))
    with store.session() as s:
        typer.echo(_evaluation_summary(record.id, store_results.get_metrics(s, record.id)))


@user_errors
def evaluate(
    run: Annotated[str, typer.Argument(help="Id (or unique prefix) of a policy run.")],
    episodes: Annotated[
        int | None, typer.Option(min=1, help="Test episodes per configuration (default: the run's spec).")
    ] = None,
    test_arms: Annotated[
        list[str] | None, typer.Option("--test-arms", help="Test configuration (repeatable; default: the run's).")
    ] = None,
    run_root: RunRoot = None,
    trust_changed: TrustChanged = False,
    db: Db = DEFAULT_URL,
) -> None:
    """Evaluate a stored policy or balancing run again: a policy run's policy and the free fall on the
    same seeded test falls, a balancing run's controller on its seeded test episodes; the run's
    evaluation rows and files are replaced, its training curves kept. The run's folder must lie under
    the run root, and its policy must still have the checksum the run stored.

    Example: ballbot-lab evaluate 3f2a --episodes 20
    """
    check_run_id(run)
    store = open_db(db, create=False)
    rid, metrics = reevaluate(
        store,
        run,
        run_root_for(db, run_root),
        episodes=episodes,
        test_arms=test_arms or (),
        trust_changed=trust_changed,
    )
    typer.echo(_evaluation_summary(rid, metrics))


def _evaluation_summary(rid: str, metrics: list[tuple[str, int, float]]) -> str:
    lines = [f"run {rid}:"]
    balance = {key: value for key, step, value in metrics if key.startswith("eval/") and key.count("/") == 1}
    if "eval/balanced_s" in balance:
        for name, unit in (
            ("balanced_s", "s"),
            ("survived", ""),
            ("fell", ""),
            ("saturated", ""),
            ("first_10deg_s", "s"),
            ("max_tilt_deg", "deg"),
            ("rms_tilt_deg", "deg"),
            ("drift_m", "m"),
            ("speed_mps", "m/s"),
            ("smoothness", ""),
        ):
            if f"eval/{name}" in balance:
                lines.append(f"  {name:<14} {balance[f'eval/{name}']:9.3f} {unit}")
        return "\n".join(lines)
    for key, _, value in metrics:
        parts = key.split("/")
        if len(parts) == 3 and parts[0] in ("eval", "free") and parts[2] in ("mean_max_fz", "p95_max_fz"):
            lines.append(f"  {parts[0]:<4} {parts[1]:<10} {parts[2]:<11} {value:9.1f} N")
        elif len(parts) == 3 and parts[0] == "reduction" and parts[2] in ("mean_max_fz", "p95_max_fz"):
            lines.append(f"  P    {parts[1]:<10} {parts[2]:<11} {value:8.2f} %")
    return "\n".join(lines)


@contextmanager
def _expansion_bar(enabled: bool) -> Iterator[ProgressCallback | None]:
    """A progress bar (stderr, on a terminal) for a sweep's expansion of more than 1000 runs."""
    console = Console(stderr=True)
    if not enabled or not console.is_terminal:
        yield None
        return
    bars: list[tuple[ProgressBar, Any]] = []

    def on_progress(done: int, total: int) -> None:
        if not bars and total < 1000:
            return
        if not bars:
            bar = ProgressBar(
                TextColumn("[bold]expanding"),
                BarColumn(),
                MofNCompleteColumn(),
                TextColumn("runs"),
                TimeElapsedColumn(),
                TextColumn("ETA"),
                TimeRemainingColumn(),
                console=console,
                transient=True,
            )
            bar.start()
            bars.append((bar, bar.add_task("runs", total=total)))
        bar, task = bars[0]
        bar.update(task, completed=done)

    try:
        yield on_progress
    finally:
        for bar, _ in bars:
            bar.stop()


def _executor_choice(
    name: str,
    jobs: int | None,
    ray_address: str | None,
    cpus_per_run: int,
    gpus_per_run: int,
    max_retries: int,
    slurm_partition: str | None,
    slurm_time: float,
    array_parallelism: int,
    wait: bool,
) -> ExecutorChoice:
    """The sweep's executor options, checked against the executor they belong to."""
    if name not in EXECUTORS:
        prepare(ExecutorChoice(name))  # raises the UserError naming the valid executors
    if ray_address is not None and name != "ray":
        raise UserError(f"--ray-address is for --executor ray, not {name}")
    if slurm_partition is not None and name != "slurm":
        raise UserError(f"--slurm-partition is for --executor slurm, not {name}")
    if jobs is not None and name in ("slurm", "slurm-local"):
        raise UserError(f"--jobs is for the local and ray executors; {name} runs --slurm-array-parallelism at once")
    return ExecutorChoice(
        name,
        jobs,
        ray=RayOptions(
            address=ray_address, cpus_per_run=cpus_per_run, gpus_per_run=gpus_per_run, max_retries=max_retries
        ),
        slurm=SlurmOptions(
            partition=slurm_partition,
            time_min=slurm_time,
            array_parallelism=array_parallelism,
            cpus_per_run=cpus_per_run,
            gpus_per_run=gpus_per_run,
            max_retries=max_retries,
            wait=wait,
        ),
    )


def _check_inputs(db: str, plan) -> None:
    """What a sweep's runs read from the database (`Experiment.inputs`) must be there before any of
    them starts, and before a database that does not exist yet is created (an empty one, in memory,
    stands in for it)."""
    inputs = experiment(plan.kind).inputs
    if inputs is None:
        return
    specs = [r.spec for r in plan.runs]
    if _exists(db):
        # A server database may still be empty: initialising it leaves no file behind.
        sqlite = normalize_url(db).startswith("sqlite:")
        with open_db(db, create=not sqlite, read_only=sqlite) as store, store.session() as s:
            problems = inputs(s, specs)
    else:
        with open_store("sqlite:///:memory:") as empty, empty.session() as s:
            problems = inputs(s, specs)
    if problems:
        raise UserError(f"sweep {plan.name} cannot start on {mask_url(normalize_url(db))}: " + "; ".join(problems))


def _check_engines(specs: Any) -> None:
    """Refuse (exit 2) runs whose `sim.engine` is not installed here, before anything is stored."""
    for engine in sorted({spec.sim.engine for spec in specs if hasattr(spec, "sim")}):
        require(engine)


def _fail(record: store_runs.RunRecord) -> int:
    typer.echo(f"run {record.id} {record.status}: {record.error}", err=True)
    return 1


def _summary(spec: object, factors: tuple[str, ...] = ()) -> str:
    """The fields, dotted, that tell the runs apart: those the sweep's grid or case sets
    (`factors`, also where they equal the defaults), those that differ from the kind's defaults,
    and arms and seed."""
    ours, defaults = (
        # every field as JSON has it, those at a legacy value too (the canonical JSON leaves them out)
        flat_fields(json.loads(json.dumps(spec_to_dict(spec)))),
        flat_fields(json.loads(json.dumps(spec_to_dict(type(spec)())))),
    )

    def shown(key: str, value: Any) -> bool:
        set_here = any(key == f or key.startswith(f + ".") for f in factors)
        return set_here or defaults.get(key) != value or key in ("arms", "seed")

    return " ".join(f"{k}={v}" for k, v in ours.items() if shown(k, v))


def _exists(db: str) -> bool:
    url = normalize_url(db)
    return not url.startswith("sqlite:///") or Path(url.removeprefix("sqlite:///")).exists()
