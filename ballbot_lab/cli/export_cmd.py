"""The `export` command: every stored measurement as one tidy CSV or Parquet table."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from ballbot_lab.cli.common import Db, open_db, user_errors
from ballbot_lab.experiments import EXPERIMENTS
from ballbot_lab.report.export import DEFAULT_PARQUET, EXPORT_FORMATS, check_export, export_frame, to_csv, write_export
from ballbot_lab.store import DEFAULT_URL


@user_errors
def export(
    fmt: Annotated[
        str, typer.Option("--format", help=f"{' or '.join(EXPORT_FORMATS)} (Parquet needs pyarrow).")
    ] = "csv",
    out: Annotated[
        Path | None,
        typer.Option("--out", help=f"File to write. Default: CSV to standard output, Parquet to {DEFAULT_PARQUET}."),
    ] = None,
    sweep: Annotated[str | None, typer.Option(help="Only runs of this sweep (by name).")] = None,
    kind: Annotated[str | None, typer.Option(help=f"Only runs of this kind: {', '.join(EXPERIMENTS)}.")] = None,
    db: Db = DEFAULT_URL,
) -> None:
    """Every finished run's measurements as one tidy table: one row per (run, metric key, step),
    with the run's factors (method, arms, seed, rates, physics id, engine, times in UTC) and the
    key's unit. Keys, units and steps: docs/metrics.md.

    Example: ballbot-lab export --format parquet --sweep quickstart --out quickstart.parquet
    """
    check_export(fmt, kind)
    store = open_db(db, create=False)
    with store.session() as s:
        frame = export_frame(s, sweep=sweep, kind=kind)
    if fmt == "csv" and out is None:
        typer.echo(to_csv(frame), nl=False)
        return
    path = write_export(frame, fmt, out or DEFAULT_PARQUET)
    typer.echo(f"wrote {path}: {len(frame)} rows of {frame['run'].nunique()} runs")
