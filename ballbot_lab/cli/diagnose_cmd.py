"""`diagnose`: one policy run's peak F_z bodies and times, action saturation, training curves and worst
test fall, as a table and figures."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from ballbot_lab.cli.common import Db, RunRoot, open_db, run_root_for, user_errors
from ballbot_lab.core.errors import UserError
from ballbot_lab.experiments import experiment
from ballbot_lab.report import diagnose as diag
from ballbot_lab.report.figures import save_figure
from ballbot_lab.report.format import FORMATS, render_report
from ballbot_lab.store import DEFAULT_URL
from ballbot_lab.store import results as store_results
from ballbot_lab.store.files import RunFiles


@user_errors
def diagnose(
    run: Annotated[str, typer.Argument(help="Id (or unique prefix) of a done policy run.")],
    test_arms: Annotated[
        str | None, typer.Option("--test-arms", help="The test configuration to diagnose (default: the first).")
    ] = None,
    out: Annotated[
        Path | None, typer.Option("--out", help="Folder for the figures (PNG and PDF); default figures/diagnose_<run>.")
    ] = None,
    fmt: Annotated[str, typer.Option("--format", help=f"Table output: {', '.join(FORMATS)}.")] = "table",
    run_root: RunRoot = None,
    db: Db = DEFAULT_URL,
) -> None:
    """Diagnose a policy run from the database and its run directory: where (which body) and when
    the peak F_z of its test falls lands against the free fall, its action saturation, action std
    and reward terms over training, and a film strip of its worst test fall (skipped, with a note,
    where offscreen rendering is unavailable). Prints the table, writes the figures.

    Example: ballbot-lab diagnose 3f2a --test-arms along --out figures/diag_3f2a
    """
    if fmt not in FORMATS:
        raise UserError(f"--format {fmt!r}: choose one of {', '.join(FORMATS)}")
    diag.check_writable_folder(out or Path("figures") / f"diagnose_{run}")
    store = open_db(db, create=False, read_only=True)
    with store.session() as s:
        inp = diag.diagnosis_input(s, run, test_arms)
    folder = out or Path("figures") / f"diagnose_{inp.record.id}"
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise UserError(f"--out {folder}: cannot create it ({err.strerror})") from None
    files = RunFiles(run_root_for(db, run_root))
    with store.session() as s:  # the replay of the worst fall loads the policy: check it first
        files.verify(inp.record, store_results.list_artifacts(s, inp.record.id), experiment("policy").replay_reads)
    run_dir = files.run_dir(inp.record)
    result = diag.diagnose(inp, run_dir)
    typer.echo(render_report(result.report, fmt))
    for name, fig in result.figures.items():
        paths = save_figure(fig, folder / name)
        typer.echo("wrote " + ", ".join(str(p) for p in paths), err=fmt == "csv")
