"""What every command shares: the --db option, opening the store, turning user errors into exit 2."""

from __future__ import annotations

import functools
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Annotated, Any

import typer

from ballbot_lab.core.errors import UserError
from ballbot_lab.store import Store, normalize_url, open_store
from ballbot_lab.store.files import default_run_root

Db = Annotated[
    str,
    typer.Option(
        "--db",
        envvar="BALLBOT_LAB_DB",
        help="Results database: any SQLAlchemy URL; a bare path means SQLite. Default: ./results.sqlite.",
    ),
]
RunRoot = Annotated[
    Path | None,
    typer.Option(
        "--run-root",
        help="Folder of the run directories (artifacts). Default: runs/ beside a SQLite file, else ./runs.",
    ),
]
TrustChanged = Annotated[
    bool,
    typer.Option(
        "--trust-changed-artifacts",
        help=(
            "Use a run's files even where one no longer has the checksum the run stored (else refused); "
            "each such use is recorded in the run's history (`ballbot-lab show`)."
        ),
    ),
]
Progress = Annotated[bool, typer.Option("--progress/--no-progress", help="Show a progress bar.")]
StaleAfter = Annotated[
    float,
    typer.Option(
        "--stale-after",
        min=1,
        help="Seconds without a heartbeat after which a running run is stale (two heartbeat intervals).",
    ),
]


def user_errors(fn: Callable[..., Any]) -> Callable[..., Any]:
    """Print a UserError as one line on stderr and exit with code 2; nothing else is caught."""

    @functools.wraps(fn)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        try:
            return fn(*args, **kwargs)
        except UserError as exc:
            typer.echo(f"error: {exc}", err=True)
            raise typer.Exit(2) from None

    return wrapper


def open_db(url: str, *, create: bool, read_only: bool = False) -> Store:
    """Open the results store: `read_only` for commands that only read (they work on a database
    this process may not write), else checked for writing (writable, not damaged); a missing
    database for a command that does not create one is a user error."""
    try:
        return open_store(normalize_url(url), create=create and not read_only, read_only=read_only)
    except UserError:
        raise
    except Exception as exc:  # a driver missing or a server unreachable: say which URL
        raise UserError(f"cannot open database {url}: {exc}") from None


def run_root_for(url: str, run_root: Path | None) -> Path:
    """Where run directories live: explicit, else beside the SQLite file, else ./runs."""
    if run_root is not None:
        return run_root.resolve()
    return default_run_root(normalize_url(url))


def exit_interrupted(message: str) -> None:
    typer.echo(message, err=True)
    sys.exit(130)
