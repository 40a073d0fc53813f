"""The Slurm executor, through submitit: one job array, one array task per run.

No coordinator needs to stay alive: each job claims its run in the database itself (the same
atomic claim as the other executors, so a run submitted twice runs once; the loser returns
"skipped"), heartbeats it every `HEARTBEAT_S` from a thread, and stores its result through the
same `store_result` as the local and Ray coordinators, fenced by its claim's attempt number: a
job whose run was meanwhile declared stale and claimed again can no longer write it.

Preemption and time limits: Slurm signals the job (USR2, `signal_delay_s` before the end);
submitit then calls `RunJob.checkpoint`, which hands the run back (`interrupted`, this claim
only), and requeues the job, at most `max_retries` times for time-outs. The requeued job claims
the run again; its run directory is kept, so a training resumes from its last checkpoint there.

`local=True` runs the same jobs with submitit's local executor, on this machine (for tests and
trials), at most `array_parallelism` at once: that executor would start them all together.
"""

from __future__ import annotations

import os
import shutil
import socket
import threading
import time
import traceback
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ballbot_lab.core.env import DB_ENV
from ballbot_lab.core.errors import UserError
from ballbot_lab.dispatch.core import (
    HEARTBEAT_S,
    POLL_S,
    Coordination,
    Outcome,
    Task,
    beat,
    recover_orphans,
    store_result,
)
from ballbot_lab.dispatch.worker import execute
from ballbot_lab.store import Store, open_store
from ballbot_lab.store import runs as store_runs

Job = Callable[[Any, Path, int], Any]

SLURM_POLL_S = 15.0
"""Between looks at the state of Slurm jobs (each is a `sacct` call, shared by submitit)."""


@dataclass(frozen=True)
class SlurmOptions:
    """How runs become Slurm jobs."""

    partition: str | None = None
    """Slurm partition (None: the cluster's default)."""
    time_min: float = 240.0
    """Time limit of each job, minutes; a run that needs more is requeued and resumes."""
    array_parallelism: int = 16
    """Array tasks (runs) running at once."""
    cpus_per_run: int = 1
    """CPUs per job; also the run's MuJoCo batch threads."""
    gpus_per_run: int = 0
    """GPUs per job."""
    max_retries: int = 3
    """Time-outs a run may be requeued after (preemptions are always requeued)."""
    signal_delay_s: int = 90
    """How long before its time limit a job is told to give its run back."""
    local: bool = False
    """submitit's local executor on this machine instead of Slurm."""
    wait: bool = True
    """Follow the jobs until they end (a real cluster's jobs go on if this process stops)."""


def import_submitit() -> Any:
    """The `submitit` module, or a UserError saying how to install it."""
    try:
        import submitit
    except ImportError:
        raise UserError(
            "--executor slurm needs submitit, which is not installed: pip install 'ballbot-lab[slurm]'"
        ) from None
    return submitit


def check(options: SlurmOptions) -> None:
    """Refuse, before any work, what cannot submit: submitit missing, no Slurm on this machine."""
    import_submitit()
    if not options.local and shutil.which("sbatch") is None:
        raise UserError(
            "--executor slurm needs Slurm's sbatch on PATH (run from a login node of the cluster); "
            "--executor slurm-local runs the same jobs on this machine"
        )


class RunJob:
    """What a Slurm job runs: claim one run, execute it with heartbeats, store its result.

    Picklable (submitit sends it to the job); `job` replaces the run's job (tests).
    """

    def __init__(
        self, db_url: str, run_root: str, nthread: int, job: Job | None = None, heartbeat_s: float = HEARTBEAT_S
    ) -> None:
        self.db_url = db_url
        self.run_root = run_root
        self.nthread = nthread
        self.job = job
        self.heartbeat_s = heartbeat_s
        self._claim: tuple[str, int] | None = None

    def __call__(self, task: Task) -> str:
        """Run `task` unless it is claimed elsewhere: 'done', 'failed', 'skipped' or 'superseded'."""
        root = Path(self.run_root)
        store = open_store(self.db_url, create=False)
        try:
            with store.session() as s:
                attempt = store_runs.claim_run(s, task.run_id, host=socket.gethostname(), pid=os.getpid())
            if not attempt:
                return "skipped"
            self._claim = (task.run_id, attempt)
            # A chapter 4 job reads its clustering from the same database.
            os.environ[DB_ENV] = self.db_url
            with _heartbeats(store, task.run_id, attempt, self.heartbeat_s):
                try:
                    result = (self.job or execute)(task.spec, root / task.run_id, self.nthread)
                except Exception:  # noqa: BLE001 - the job's whole failure goes to the database
                    with store.session() as s:
                        store_runs.fail_run(s, task.run_id, traceback.format_exc(), attempt=attempt)
                    return "failed"
                except KeyboardInterrupt:  # scancel, or the local executor's cancel
                    with store.session() as s:
                        store_runs.interrupt_runs(s, [task.run_id], attempt=attempt)
                    raise
            self._claim = None
            return "done" if store_result(store, task.run_id, result, root, attempt=attempt) else "superseded"
        finally:
            store.close()

    def checkpoint(self, task: Task) -> Any:
        """Called by submitit when Slurm preempts or times out the job: give the run back
        (`interrupted`, this claim only) and requeue the job with the same task."""
        submitit = import_submitit()
        if self._claim is not None:
            run_id, attempt = self._claim
            with open_store(self.db_url, create=False) as store, store.session() as s:
                store_runs.interrupt_runs(s, [run_id], attempt=attempt)
            self._claim = None
        return submitit.helpers.DelayedSubmission(self, task)


