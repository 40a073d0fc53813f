"""Commands about the physics every result stands on: `physics convergence` and `calibrate`."""

from __future__ import annotations

from collections.abc import Callable
from contextlib import nullcontext
from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

from ballbot_lab.cli.common import (
    Db,
    RunRoot,
    check_output,
    check_run_root,
    exit_interrupted,
    in_range,
    open_db,
    user_errors,
)
from ballbot_lab.cli.common import Progress as ProgressOption
from ballbot_lab.core.errors import UserError, closest
from ballbot_lab.core.spec import MAX_RATE_HZ, MIN_RATE_HZ
from ballbot_lab.dispatch.local import run_tasks
from ballbot_lab.dispatch.plan import tasks_to_run
from ballbot_lab.falls import calibrate as cal
from ballbot_lab.humanoid import calibration_file
from ballbot_lab.humanoid.spec import ARM_CONFIGURATIONS, FallInit, PhysicsSpec
from ballbot_lab.report.figures import save_figure
from ballbot_lab.report.format import FORMATS, render
from ballbot_lab.report.tables import calibration_table
from ballbot_lab.store import DEFAULT_URL
from ballbot_lab.store.calibrations import save_calibration
from ballbot_lab.studies import convergence

physics_app = typer.Typer(help="Studies of the simulated physics (timestep, contact softness).", no_args_is_help=True)


