"""Choosing an executor: local processes, a Ray cluster, Slurm (or submitit's local stand-in).

`prepare` checks everything an executor needs (its package, its cluster) before any run is
registered or started, so that a bad choice is one clear error; `run` then hands the runs to it.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

from ballbot_lab.core.errors import UserError, closest
from ballbot_lab.dispatch.core import Outcome, Task
from ballbot_lab.dispatch.local import run_tasks
from ballbot_lab.dispatch.ray_exec import RayOptions
from ballbot_lab.dispatch.slurm_exec import SlurmOptions
from ballbot_lab.store import Store

EXECUTORS = ("local", "ray", "slurm", "slurm-local")
"""local: worker processes on this machine; ray: Ray tasks; slurm: a Slurm job array;
slurm-local: the same jobs through submitit's local executor (trials, tests)."""


@dataclass(frozen=True)
class ExecutorChoice:
    """An executor and its settings, as the `sweep` options give them."""

    name: str = "local"
    jobs: int | None = None
    """Runs at once: local (default 1) and ray (default: what the cluster's CPUs hold)."""
    ray: RayOptions = field(default_factory=RayOptions)
    slurm: SlurmOptions = field(default_factory=SlurmOptions)


def prepare(choice: ExecutorChoice) -> None:
    """Refuse an unknown executor, a missing package or an unreachable cluster (UserError),
    and connect to the Ray cluster; nothing is run."""
    if choice.name not in EXECUTORS:
        raise UserError(
            f"unknown executor {choice.name!r}: choose one of {', '.join(EXECUTORS)}" + closest(choice.name, EXECUTORS)
        )
    if choice.name == "ray":
        from ballbot_lab.dispatch.ray_exec import connect

        connect(choice.ray)
    elif choice.name in ("slurm", "slurm-local"):
        from ballbot_lab.dispatch.slurm_exec import check

        check(_slurm(choice))


def run(
    choice: ExecutorChoice,
    store: Store,
    tasks: Sequence[Task],
    run_root: Path,
    *,
    progress: bool = True,
    label: str = "runs",
) -> Outcome:
    """Execute `tasks` (registered and queued) with the chosen executor; see each executor."""
    if choice.name == "ray":
        from ballbot_lab.dispatch.ray_exec import run_tasks_ray

        return run_tasks_ray(store, tasks, run_root, choice.ray, jobs=choice.jobs, progress=progress, label=label)
    if choice.name in ("slurm", "slurm-local"):
        from ballbot_lab.dispatch.slurm_exec import run_tasks_slurm

        return run_tasks_slurm(store, tasks, run_root, _slurm(choice), progress=progress, label=label)
    return run_tasks(store, tasks, run_root, jobs=choice.jobs or 1, progress=progress, label=label)


def _slurm(choice: ExecutorChoice) -> SlurmOptions:
    return dataclasses.replace(choice.slurm, local=choice.name == "slurm-local")
