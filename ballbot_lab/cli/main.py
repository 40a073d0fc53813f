"""The `ballbot-lab` command line: a thin layer over the Python API, one module per command group."""

from __future__ import annotations

import sys
from collections.abc import Sequence
from typing import Any

import typer
from typer.core import TyperGroup

from ballbot_lab.cli import cluster_cmd, export_cmd, inspect_cmds, physics_cmds, render_cmd, run_cmds, tune_cmd
from ballbot_lab.cli.bench_cmds import bench_app
from ballbot_lab.cli.diagnose_cmd import diagnose

try:  # Typer 0.2x vendors Click as typer._click; older releases use Click itself
    from typer._click import exceptions as click_errors
except ImportError:  # pragma: no cover
    from click import exceptions as click_errors  # type: ignore[no-redef]


def usage_error_line(exc: click_errors.ClickException) -> str:
    """A Click usage error (bad flag value, missing argument, unknown option or command) as the one
    line every UserError is: "error: <message> (see `<command> --help`)"."""
    message = " ".join(exc.format_message().split()).rstrip(".")
    message = message[:1].lower() + message[1:]
    ctx = getattr(exc, "ctx", None)
    hint = f" (see `{ctx.command_path} --help`)" if ctx is not None else ""
    return f"error: {message}{hint}"


class OneLineErrors(TyperGroup):
    """The app's group: Click's usage errors print as one `error: ...` line with exit code 2, like
    the UserErrors of `cli.common.user_errors`, instead of Typer's boxed usage block."""

    def main(
        self,
        args: Sequence[str] | None = None,
        prog_name: str | None = None,
        complete_var: str | None = None,
        standalone_mode: bool = True,
        windows_expand_args: bool = True,
        **extra: Any,
    ) -> Any:
        kwargs = dict(extra, windows_expand_args=windows_expand_args)
        if not standalone_mode:
            return super().main(args, prog_name, complete_var, standalone_mode=False, **kwargs)
        try:
            # not standalone: Click's errors reach us instead of its own printer; Exit comes back as a code
            rv = super().main(args, prog_name, complete_var, standalone_mode=False, **kwargs)
        except click_errors.NoArgsIsHelpError as exc:
            if exc.format_message().strip():  # with Rich the help is already printed
                exc.show()
            sys.exit(exc.exit_code)
        except click_errors.ClickException as exc:
            typer.echo(usage_error_line(exc), err=True)
            sys.exit(exc.exit_code)
        except typer.Abort:
            typer.echo("Aborted!", err=True)
            sys.exit(1)
        sys.exit(rv if isinstance(rv, int) else 0)


app = typer.Typer(
    name="ballbot-lab",
    help="Reproduce and extend the experiments of a thesis on RL for humanoid ballbots.",
    cls=OneLineErrors,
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