def _floats(text: str, flag: str) -> list[float]:
    try:
        values = [float(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise UserError(f"{flag} {text!r}: give comma-separated numbers, e.g. 100,200,400") from None
    if not values or any(not 0 < v < 1e6 for v in values):
        raise UserError(f"{flag} {text!r}: give positive numbers")
    return values


@physics_app.command("convergence")
@user_errors
def physics_convergence(
    arms: Annotated[str, typer.Option(help="Arm configuration: along, left_bent, right_bent, both_bent.")] = "along",
    falls: Annotated[int, typer.Option(help=f"Free falls per cell (the claim needs >= {convergence.MIN_FALLS}).")] = 30,
    rates: Annotated[str, typer.Option(help="Physics rates, Hz, comma-separated.")] = ",".join(
        f"{r:g}" for r in convergence.RATES_HZ
    ),
    timeconsts: Annotated[
        str | None,
        typer.Option(
            help="Contact time constants, s, comma-separated. Default: "
            "0.02 (MuJoCo's), 0.01 and the shipped calibration's."
        ),
    ] = None,
    fmt: Annotated[str, typer.Option("--format", help=f"Table output: {', '.join(FORMATS)}.")] = "table",
    out: Annotated[
        Path | None,
        typer.Option("--out", help="Figure file stem (PNG and PDF); default figures/physics_convergence_<arms>."),
    ] = None,
    jobs: Annotated[int, typer.Option("--jobs", "-j", min=1, help="Runs at once.")] = 1,
    run_root: RunRoot = None,
    progress: ProgressOption = True,
    db: Db = DEFAULT_URL,
) -> None:
    """Peak F_z of the same seeded free falls against the physics timestep and the contact time
    constant: a table (change of mean and p95 on halving the timestep) and a figure. The falls are
    free-fall runs of the sweep physics-convergence-ARMS; stored cells are not simulated again.

    Example: ballbot-lab physics convergence --arms along
    """
    if arms not in ARM_CONFIGURATIONS:
        raise UserError(
            f"--arms {arms!r}: choose one of {', '.join(ARM_CONFIGURATIONS)}{closest(arms, ARM_CONFIGURATIONS)}"
        )
    if fmt not in FORMATS:
        raise UserError(f"--format {fmt!r}: choose one of {', '.join(FORMATS)}")
    if falls < 1:
        raise UserError(f"--falls must be at least 1, got {falls}")
    shipped = calibration_file.shipped().physics["contact_timeconst"]
    tcs = (
        _floats(timeconsts, "--timeconsts")
        if timeconsts
        else sorted({*convergence.TIMECONSTS_S, shipped}, reverse=True)
    )
    plan, skipped = convergence.convergence_sweep(arms, falls, _floats(rates, "--rates"), tcs)
    stem = out or Path("figures") / f"physics_convergence_{arms}"
    for suffix in (".png", ".pdf"):  # before the falls are simulated
        check_output("--out", stem.with_name(stem.name + suffix))
    root = check_run_root(db, run_root)
    store = open_db(db, create=True)
    tasks = tasks_to_run(store, plan, run_root=root)
    typer.echo(f"{plan.name}: {len(plan.runs)} cells, {len(plan.runs) - len(tasks)} already stored", err=True)
    try:
        outcome = run_tasks(store, tasks, root, jobs=jobs, progress=progress, label=plan.name)
    except KeyboardInterrupt:
        exit_interrupted("interrupted: finished cells are stored; the same command finishes the rest")
        return
    with store.session() as s:
        results = convergence.convergence_results(s, arms)
    title, frame, notes = convergence.convergence_table(results, arms, skipped)
    typer.echo(render(frame, fmt, title, notes))
    paths = save_figure(convergence.convergence_figure(results, arms), stem)
    typer.echo("wrote " + ", ".join(str(p) for p in paths), err=True)
    if outcome.failed:
        raise typer.Exit(1)


@user_errors
def calibrate(
    to: Annotated[
        str, typer.Option("--to", help=f"What to fit: {', '.join(cal.TARGETS)} (the Free Fall rows of Tables 3.5-3.8).")
    ] = "thesis",
    fit: Annotated[
        str, typer.Option(help=f"Parameters to fit, comma-separated: {', '.join(cal.PARAMETER_NAMES)}.")
    ] = ",".join(cal.PARAMETER_NAMES),
    trials: Annotated[int, typer.Option(min=1, max=100_000, help="Optuna trials.")] = 150,
    falls: Annotated[int, typer.Option(min=1, max=10_000, help="Falls per configuration in each trial.")] = 20,
    final_falls: Annotated[
        int,
        typer.Option(
            "--final-falls", min=1, max=100_000, help="Falls per configuration measuring the best parameters."
        ),
    ] = 100,
    hz: Annotated[
        float,
        typer.Option("--hz", callback=in_range(MIN_RATE_HZ, MAX_RATE_HZ, " Hz"), help="Physics rate of the falls, Hz."),
    ] = PhysicsSpec().hz,
    seed: Annotated[int, typer.Option(min=0, help="Seed of the falls and of the sampler.")] = 0,
    name: Annotated[str, typer.Option(help="Name of the stored calibration.")] = "thesis",
    out: Annotated[
        Path | None,
        typer.Option(
            "--out",
            help="Calibration file to write (default: the one the package ships, which the default specs read).",
        ),
    ] = None,
    write: Annotated[bool, typer.Option("--write/--no-write", help="Write the calibration file.")] = True,
    progress: ProgressOption = True,
    db: Db = DEFAULT_URL,
) -> None:
    """Fit the model's unknowns (contact softness, fall start) to the thesis' Free Fall rows; store the
    fit (parameters, objective, every cell's residual, code version) and write the calibration file
    the default specs use. `report --table calibration` prints it.

    Example: ballbot-lab calibrate --to thesis
    """
    if to not in cal.TARGETS:
        raise UserError(f"--to {to!r}: choose one of {', '.join(cal.TARGETS)}{closest(to, cal.TARGETS)}")
    names = [n.strip() for n in fit.split(",") if n.strip()]
    for n in names:
        if n not in cal.PARAMETER_NAMES:
            raise UserError(
                f"--fit {n!r}: choose from {', '.join(cal.PARAMETER_NAMES)}{closest(n, cal.PARAMETER_NAMES)}"
            )
    if not name.strip() or len(name) > 100:
        raise UserError("--name must be 1 to 100 characters")
    physics = PhysicsSpec(hz=hz)
    physics.validate("--hz")
    target = out or calibration_file.shipped_path()
    if write and not target.parent.is_dir():
        raise UserError(f"--out {target}: folder {target.parent} does not exist")
    if write:  # before the trials, which take minutes
        check_output("--out", target)
    store = open_db(db, create=True)
    bar = _bar(progress, trials)
    try:
        with bar if bar else nullcontext():
            result = cal.calibrate(
                cal.thesis_cells(),
                physics=physics,
                init=FallInit(),
                fit=names,
                trials=trials,
                falls=falls,
                final_falls=final_falls,
                seed=seed,
                on_trial=_on_trial(bar, f"calibrate --to {to}", trials),
            )
    except KeyboardInterrupt:
        exit_interrupted("interrupted: nothing was stored")
        return
    settings = {"fit": names, "trials": trials, "falls": falls, "final_falls": final_falls, "hz": hz, "seed": seed}
    with store.session() as s:
        save_calibration(s, cal.calibration_record(result, name=name, target=to, settings=settings))
    if write:
        target.write_text(cal.calibration_text(result, name=name, target=to, settings=settings))
        typer.echo(f"wrote {target}", err=True)
    with store.session() as s:
        report = calibration_table(s, name=name)
    typer.echo(render(report.frame, "table", report.title, report.notes))


def _on_trial(bar: Progress | None, label: str, trials: int) -> Callable[[int, float, float], None] | None:
    """The calibration's per-trial callback, moving a new task of `bar` (none without a bar)."""
    if bar is None:
        return None
    task = bar.add_task(label, total=trials, best=float("nan"))
    return lambda i, value, best: bar.update(task, completed=i + 1, best=best)


def _bar(enabled: bool, total: int) -> Progress | None:
    if not enabled:
        return None
    return Progress(
        TextColumn("[bold]{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TextColumn("best objective {task.fields[best]:.4f}"),
        TimeElapsedColumn(),
        TextColumn("ETA"),
        TimeRemainingColumn(),
        console=Console(stderr=True),
    )
