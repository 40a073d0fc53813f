"""What every command shares: the --db option, opening the store, turning user errors into exit 2."""

from __future__ import annotations

import functools
import math
import os
import sys
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Annotated, Any

import typer

from ballbot_lab.core.errors import UserError
from ballbot_lab.core.spec import ENGINES, MEMORY_SHARE, physical_memory, robots_bytes
from ballbot_lab.dispatch.plan import stale_after_problem
from ballbot_lab.engines.base import DEVICE_ENV, check_device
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


def _engine_choice(value: str | None) -> str | None:
    if value is not None and value not in ENGINES:
        raise typer.BadParameter(f"{value!r}: choose {' or '.join(ENGINES)}")
    return value


def _device_choice(value: str | None) -> str | None:
    if value is not None:
        try:
            check_device(value)
        except UserError as exc:
            raise typer.BadParameter(str(exc)) from None
        os.environ[DEVICE_ENV] = value  # read by the warp engine, here and in the workers started after
    return value


Engine = Annotated[
    str | None,
    typer.Option(
        "--engine",
        callback=_engine_choice,
        help=(
            "What steps the physics of every run: mujoco (C MuJoCo, float64, the reference) or warp "
            "(MuJoCo Warp, float32; pip install -e '.[gpu]'). Sets sim.engine; a run on another "
            "engine is another run. Default: what the file says (mujoco)."
        ),
    ),
]
Device = Annotated[
    str | None,
    typer.Option(
        "--device",
        callback=_device_choice,
        help="Where the warp engine (and PPO beside it) runs: cpu, cuda or cuda:N. Default: cuda when present.",
    ),
]


def in_range(low: float, high: float, unit: str = "") -> Callable[[Any], Any]:
    """A Typer callback: a number flag must be finite and within [low, high] (Typer's own min= lets
    nan through, and accepts inf)."""

    def check(value: Any) -> Any:
        if value is not None and not (math.isfinite(value) and low <= value <= high):
            raise typer.BadParameter(f"{value:g} is not a number in [{low:g}, {high:g}]{unit}")
        return value

    return check


def _stale_after(value: float) -> float:
    problem = stale_after_problem(value)
    if problem:
        raise typer.BadParameter(problem)
    return value


StaleAfter = Annotated[
    float,
    typer.Option(
        "--stale-after",
        callback=_stale_after,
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


def check_output(flag: str, path: Path) -> None:
    """An output file must not be a folder, and its folder must exist or be creatable where new
    files can be written (a probe file is made and removed): checked before any work, so that a long
    render or fit does not fail at its end."""
    if path.is_dir():
        raise UserError(f"{flag} {path} is a directory; give a file path")
    writable_folder(flag, path, path.parent)


def writable_folder(flag: str, shown: Path, folder: Path) -> None:
    """`folder`, or the nearest of its parents that exists, must be a directory taking new files."""
    existing = folder
    while not existing.exists() and existing != existing.parent:
        existing = existing.parent
    if not existing.is_dir():
        raise UserError(f"{flag} {shown}: {existing} is not a directory")
    try:
        fd, probe = tempfile.mkstemp(dir=existing, prefix=".ballbot-lab-probe-")
    except OSError as exc:
        raise UserError(f"{flag} {shown}: cannot write in {existing} ({exc.strerror})") from None
    os.close(fd)
    os.unlink(probe)


def check_run_root(url: str, run_root: Path | None) -> Path:
    """The run root of a command that runs jobs (`run_root_for`), checked to be a folder where run
    directories can be made, before any run starts."""
    root = run_root_for(url, run_root)
    # without --run-root the folder comes from --db: say so, the user never typed it
    flag = "--run-root" if run_root is not None else "the run folder (set by --run-root, default beside --db)"
    if root.exists() and not root.is_dir():
        raise UserError(f"{flag} {root} is not a directory")
    writable_folder(flag, root, root)
    return root


def check_robots(flag: str, robots: int, trace_steps: int = 0, trace_width: int = 0) -> None:
    """`robots` simulated together (with their traces) must fit this machine's memory."""
    need, have = robots_bytes(robots, trace_steps, trace_width), physical_memory()
    if have and need > MEMORY_SHARE * have:
        raise UserError(
            f"{flag} {robots}: that many robots need about {need / 2**30:.3g} GiB of memory, more than "
            f"{MEMORY_SHARE:.0%} of the {have / 2**30:.3g} GiB this machine has"
        )


def check_run_id(run: str) -> None:
    """A run id (or prefix) is 1 to 16 hex digits; checked before the database is opened."""
    if not run.strip():
        raise UserError("empty run id")
    if len(run) > 16:
        raise UserError(f"run id {run[:20]!r}... is {len(run)} characters long; run ids have 16")


def run_root_for(url: str, run_root: Path | None) -> Path:
    """Where run directories live: explicit, else beside the SQLite file, else ./runs."""
    if run_root is not None:
        return run_root.resolve()
    return default_run_root(normalize_url(url))


def exit_interrupted(message: str) -> None:
    typer.echo(message, err=True)
    sys.exit(130)
