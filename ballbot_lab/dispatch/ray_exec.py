"""The Ray executor: each run one Ray core task, the calling process the coordinator.

The coordinator claims each run in the database before submitting it (so two coordinators on one
sweep never run one run twice), heartbeats the runs it has in flight, and stores what the tasks
return: as with the local executor it is the only writer of the database, and a Ray worker only
reads it (a chapter 4 job reads its clustering). Artifacts are written by the task under the run
root, which on a cluster of several machines must be a folder every node reaches at the same path.

Ray retries a task whose worker process died (killed, out of memory, node lost) up to
`max_retries` times; after the last, the run is `failed` with Ray's cause. An exception raised by
the job itself is not retried: the run is `failed` with its traceback, as with the local executor.
"""

from __future__ import annotations

import os
import socket
import traceback
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ballbot_lab.core.env import DB_ENV
from ballbot_lab.core.errors import UserError
from ballbot_lab.dispatch.core import HEARTBEAT_S, POLL_S, Claims, Coordination, Outcome, Task, store_result
from ballbot_lab.dispatch.worker import execute
from ballbot_lab.store import Store
from ballbot_lab.store import runs as store_runs

Job = Callable[[Any, Path, int], Any]

_PROBE_S = 5.0
"""Seconds a cluster address gets to accept a connection before it counts as unreachable."""


@dataclass(frozen=True)
class RayOptions:
    """How runs become Ray tasks."""

    address: str | None = None
    """Cluster to join (`auto`: the one this node belongs to; `ray://host:10001`: Ray Client); None
    starts a private local cluster of this machine's cores."""
    cpus_per_run: int = 1
    """CPUs Ray reserves for each run; also the run's MuJoCo batch threads."""
    gpus_per_run: float = 0.0
    """GPUs Ray reserves for each run (0: none)."""
    max_retries: int = 2
    """Times a run whose worker crashed is tried again before it is `failed`."""


def import_ray() -> Any:
    """The `ray` module, or a UserError saying how to install it."""
    try:
        import ray
    except ImportError:
        raise UserError("--executor ray needs Ray, which is not installed: pip install 'ballbot-lab[ray]'") from None
    return ray


def connect(options: RayOptions) -> None:
    """Join (or start) the Ray cluster, unless this process already did; a UserError if it cannot."""
    ray = import_ray()
    _probe(options.address)
    if ray.is_initialized():
        return
    where = options.address or "a new local cluster"
    try:
        # Workers' output would break the progress bar; a job's failure comes back as its traceback.
        ray.init(address=options.address, include_dashboard=False, log_to_driver=False, configure_logging=False)
    except Exception as exc:  # noqa: BLE001 - any failure to connect is the user's address or cluster
        raise UserError(
            f"--ray-address {options.address or '(none)'}: cannot connect to {where}: {type(exc).__name__}: {exc}"
        ) from None


def _probe(address: str | None) -> None:
    """Refuse, within seconds, a HOST:PORT nobody answers on (Ray itself would retry for minutes)."""
    if not address or address == "auto":
        return
    hostport = address.removeprefix("ray://")
    host, _, port = hostport.rpartition(":")
    if not host or not port.isdigit():
        raise UserError(f"--ray-address {address!r}: expected auto, HOST:PORT or ray://HOST:PORT")
    try:
        socket.create_connection((host, int(port)), timeout=_PROBE_S).close()
    except OSError as exc:
        raise UserError(f"--ray-address {address}: no Ray cluster answers there ({exc.strerror or exc})") from None


