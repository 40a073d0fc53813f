"""The local executor: each run in its own worker process, at most `jobs` at a time.

The coordinating process (this one) is the only writer of the database: workers compute and send
their result back through a pipe. A run is claimed atomically before its worker starts, so two
sweeps on one database never run one run twice. One process per run means a worker that dies
(SIGKILL, out of memory) takes only its own run down: that run becomes `failed` with the cause and
the sweep goes on. Ctrl-C or SIGTERM: finished runs stay `done`, running ones become `interrupted`.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import signal
import threading
import traceback
from collections.abc import Sequence
from dataclasses import dataclass
from multiprocessing.connection import Connection, wait
from pathlib import Path
from typing import Any

from ballbot_lab.core.env import DB_ENV
from ballbot_lab.dispatch.core import POLL_S, Claims, Coordination, Outcome, Task, store_result
from ballbot_lab.dispatch.worker import execute
from ballbot_lab.store import Store
from ballbot_lab.store import runs as store_runs


@dataclass
class _Worker:
    task: Task
    attempt: int
    process: Any
    conn: Connection
    message: tuple | None = None


def default_threads(jobs: int) -> int:
    """MuJoCo batch threads per worker: the machine's cores shared among the workers."""
    return max(1, (os.cpu_count() or 1) // max(1, jobs))


def run_tasks(
    store: Store,
    tasks: Sequence[Task],
    run_root: Path,
    *,
    jobs: int = 1,
    nthread: int | None = None,
    progress: bool = True,
    label: str = "runs",
) -> Outcome:
    """Run `tasks` (already registered and queued) on `jobs` worker processes; store each result.

    Raises KeyboardInterrupt after recording the interruption when Ctrl-C or SIGTERM arrives.
    """
    nthread = nthread or default_threads(jobs)
    ctx = _worker_context()
    outcome = Outcome()
    pending = list(tasks)
    workers: dict[str, _Worker] = {}
    claims = Claims(store)
    with Coordination(progress, label, len(tasks)) as loop:
        try:
            while pending or workers:
                loop.check()
                while pending and len(workers) < jobs and not loop.stop:
                    task = pending.pop(0)
                    attempt = claims.claim(task.run_id)
                    if not attempt:
                        outcome.skipped += 1
                        continue
                    try:
                        workers[task.run_id] = _start(ctx, task, attempt, run_root, nthread, store.url)
                    except Exception:  # noqa: BLE001 - the claimed run must not stay `running`
                        _not_started(store, task.run_id, attempt, interrupted=bool(loop.stop), outcome=outcome)
                if not workers:
                    if loop.stop:
                        continue
                    break
                ready = wait(
                    [w.process.sentinel for w in workers.values()] + [w.conn for w in workers.values()], timeout=POLL_S
                )
                for w in list(workers.values()):
                    if w.conn in ready and w.message is None:
                        w.message = _receive(w.conn)
                    if w.process.sentinel in ready or not w.process.is_alive():
                        if w.message is None:
                            w.message = _receive(w.conn)
                        w.process.join()
                        ok = _record(store, w, run_root)
                        outcome.done += ok
                        outcome.failed += not ok
                        del workers[w.task.run_id]
                claims.keep_alive({i: w.attempt for i, w in workers.items()})
                loop.show(outcome.done + outcome.failed + outcome.skipped, outcome.done, outcome.failed)
        except KeyboardInterrupt:
            outcome.interrupted = _interrupt(store, workers, run_root, outcome)
            raise
    return outcome


def _worker_context() -> Any:
    """Workers fork from a fresh forkserver, never from this process: a process that has run torch
    (or any thread pool) can deadlock a forked child on a lock some thread held. The server imports
    the job modules once, so starting a worker stays as cheap as a fork.

    The server is started here with SIGINT ignored, which it inherits (Python then installs no
    KeyboardInterrupt handler in it) and hands on to its workers. Python's forkserver ignores
    SIGINT itself only once it has imported those modules, seconds after it starts, and a Ctrl-C
    to the terminal's process group before that killed it with a traceback, leaving the
    coordinator unable to start the run it had just claimed. SIGINT is blocked meanwhile, so a
    Ctrl-C during the start stays pending for this process's own handler, restored first."""
    from multiprocessing import forkserver

    ctx = mp.get_context("forkserver")
    ctx.set_forkserver_preload(["ballbot_lab.dispatch.worker", "ballbot_lab.cli.main"])
    if threading.current_thread() is not threading.main_thread():
        forkserver.ensure_running()  # signal handlers can only be set from the main thread
        return ctx
    mask = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
    handler = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        forkserver.ensure_running()
    finally:
        signal.signal(signal.SIGINT, handler)
        signal.pthread_sigmask(signal.SIG_SETMASK, mask)
    return ctx


def _start(ctx: Any, task: Task, attempt: int, run_root: Path, nthread: int, db_url: str) -> _Worker:
    reader, writer = ctx.Pipe(duplex=False)
    process = ctx.Process(
        target=_child,
        args=(writer, task.spec, run_root / task.run_id, nthread, db_url),
        name=f"ballbot-run-{task.run_id}",
        daemon=True,
    )
    process.start()
    writer.close()
    return _Worker(task, attempt, process, reader)


def _child(conn: Connection, spec: Any, run_dir: Path, nthread: int, db_url: str) -> None:
    # The coordinator decides what Ctrl-C means; a worker only stops when it is told to (SIGTERM).
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    # A worker never writes the database, but a chapter 4 job reads its clustering from it. Passed
    # per task: the forkserver's environment is the one of its start, not the coordinator's now.
    os.environ[DB_ENV] = db_url
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    _die_with_parent()
    try:
        result = execute(spec, run_dir, nthread)
        conn.send(("ok", result))
    except BaseException:  # noqa: BLE001 - the worker's whole failure goes to the database
        conn.send(("error", traceback.format_exc()))
    finally:
        conn.close()


def _die_with_parent() -> None:
    """A worker whose coordinator was killed has nobody to report to: let the kernel end it with its
    parent (the forkserver, which exits when the coordinator does)."""
    try:
        import ctypes

        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass


def _not_started(store: Store, run_id: str, attempt: int, *, interrupted: bool, outcome: Outcome) -> None:
    """A claimed run whose worker could not be started: `interrupted` when a stop request came
    meanwhile (the start failing is then its consequence), else `failed` with the cause."""
    with store.session() as s:
        if interrupted:
            store_runs.interrupt_runs(s, [run_id], attempt=attempt)
        else:
            store_runs.fail_run(
                s, run_id, "its worker process could not be started:\n" + traceback.format_exc(), attempt=attempt
            )
    if interrupted:
        outcome.interrupted += 1
    else:
        outcome.failed += 1


def _receive(conn: Connection) -> tuple | None:
    try:
        if conn.poll():
            return conn.recv()
    except (EOFError, OSError):
        pass
    return None


def _record(store: Store, w: _Worker, run_root: Path) -> bool:
    """Store a finished worker's result (done) or its cause of death (failed)."""
    run_id = w.task.run_id
    if w.message is None:
        code = w.process.exitcode
        cause = (
            f"worker process killed by signal {signal.Signals(-code).name}"
            if code is not None and code < 0
            else f"worker process exited with code {code} without a result"
        )
        with store.session() as s:
            store_runs.fail_run(s, run_id, cause, attempt=w.attempt)
        return False
    status, payload = w.message
    if status != "ok":
        with store.session() as s:
            store_runs.fail_run(s, run_id, payload, attempt=w.attempt)
        return False
    store_result(store, run_id, payload, run_root, attempt=w.attempt)
    return True


def _interrupt(store: Store, workers: dict[str, _Worker], run_root: Path, outcome: Outcome) -> int:
    """Keep what already finished, stop the rest and mark it `interrupted`."""
    stopped = []
    for w in workers.values():
        if w.message is None:
            w.message = _receive(w.conn)
        if w.message is not None and w.message[0] == "ok":
            store_result(store, w.task.run_id, w.message[1], run_root, attempt=w.attempt)
            outcome.done += 1
            continue
        w.process.terminate()
        stopped.append(w.task.run_id)
    for w in workers.values():
        w.process.join(timeout=10)
        if w.process.is_alive():
            w.process.kill()
            w.process.join()
    if stopped:
        with store.session() as s:
            store_runs.interrupt_runs(s, stopped)
    return len(stopped)
