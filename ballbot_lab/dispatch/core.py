"""What every executor shares: the claims on runs and their heartbeat, the coordinating loop
(progress bar, stop on a signal) and the one transaction that stores a finished run.

The local, Ray and Slurm executors import from here; none imports another executor.
"""

from __future__ import annotations

import os
import signal
import socket
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from rich.console import Console
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

from ballbot_lab.core.results import JobResult
from ballbot_lab.core.versions import versions
from ballbot_lab.store import Store
from ballbot_lab.store import results as store_results
from ballbot_lab.store import runs as store_runs

HEARTBEAT_S = 10.0
"""How often the coordinator (or, on Slurm, the job itself) stamps its running runs as alive; a
run silent for more than two intervals is stale (`ballbot-lab status`, `sweep --retry-stale`)."""
POLL_S = 0.2
"""Longest wait between looks at a stop request (Ctrl-C, SIGTERM)."""


@dataclass(frozen=True)
class Task:
    run_id: str
    spec: Any


@dataclass
class Outcome:
    """What a call of an executor (`run_tasks`, `run_tasks_ray`, `run_tasks_slurm`) did."""

    done: int = 0
    failed: int = 0
    skipped: int = 0
    interrupted: int = 0


def recover_orphans(store: Store) -> int:
    """Runs left `running` by a coordinator of this host that no longer exists become `interrupted`."""
    host = socket.gethostname()
    with store.session() as s:
        stale = [
            r.id
            for r in store_runs.list_runs(s, status="running")
            if r.host == host and r.pid is not None and not process_alive(r.pid)
        ]
        return store_runs.interrupt_runs(s, stale) if stale else 0


def beat(store: Store, claims: dict[str, int]) -> None:
    """One heartbeat for each claimed run (run id -> attempt), in one transaction."""
    with store.session() as s:
        for run_id, attempt in claims.items():
            store_runs.heartbeat(s, [run_id], attempt=attempt)


def store_result(store: Store, run_id: str, result: JobResult, run_root: Path, *, attempt: int | None = None) -> bool:
    """One transaction: the run's metrics, episodes and artifacts, and its `done` status; False
    (nothing written) when the run is no longer running under this claim.

    Every executor stores through here: the local and Ray coordinators, and a Slurm job itself.
    """
    with store.session() as s:
        # The conditional status change first: it locks the run's row (PostgreSQL; SQLite holds
        # the whole database), so no other claim or result can slip in before our results.
        # The folder relative to the run root (store/files.py): a copy of the database and its runs
        # folder finds its own files.
        if not store_runs.finish_run(s, run_id, versions=versions(), run_dir=run_id, attempt=attempt):
            return False  # requeued or finished elsewhere meanwhile: a late duplicate never overwrites
        store_results.add_metrics(s, run_id, result.metrics + [("sim_steps", 0, float(result.sim_steps))])
        if result.episodes:
            store_results.add_freefall_episodes(s, run_id, result.episodes)
        for a in result.artifacts:
            store_results.add_artifact(s, run_id, a.name, str(a.path.relative_to(run_root)), a.sha256, a.size)
    return True


def process_alive(pid: Any) -> bool:
    """Whether a process of this id runs on this host (a pid that is not a positive int: no)."""
    if not isinstance(pid, int) or pid <= 0:
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


class Claims:
    """This coordinator's claims on runs in `store`: taking one (`claim`) and keeping the ones it
    follows alive with a heartbeat every `heartbeat_s` seconds (`keep_alive`)."""

    def __init__(self, store: Store, heartbeat_s: float = HEARTBEAT_S):
        self.store, self.heartbeat_s = store, heartbeat_s
        self.host, self.pid = socket.gethostname(), os.getpid()
        self._last_beat = time.monotonic()

    def claim(self, run_id: str) -> int:
        """The attempt number (fencing token) of the claim, or 0 if another coordinator has the run."""
        with self.store.session() as s:
            return store_runs.claim_run(s, run_id, host=self.host, pid=self.pid)

    def keep_alive(self, attempts: dict[str, int]) -> None:
        """Beat for `attempts` (run id -> attempt) if the last beat is `heartbeat_s` old."""
        if attempts and time.monotonic() - self._last_beat > self.heartbeat_s:
            beat(self.store, attempts)
            self._last_beat = time.monotonic()


class Coordination:
    """What a coordinating loop holds while it follows its runs: the progress bar and, with
    `signals`, SIGINT/SIGTERM recorded in `stop` instead of raised. A signal only records the
    request; the loop acts on it (`check()`) between database transactions, so a KeyboardInterrupt
    is never raised inside one (where a driver or pool could swallow it). Leaving the `with` block
    restores the handlers and stops the bar."""

    def __init__(self, progress: bool, label: str, total: int, *, signals: bool = True):
        self.total = total
        self.stop: list[int] = []
        self._signals = signals
        self._handlers: dict[signal.Signals, Any] = {}
        self.bar = progress_bar(progress, label, total)
        self._task = self.bar.add_task(label, total=total, done=0, failed=0, remaining=total) if self.bar else None

    def __enter__(self) -> Coordination:
        if self._signals:
            self._handlers = {
                sig: signal.signal(sig, lambda signum, _frame: self.stop.append(signum))
                for sig in (signal.SIGINT, signal.SIGTERM)
            }
        if self.bar:
            self.bar.start()
        return self

    def __exit__(self, *exc: object) -> None:
        for sig, handler in self._handlers.items():
            signal.signal(sig, handler)
        if self.bar:
            self.bar.stop()

    def check(self) -> None:
        """Raise KeyboardInterrupt (named after the signal) if one arrived."""
        if self.stop:
            raise KeyboardInterrupt(signal.Signals(self.stop[0]).name)

    def show(self, finished: int, done: int, failed: int) -> None:
        if self.bar and self._task is not None:
            self.bar.update(self._task, completed=finished, done=done, failed=failed, remaining=self.total - finished)


def progress_bar(enabled: bool, label: str, total: int) -> Progress | None:
    if not enabled or total == 0:
        return None
    return Progress(
        TextColumn("[bold]{task.description}"),
        BarColumn(),
        TextColumn("done {task.fields[done]}  failed {task.fields[failed]}  remaining {task.fields[remaining]}"),
        TimeElapsedColumn(),
        TextColumn("ETA"),
        TimeRemainingColumn(),
        console=Console(stderr=True),
        transient=False,
    )