def run_tasks_ray(
    store: Store,
    tasks: Sequence[Task],
    run_root: Path,
    options: RayOptions,
    *,
    jobs: int | None = None,
    progress: bool = True,
    label: str = "runs",
    job: Job | None = None,
    heartbeat_s: float = HEARTBEAT_S,
) -> Outcome:
    """Run `tasks` (registered and queued) as Ray tasks, at most `jobs` at once (default: as many as
    the cluster's CPUs allow); store each result. `job` and `heartbeat_s` replace the run's job and
    the heartbeat interval (tests).

    Raises KeyboardInterrupt after cancelling the tasks in flight and marking their runs
    `interrupted` when Ctrl-C or SIGTERM arrives.
    """
    ray = import_ray()
    connect(options)
    run_root.mkdir(parents=True, exist_ok=True)
    limit = jobs or _capacity(ray, options)
    remote = ray.remote(_ray_task)
    resources = {
        "num_cpus": options.cpus_per_run,
        "num_gpus": options.gpus_per_run,
        "max_retries": options.max_retries,
        "retry_exceptions": False,
    }
    outcome = Outcome()
    pending = list(tasks)
    inflight: dict[Any, tuple[Task, int]] = {}
    claims = Claims(store, heartbeat_s)
    with Coordination(progress, label, len(tasks)) as loop:
        try:
            while pending or inflight:
                loop.check()
                while pending and len(inflight) < limit:
                    task = pending.pop(0)
                    attempt = claims.claim(task.run_id)
                    if not attempt:
                        outcome.skipped += 1
                        continue
                    ref = remote.options(name=f"ballbot-run-{task.run_id}", **resources).remote(
                        job or execute, task.spec, str(run_root / task.run_id), options.cpus_per_run, store.url
                    )
                    inflight[ref] = (task, attempt)
                if not inflight:
                    break
                ready, _ = ray.wait(list(inflight), num_returns=len(inflight), timeout=POLL_S)
                for ref in ready:
                    task, attempt = inflight.pop(ref)
                    ok = _record(ray, store, ref, task, attempt, run_root, options)
                    outcome.done += ok
                    outcome.failed += not ok
                claims.keep_alive({t.run_id: a for t, a in inflight.values()})
                loop.show(outcome.done + outcome.failed + outcome.skipped, outcome.done, outcome.failed)
        except KeyboardInterrupt:
            outcome.interrupted = _interrupt(ray, store, inflight, run_root, options, outcome)
            raise
    return outcome


def _ray_task(job: Job, spec: Any, run_dir: str, nthread: int, db_url: str) -> tuple[str, Any]:
    """What a Ray worker runs: the job, its failure caught as a traceback (not retried by Ray)."""
    os.environ[DB_ENV] = db_url
    try:
        return ("ok", job(spec, Path(run_dir), nthread))
    except Exception:  # noqa: BLE001 - the job's whole failure goes to the database
        return ("error", traceback.format_exc())


def _capacity(ray: Any, options: RayOptions) -> int:
    """Runs the cluster can hold at once, by its CPUs (and GPUs, when runs ask for them)."""
    resources = ray.cluster_resources()
    fits = int(resources.get("CPU", 1) // max(options.cpus_per_run, 1))
    if options.gpus_per_run:
        fits = min(fits, int(resources.get("GPU", 0) // options.gpus_per_run))
    return max(fits, 1)


def _record(ray: Any, store: Store, ref: Any, task: Task, attempt: int, run_root: Path, options: RayOptions) -> bool:
    """Store a finished task's result (done) or its cause (failed)."""
    try:
        status, payload = ray.get(ref)
    except ray.exceptions.RayError as exc:
        cause = f"Ray worker died {options.max_retries + 1} time(s) running this run ({type(exc).__name__}): {exc}"
        with store.session() as s:
            store_runs.fail_run(s, task.run_id, cause, attempt=attempt)
        return False
    if status != "ok":
        with store.session() as s:
            store_runs.fail_run(s, task.run_id, payload, attempt=attempt)
        return False
    return store_result(store, task.run_id, payload, run_root, attempt=attempt)


def _interrupt(
    ray: Any, store: Store, inflight: dict[Any, tuple[Task, int]], run_root: Path, options: RayOptions, outcome: Outcome
) -> int:
    """Keep what already finished, cancel the rest and mark it `interrupted`."""
    if not inflight:
        return 0
    ready, _ = ray.wait(list(inflight), num_returns=len(inflight), timeout=0)
    for ref in ready:
        task, attempt = inflight.pop(ref)
        ok = _record(ray, store, ref, task, attempt, run_root, options)
        outcome.done += ok
        outcome.failed += not ok
    for ref in inflight:
        ray.cancel(ref, force=True)
    with store.session() as s:
        for task, attempt in inflight.values():
            store_runs.interrupt_runs(s, [task.run_id], attempt=attempt)
    return len(inflight)
