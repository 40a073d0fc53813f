"""The `ballbot-lab` command line: a thin layer over the Python API, one module per command group."""

from __future__ import annotations

import typer

from ballbot_lab.cli import cluster_cmd, export_cmd, inspect_cmds, physics_cmds, render_cmd, run_cmds, tune_cmd
from ballbot_lab.cli.bench_cmds import bench_app
from ballbot_lab.cli.diagnose_cmd import diagnose

app = typer.Typer(
    name="ballbot-lab",
    help="Reproduce and extend the experiments of a thesis on RL for humanoid ballbots.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)
app.command()(run_cmds.sweep)
app.command()(run_cmds.freefall)
app.command()(run_cmds.train)
app.command()(run_cmds.evaluate)
app.command()(inspect_cmds.runs)
app.command()(inspect_cmds.show)
app.command()(inspect_cmds.status)
app.command()(inspect_cmds.report)
app.command()(export_cmd.export)
app.command()(render_cmd.render)
app.command()(diagnose)
app.command()(cluster_cmd.cluster)
app.command()(physics_cmds.calibrate)
app.command()(tune_cmd.tune)
app.add_typer(inspect_cmds.db_app, name="db")
app.add_typer(bench_app, name="bench")
app.add_typer(physics_cmds.physics_app, name="physics")


def main() -> None:
    app()
