"""Wall time of one sweep under each executor, as a ratio against the local executor in the same run.

Each executor runs the whole sweep from scratch into a database of its own (SQLite files in a
temporary folder, or new PostgreSQL databases on a server given by URL), with the same number of
runs at once; then the stored metrics of every run are compared with the local executor's: the
same seeds must give the same numbers whatever executed them. Ray is a private local cluster of
`jobs` CPUs, started before its clock starts (joining a cluster is a one-off cost, not per sweep);
slurm-local is submitit's local executor, one job (process) per run.
"""

from __future__ import annotations

import tempfile
import time
import uuid
from dataclasses import dataclass
from pathlib import Path

from ballbot_lab.dispatch.executors import ExecutorChoice, prepare, run
from ballbot_lab.dispatch.plan import tasks_to_run
from ballbot_lab.dispatch.ray_exec import RayOptions
from ballbot_lab.dispatch.slurm_exec import SlurmOptions
from ballbot_lab.store import open_store
from ballbot_lab.store import results as store_results
from ballbot_lab.store import runs as store_runs
from ballbot_lab.sweep import load_sweep


@dataclass(frozen=True)
class ExecutorTiming:
    executor: str
    seconds: float
    done: int
    runs: int
    identical: bool
    """Every run's stored metrics equal the local executor's."""
    ratio: float
    """seconds / the local executor's seconds."""


def bench_executors(
    sweep_path: Path,
    executors: tuple[str, ...] = ("local", "ray", "slurm-local"),
    *,
    jobs: int = 2,
    pg_server: str | None = None,
) -> list[ExecutorTiming]:
    """Run the sweep under each executor (local first, the baseline); time, check and compare."""
    plan = load_sweep(sweep_path)
    order = ("local", *[e for e in executors if e != "local"])
    measured: list[tuple[str, float, int, dict]] = []
    with tempfile.TemporaryDirectory(prefix="ballbot-bench-") as tmp:
        for name in order:
            choice = ExecutorChoice(
                name,
                jobs if name in ("local", "ray") else None,
                ray=RayOptions(),
                slurm=SlurmOptions(array_parallelism=jobs),
            )
            if name == "ray":
                import ray

                if not ray.is_initialized():
                    ray.init(num_cpus=jobs, include_dashboard=False, log_to_driver=False, configure_logging=False)
            prepare(choice)
            url = _database(Path(tmp) / name, pg_server)
            try:
                with open_store(url) as store:
                    start = time.perf_counter()
                    tasks = tasks_to_run(store, plan)
                    out = run(choice, store, tasks, Path(tmp) / name / "runs", progress=False, label=plan.name)
                    seconds = time.perf_counter() - start
                    with store.session() as s:
                        stored = {r.id: store_results.get_metrics(s, r.id) for r in store_runs.list_runs(s)}
            finally:
                if pg_server is not None:
                    _drop(pg_server, url)
            measured.append((name, seconds, out.done, stored))
    base_s, base = measured[0][1], measured[0][3]
    return [
        ExecutorTiming(name, seconds, done, len(plan.runs), stored == base, seconds / base_s)
        for name, seconds, done, stored in measured
    ]


def _database(folder: Path, pg_server: str | None) -> str:
    if pg_server is None:
        folder.mkdir(parents=True, exist_ok=True)
        return str(folder / "results.sqlite")
    from sqlalchemy import create_engine, text
    from sqlalchemy.engine import make_url

    name = f"bench_{uuid.uuid4().hex[:12]}"
    admin = create_engine(pg_server, isolation_level="AUTOCOMMIT")
    with admin.connect() as c:
        c.execute(text(f'CREATE DATABASE "{name}"'))
    admin.dispose()
    return make_url(pg_server).set(database=name).render_as_string(hide_password=False)


def _drop(pg_server: str, url: str) -> None:
    from sqlalchemy import create_engine, text
    from sqlalchemy.engine import make_url

    admin = create_engine(pg_server, isolation_level="AUTOCOMMIT")
    with admin.connect() as c:
        c.execute(text(f'DROP DATABASE IF EXISTS "{make_url(url).database}" WITH (FORCE)'))
    admin.dispose()
