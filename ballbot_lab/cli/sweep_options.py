"""The options of `sweep` that choose and configure the executor, as Typer parameter types (one
line each in the command's signature)."""

from __future__ import annotations

from typing import Annotated

import typer

from ballbot_lab.cli.common import in_range
from ballbot_lab.core.spec import MAX_RUNS
from ballbot_lab.dispatch.executors import EXECUTORS

SLURM_MAX_MIN = 365 * 24 * 60.0

JobsOption = Annotated[
    int | None,
    typer.Option(
        "--jobs",
        "-j",
        min=1,
        help=(
            "Runs at once: worker processes (local, default 1) or Ray tasks (default: what the cluster's CPUs hold)."
        ),
    ),
]
RetryFailedOption = Annotated[bool, typer.Option("--retry-failed", help="Run failed runs again.")]
RetryStaleOption = Annotated[
    bool,
    typer.Option("--retry-stale", help="Run stale runs again (running, but no heartbeat for --stale-after seconds)."),
]
ForceOption = Annotated[bool, typer.Option("--force", help="Run every run again, discarding stored results.")]
ExecutorOption = Annotated[
    str, typer.Option("--executor", help=f"Where runs execute: {', '.join(EXECUTORS)} (docs/cluster.md).")
]
RayAddressOption = Annotated[
    str | None,
    typer.Option(
        "--ray-address",
        help="Ray cluster to join: auto, HOST:PORT or ray://HOST:10001. Default: a new local cluster.",
    ),
]
CpusPerRunOption = Annotated[
    int, typer.Option("--cpus-per-run", min=1, help="ray, slurm: CPUs reserved per run (its simulator threads).")
]
GpusPerRunOption = Annotated[int, typer.Option("--gpus-per-run", min=0, help="ray, slurm: GPUs reserved per run.")]
MaxRetriesOption = Annotated[
    int,
    typer.Option(
        "--max-retries",
        min=0,
        help="ray: tries again of a run whose worker crashed; slurm: requeues after a time-out.",
    ),
]
SlurmPartitionOption = Annotated[
    str | None, typer.Option("--slurm-partition", help="slurm: partition (default: the cluster's).")
]
SlurmTimeOption = Annotated[
    float,
    typer.Option(
        "--slurm-time",
        callback=in_range(0.05, SLURM_MAX_MIN, " minutes"),
        help="slurm: time limit per job, minutes; a longer run is requeued and resumes.",
    ),
]
SlurmArrayParallelismOption = Annotated[
    int,
    typer.Option("--slurm-array-parallelism", min=1, help="slurm, slurm-local: array tasks (runs) running at once."),
]
WaitOption = Annotated[
    bool,
    typer.Option("--wait/--no-wait", help="slurm: follow the jobs until they end (--no-wait: submit and return)."),
]
AllowLargeOption = Annotated[
    bool,
    typer.Option("--allow-large", help=f"Expand a sweep of more than {MAX_RUNS} runs (refused without it)."),
]