@contextmanager
def _heartbeats(store: Store, run_id: str, attempt: int, interval_s: float) -> Iterator[None]:
    """Stamp the run alive every `interval_s` from a thread while the block runs."""
    done = threading.Event()

    def loop() -> None:
        while not done.wait(interval_s):
            try:
                beat(store, {run_id: attempt})
            except Exception:  # noqa: BLE001 - a missed beat is retried next interval
                traceback.print_exc()

    thread = threading.Thread(target=loop, name=f"heartbeat-{run_id}", daemon=True)
    thread.start()
    try:
        yield
    finally:
        done.set()
        thread.join(timeout=5)


def run_tasks_slurm(
    store: Store,
    tasks: Sequence[Task],
    run_root: Path,
    options: SlurmOptions,
    *,
    progress: bool = True,
    label: str = "runs",
    job: Job | None = None,
    heartbeat_s: float = HEARTBEAT_S,
) -> Outcome:
    """Submit `tasks` (registered and queued) as Slurm jobs (or local ones) and, with
    `options.wait`, follow them until they end; counts come from what the jobs stored.
    `job` and `heartbeat_s` replace the run's job and the heartbeat interval (tests).

    Ctrl-C while following: local jobs are cancelled and their runs marked `interrupted`; Slurm
    jobs go on (scancel stops them).
    """
    submitit = import_submitit()
    run_root.mkdir(parents=True, exist_ok=True)
    folder = run_root / "_submitit" / label
    runner = RunJob(store.url, str(run_root), options.cpus_per_run, job, heartbeat_s)
    if not tasks:
        return Outcome()
    if options.local:
        executor = submitit.LocalExecutor(folder=folder, max_num_timeout=options.max_retries)
        executor.update_parameters(
            timeout_min=options.time_min, signal_delay_s=options.signal_delay_s, gpus_per_node=options.gpus_per_run
        )
        return _follow_local(store, executor, runner, tasks, options, progress, label)
    executor = submitit.SlurmExecutor(folder=folder, max_num_timeout=options.max_retries)
    params: dict[str, Any] = {
        "time": max(1, round(options.time_min)),
        "cpus_per_task": options.cpus_per_run,
        "array_parallelism": options.array_parallelism,
        "job_name": f"ballbot-{label}",
        "signal_delay_s": options.signal_delay_s,
    }
    if options.partition:
        params["partition"] = options.partition
    if options.gpus_per_run:
        params["gpus_per_node"] = options.gpus_per_run
    executor.update_parameters(**params)
    submitted = executor.map_array(runner, list(tasks))
    print(
        f"submitted Slurm job array {submitted[0].job_id.split('_')[0]} ({len(submitted)} runs); logs in {folder}",
        flush=True,
    )
    if not options.wait:
        return Outcome()
    return _follow(store, submitted, tasks, progress, label, SLURM_POLL_S)


def _follow_local(
    store: Store,
    executor: Any,
    runner: RunJob,
    tasks: Sequence[Task],
    options: SlurmOptions,
    progress: bool,
    label: str,
) -> Outcome:
    """Submit local jobs one by one, at most `array_parallelism` running, and follow them."""
    pending = list(tasks)
    running: list[tuple[Any, Task]] = []
    finished: list[tuple[Any, Task]] = []
    with Coordination(progress, label, len(tasks)) as loop:
        try:
            while pending or running:
                loop.check()
                while pending and len(running) < options.array_parallelism:
                    task = pending.pop(0)
                    running.append((executor.submit(runner, task), task))
                time.sleep(POLL_S)
                for item in [r for r in running if r[0].done()]:
                    running.remove(item)
                    finished.append(item)
                if loop.bar:
                    counts = _tally(store, finished)
                    loop.show(len(finished), counts.done, counts.failed)
        except KeyboardInterrupt:
            for submitted, _ in running:
                submitted.cancel(check=False)
            deadline = time.monotonic() + 10
            while any(not s.done() for s, _ in running) and time.monotonic() < deadline:
                time.sleep(POLL_S)
            # A job killed before it could hand its run back leaves it running under a dead pid.
            recover_orphans(store)
            raise
    return _tally(store, finished)


def _follow(
    store: Store, submitted: Sequence[Any], tasks: Sequence[Task], progress: bool, label: str, poll_s: float
) -> Outcome:
    """Wait for submitted Slurm jobs to end, showing what they stored. Ctrl-C stops the waiting,
    not the jobs (scancel does)."""
    pairs = list(zip(submitted, tasks))
    with Coordination(progress, label, len(tasks), signals=False) as loop:
        while True:
            ended = [p for p in pairs if p[0].done()]
            if loop.bar:
                counts = _tally(store, ended)
                loop.show(len(ended), counts.done, counts.failed)
            if len(ended) == len(pairs):
                return _tally(store, pairs)
            time.sleep(poll_s)


def _tally(store: Store, ended: Sequence[tuple[Any, Task]]) -> Outcome:
    """Count ended jobs by what they returned; a job that died before storing anything has its
    run (still queued: it never claimed it) failed with the job's error."""
    outcome = Outcome()
    for submitted, task in ended:
        try:
            said = submitted.result()
        except Exception as exc:  # noqa: BLE001 - a job that failed outside the run: say why
            said = "failed"
            with store.session() as s:
                record = store_runs.get_run(s, task.run_id)
                if record is not None and record.status == "queued":
                    store_runs.fail_run(s, task.run_id, f"job {submitted.job_id} failed: {exc}")
        if said == "done":
            outcome.done += 1
        elif said == "failed":
            outcome.failed += 1
        else:
            outcome.skipped += 1
    return outcome
