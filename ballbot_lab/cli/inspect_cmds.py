"""Commands that read the database: `runs`, `show`, `status`, `report`, `db info`, `db check`; and
`db upgrade`."""

from __future__ import annotations

import dataclasses
import json
from datetime import datetime
from pathlib import Path
from typing import Annotated

import pandas as pd
import typer

from ballbot_lab.cli.common import (
    Db,
    RunRoot,
    StaleAfter,
    TrustChanged,
    check_output,
    check_run_id,
    open_db,
    run_root_for,
    user_errors,
)
from ballbot_lab.core.errors import UserError, closest
from ballbot_lab.dispatch.plan import STALE_AFTER_S, silent_since
from ballbot_lab.experiments import EXPERIMENTS
from ballbot_lab.report.figure_registry import FIGURES_HELP, build_figure, check_figure
from ballbot_lab.report.figures import save_figure
from ballbot_lab.report.format import FORMATS, render, render_report
from ballbot_lab.report.tables import TABLES, build_table, check_table
from ballbot_lab.store import DEFAULT_URL, mask_url, normalize_url, upgrade
from ballbot_lab.store import check as check_db
from ballbot_lab.store import info as db_info_of
from ballbot_lab.store import results as store_results
from ballbot_lab.store import runs as store_runs
from ballbot_lab.store.files import RunFiles, record_trusted

STATUSES = ("queued", "running", "done", "failed", "interrupted")
db_app = typer.Typer(help="Inspect or migrate the results database.", no_args_is_help=True)


def _check_choice(flag: str, value: str | None, choices: tuple[str, ...]) -> None:
    if value is not None and value not in choices:
        raise UserError(f"{flag} {value!r}: choose one of {', '.join(choices)}{closest(value, choices)}")


@user_errors
def runs(
    sweep: Annotated[str | None, typer.Option(help="Only runs of this sweep (by name).")] = None,
    status: Annotated[str | None, typer.Option(help=f"Only runs in this status: {', '.join(STATUSES)}.")] = None,
    kind: Annotated[str | None, typer.Option(help="Only runs of this kind (freefall, ...).")] = None,
    fmt: Annotated[str, typer.Option("--format", help="table, json or csv.")] = "table",
    db: Db = DEFAULT_URL,
) -> None:
    """List stored runs: id, sweeps, kind, status, attempts, start and end, error.

    Example: ballbot-lab runs --sweep freefall --status failed --format json
    """
    _check_choice("--status", status, STATUSES)
    _check_choice("--kind", kind, tuple(EXPERIMENTS))
    _check_choice("--format", fmt, ("table", "json", "csv"))
    store = open_db(db, create=False, read_only=True)
    with store.session() as s:
        records = store_runs.list_runs(s, sweep=sweep, status=status, kind=kind)
    rows = [
        {
            "id": r.id,
            "sweep": ",".join(r.sweeps),
            "kind": r.kind,
            "status": r.status,
            "attempts": r.attempts,
            "started_at": _iso(r.started_at),
            "ended_at": _iso(r.ended_at),
            "host": r.host,
            "error": _first_line(r.error),
        }
        for r in records
    ]
    if fmt == "json":
        typer.echo(json.dumps(rows, indent=2))
        return
    frame = pd.DataFrame(
        rows, columns=["id", "sweep", "kind", "status", "attempts", "started_at", "ended_at", "host", "error"]
    )
    typer.echo(render(frame.fillna("-"), "csv" if fmt == "csv" else "table", f"{len(rows)} runs", []))


