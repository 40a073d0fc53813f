"""The `tune` command: an Optuna study of chapter 3 policy runs (studies/tune.py)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer
from rich.markup import escape

from ballbot_lab.cli.common import Db, RunRoot, exit_interrupted, open_db, run_root_for, user_errors
from ballbot_lab.core.errors import UserError
from ballbot_lab.dispatch.executors import ExecutorChoice, prepare
from ballbot_lab.dispatch.ray_exec import RayOptions
from ballbot_lab.report.settings import short_value
from ballbot_lab.store import DEFAULT_URL
from ballbot_lab.studies import tune as tuning


@user_errors
def tune(
    path: Annotated[
        Path,
        typer.Argument(
            help=escape(
                "Tune file (TOML): name, seeds, objective, [base] (the spec every trial starts from), [budget] "
                "total_steps, [search] (fields with ranges or choices), optional [sampler] and [pruner]."
            )
        ),
    ],
    trials: Annotated[
        int,
        typer.Option(
            "--trials", min=1, help="Finished trials the study should have (complete, pruned or failed), all calls."
        ),
    ] = 20,
    resume: Annotated[
        bool, typer.Option("--resume", help="Continue the study of this name (without it, an existing one is refused).")
    ] = False,
    jobs: Annotated[
        int,
        typer.Option(
            "--jobs",
            "-j",
            min=1,
            help="Trials at once: each batch of N is asked together, run by the executor, then told its results.",
        ),
    ] = 1,
    executor: Annotated[
        str, typer.Option("--executor", help=f"Where trials run: {', '.join(tuning.EXECUTORS)} (docs/cluster.md).")
    ] = "local",
    ray_address: Annotated[
        str | None,
        typer.Option("--ray-address", help="ray: cluster to join (auto, HOST:PORT, ray://HOST:10001)."),
    ] = None,
    cpus_per_run: Annotated[
        int, typer.Option("--cpus-per-run", min=1, help="ray: CPUs reserved per run (its simulator threads).")
    ] = 1,
    gpus_per_run: Annotated[int, typer.Option("--gpus-per-run", min=0, help="ray: GPUs reserved per run.")] = 0,
    out: Annotated[
        Path | None,
        typer.Option("--out", help="Where the best trial goes, as a sweep file. Default: ./NAME-best.toml."),
    ] = None,
    run_root: RunRoot = None,
    db: Db = DEFAULT_URL,
) -> None:
    """Search a policy's hyperparameters with Optuna (TPE sampler, median pruning on the validation
    curve): every trial is an ordinary policy run stored in --db, the study itself beside it
    (NAME.optuna.sqlite beside a SQLite file, schema ballbot_optuna on PostgreSQL). Trials run in
    batches of --jobs through the executor, then each is told its whole validation curve: pruning
    ranks a trial for the sampler, it does not stop its training. The best trial is written as a
    sweep file of one case (its runs' ids are the trial's).

    Example: ballbot-lab tune sweeps/tune-ch3.toml --trials 40 --jobs 2 --out best.toml ;
    ballbot-lab tune sweeps/tune-ch3.toml --trials 60 --resume --executor ray --ray-address auto --jobs 16
    """
    study = tuning.load_tune(path)
    if executor not in tuning.EXECUTORS:
        raise UserError(f"--executor {executor!r}: tune runs its trials with {' or '.join(tuning.EXECUTORS)}")
    if executor != "ray" and ray_address is not None:
        raise UserError(f"--ray-address is for --executor ray, not {executor}")
    choice = ExecutorChoice(
        executor, jobs, ray=RayOptions(address=ray_address, cpus_per_run=cpus_per_run, gpus_per_run=gpus_per_run)
    )
    tuning.check_study(study, db, resume=resume)
    prepare(choice)
    store = open_db(db, create=True)
    destination = out or Path(f"{study.name}-best.toml")
    typer.echo(
        f"study {study.name}: {len(study.search)} fields searched, {study.total_steps} steps per trial and seed "
        f"(seeds {', '.join(map(str, study.seeds))}), up to {trials} trials, {jobs} at a time ({executor})",
        err=True,
    )

    def show(t: tuning.TrialOutcome) -> None:
        values = " ".join(f"{k}={short_value(v)}" for k, v in t.params.items())
        if t.state == "failed":
            verdict = f"failed: {t.error}"
        else:
            verdict = f"{study.objective} {t.value:.2f} %" + (
                f", pruned at iteration {t.pruned_at}" if t.state == "pruned" else ""
            )
        typer.echo(f"trial {t.number:>3}  run {','.join(t.run_ids)}  {values}  {verdict}")

    try:
        result = tuning.run_study(
            study, store, choice, run_root_for(db, run_root), trials=trials, resume=resume, on_trial=show
        )
    except KeyboardInterrupt:
        exit_interrupted(
            f"interrupted: finished trials are told; `ballbot-lab tune {path} --resume` runs the trials in flight "
            "again (their trainings resume from their checkpoints)"
        )
        return
    if result.recovered:
        typer.echo(f"{result.recovered} trial(s) an earlier call left running were asked again", err=True)
    failed = sum(t.state == "failed" for t in result.outcomes)
    typer.echo(
        f"study {result.name} in {result.storage}: {result.finished} trials finished, {len(result.outcomes)} this call"
        + (f", {failed} failed (see `ballbot-lab runs --sweep {result.name} --status failed`)" if failed else ""),
        err=True,
    )
    if result.best is None:
        typer.echo("no trial has completed: no best spec written", err=True)
        raise typer.Exit(1)
    destination.write_text(tuning.best_toml(study, result.best))
    typer.echo(
        f"best: trial {result.best.number}, {study.objective} {result.best.value:.2f} % "
        f"(runs {', '.join(result.best.run_ids)}); wrote {destination} (ballbot-lab sweep {destination})"
    )
    if failed:
        raise typer.Exit(1)