@user_errors
def show(
    run: Annotated[str, typer.Argument(help="Run id, or a unique prefix of it.")],
    db: Db = DEFAULT_URL,
) -> None:
    """Everything stored about one run: spec, status, versions, metrics, artifacts, episodes.

    Example: ballbot-lab show 3f2a
    """
    check_run_id(run)
    store = open_db(db, create=False, read_only=True)
    with store.session() as s:
        record = store_runs.resolve_run(s, run)
        metrics = store_results.get_metrics(s, record.id)
        artifacts = store_results.list_artifacts(s, record.id)
        episodes = store_results.freefall_episodes(s, [record.id]).get(record.id, [])
        history = store_runs.run_events(s, record.id)
    typer.echo(f"run {record.id}  kind {record.kind}  status {record.status}  attempts {record.attempts}")
    typer.echo(f"sweeps: {', '.join(record.sweeps) or '-'}   host: {record.host or '-'}   pid: {record.pid or '-'}")
    typer.echo(
        f"started {_iso(record.started_at) or '-'}  ended {_iso(record.ended_at) or '-'}  dir {record.run_dir or '-'}"
    )
    if record.error:
        typer.echo(f"error:\n{record.error}")
    typer.echo("spec: " + json.dumps(record.spec["spec"], indent=2, sort_keys=True))
    if record.versions:
        typer.echo("versions: " + ", ".join(f"{k} {v}" for k, v in record.versions.items()))
    for key, step, value in metrics:
        typer.echo(f"  metric {key}[{step}] = {value:.6g}")
    for a in artifacts:
        typer.echo(f"  artifact {a.name}: {a.path} ({a.size} bytes, sha256 {a.sha256[:12]})")
    for e in episodes:
        typer.echo(
            f"  episode {e.episode}: max F_z {e.max_fz:.1f} N on {e.max_fz_body} at {e.max_fz_time:.3f} s, "
            f"max ||F|| {e.max_force_norm:.1f} N, yank {e.max_joint_yank:.3g}, momentum {e.max_momentum_change:.3g}, "
            f"{e.duration:.2f} s{', on the ground' if e.on_ground else ''}"
            f"{f', FLAGGED: {e.flag_reason}' if e.flagged else ''}"
        )
    for event in history:
        typer.echo(f"  history {_iso(event.at)} {event.kind}: {event.detail}")


@user_errors
def status(
    sweep: Annotated[str | None, typer.Option(help="Only this sweep.")] = None,
    stale_after: StaleAfter = STALE_AFTER_S,
    db: Db = DEFAULT_URL,
) -> None:
    """Runs per status for each sweep, across every machine writing the database: a running run
    silent for more than --stale-after seconds is counted `stale` (its worker, job or coordinator
    stopped reporting; `sweep --retry-stale` runs it again); then what failed and what is stale.

    Example: ballbot-lab status --db postgresql+psycopg://me@dbhost/ballbot
    """
    store = open_db(db, create=False, read_only=True)
    since = silent_since(stale_after)
    with store.session() as s:
        sweeps = [w for w in store_runs.list_sweeps(s) if sweep is None or w.name == sweep]
        if sweep is not None and not sweeps:
            raise UserError(f"no sweep named {sweep!r} in {store.url}")
        total = store_runs.status_counts(s)
        failed = store_runs.list_runs(s, sweep=sweep, status="failed")
        stale = store_runs.stale_runs(s, since, sweep=sweep)
        stale_of = {w.name: len(store_runs.stale_runs(s, since, sweep=w.name)) for w in sweeps}
    columns = [*STATUSES, "stale"]

    def row(name: str, counts: dict[str, int], n_stale: int) -> dict[str, object]:
        return {
            "sweep": name,
            **{st: counts.get(st, 0) for st in STATUSES},
            "running": counts.get("running", 0) - n_stale,
            "stale": n_stale,
        }

    rows = [row(w.name, w.counts, stale_of[w.name]) for w in sweeps]
    if sweep is None:
        rows.append(row("(all runs)", total, len(stale)))
    typer.echo(render(pd.DataFrame(rows, columns=["sweep", *columns]), "table", f"Runs in {mask_url(store.url)}", []))
    for r in failed:
        typer.echo(f"failed {r.id}: {_first_line(r.error)}")
    for r in stale:
        typer.echo(
            f"stale {r.id}: on {r.host or '-'} (pid {r.pid or '-'}), attempt {r.attempts}, "
            f"last heartbeat {_iso(r.heartbeat_at)}; `ballbot-lab sweep SWEEP --retry-stale` runs it again"
        )


@user_errors
def report(
    table: Annotated[str | None, typer.Option("--table", help=f"Table: {', '.join(TABLES)}.")] = None,
    figure: Annotated[
        str | None,
        typer.Option(
            "--figure",
            help=(f"Figure: {FIGURES_HELP}."),
        ),
    ] = None,
    fmt: Annotated[str, typer.Option("--format", help=f"Table output: {', '.join(FORMATS)}.")] = "table",
    out: Annotated[
        Path | None, typer.Option("--out", help="Figure file stem (PNG and PDF); default figures/figure_<id>.")
    ] = None,
    sweep: Annotated[str | None, typer.Option(help="Only runs of this sweep.")] = None,
    paper: Annotated[
        bool, typer.Option("--paper", help="Tables: add the thesis' published values beside ours.")
    ] = False,
    physics: Annotated[
        str | None,
        typer.Option(
            "--physics",
            help="Tables 3.5-3.12 and 3.summary: the physics id "
            "(ph-...) whose runs to show; default: the default specs'.",
        ),
    ] = None,
    run_root: RunRoot = None,
    trust_changed: TrustChanged = False,
    db: Db = DEFAULT_URL,
) -> None:
    """Print a thesis table, or draw a thesis figure, computed from the database only.

    Example: ballbot-lab report --table 3.5 --paper --format latex ; ballbot-lab report --figure A.1
    """
    _check_choice("--format", fmt, FORMATS)
    if (table is None) == (figure is None):
        raise UserError("give one of --table or --figure")
    if table is not None:
        check_table(table)
    stem = out or Path("figures") / f"figure_{figure}"
    if figure is not None:
        check_figure(figure)
        # the figure's PNG and PDF: checked before the figure is built, which can take a while
        for suffix in (".png", ".pdf"):
            check_output("--out", stem.with_name(stem.name + suffix))
    # Reading only, unless a changed artifact may be used: that goes into its run's history.
    store = open_db(db, create=False, read_only=not trust_changed)
    if table is not None:
        with store.session() as s:
            result = build_table(s, table, sweep=sweep, paper=paper, physics=physics)
        typer.echo(render_report(result, fmt))
        return
    assert figure is not None  # exactly one of --table and --figure, checked above
    files = RunFiles(run_root_for(db, run_root), trust_changed=trust_changed)
    with store.session() as s:
        fig, notes = build_figure(s, figure, sweep=sweep, physics=physics, files=files)
    if files.trusted:
        with store.session() as s:
            record_trusted(s, files, f"report --figure {figure}")
    for note in notes:
        typer.echo(note, err=True)
    paths = save_figure(fig, stem)
    typer.echo("wrote " + ", ".join(str(p) for p in paths))


@db_app.command("info")
@user_errors
def db_info(db: Db = DEFAULT_URL) -> None:
    """Schema version, migration revision and row counts of the database; a SQLite file is checked
    first (PRAGMA quick_check) and a damaged one refused.

    Example: ballbot-lab db info --db results.sqlite
    """
    store = open_db(db, create=False, read_only=True)
    facts = dataclasses.asdict(db_info_of(store))
    for key, value in facts.items():
        typer.echo(f"{key}: {value}")


@db_app.command("check")
@user_errors
def db_check(db: Db = DEFAULT_URL) -> None:
    """Check the whole database file (SQLite's integrity_check and foreign_key_check): prints ok, or
    every problem found and exits with code 2. A PostgreSQL server keeps its own files consistent.

    Example: ballbot-lab db check --db results.sqlite
    """
    store = open_db(db, create=False, read_only=True)
    problems = check_db(store)
    if problems:
        for problem in problems:
            typer.echo(problem)
        raise UserError(f"database {mask_url(store.url)} is damaged: {len(problems)} problem(s) above")
    typer.echo(f"{mask_url(store.url)}: ok")


@db_app.command("upgrade")
@user_errors
def db_upgrade(run_root: RunRoot = None, db: Db = DEFAULT_URL) -> None:
    """Migrate the database to this version's schema (Alembic); a new file is created at it.
    --run-root: where its runs' folders lie (schema 5 stores them relative to it).

    Example: ballbot-lab db upgrade --db results.sqlite
    """
    from alembic.util import CommandError

    try:
        before, after = upgrade(normalize_url(db), run_root_for(db, run_root))
    except CommandError as exc:  # its alembic_version names a migration this version does not have
        raise UserError(
            f"cannot upgrade {mask_url(normalize_url(db))}: {exc}; a newer ballbot-lab (or another tool) "
            "migrated it: upgrade ballbot-lab"
        ) from None
    typer.echo(f"schema version {before} -> {after}" if before != after else f"schema version {after}: up to date")


def _iso(value: datetime | None) -> str | None:
    return value.isoformat(timespec="seconds") if value else None


def _first_line(text: str | None) -> str | None:
    if not text:
        return None
    lines = [ln for ln in text.strip().splitlines() if ln.strip()]
    return lines[-1] if lines else None
