"""Executors beyond one process pool: Ray (a real local cluster), Slurm through submitit's local
executor, PostgreSQL as the shared database; heartbeats, stale runs, and bad executor input."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from datetime import UTC, datetime, timedelta
from pathlib import Path

import pytest
from sqlalchemy import update
from typer.testing import CliRunner

from ballbot_lab.cli.main import app
from ballbot_lab.dispatch.core import Task, store_result
from ballbot_lab.dispatch.local import run_tasks
from ballbot_lab.dispatch.plan import tasks_to_run
from ballbot_lab.dispatch.worker import execute
from ballbot_lab.store import Store, open_store
from ballbot_lab.store import results as store_results
from ballbot_lab.store import runs as store_runs
from ballbot_lab.store.models import Run
from ballbot_lab.sweep import load_sweep

FAST_SWEEP = """
name = "fast"
kind = "freefall"
seeds = [0, 1]
[base]
episodes = 3
[grid]
arms = ["along", "both_bent"]
"""

SLOW_SWEEP = """
name = "slow"
kind = "freefall"
seeds = [0, 1, 2, 3, 4]
[base]
episodes = 48
sim = { sim_hz = 200.0, control_hz = 200.0, episode_s = 5.0 }
ground = { trunk_height_m = 0.001 }
"""


@pytest.fixture()
def sweeps(tmp_path: Path) -> Path:
    (tmp_path / "fast.toml").write_text(FAST_SWEEP)
    (tmp_path / "slow.toml").write_text(SLOW_SWEEP)
    return tmp_path


def planned(store: Store, path: Path) -> list[Task]:
    return tasks_to_run(store, load_sweep(path))


def results(store: Store) -> dict[str, tuple[str, int, list[tuple[str, int, float]]]]:
    """Status, attempts and metrics of every run (host-dependent timings left out)."""
    with store.session() as s:
        return {r.id: (r.status, r.attempts, store_results.get_metrics(s, r.id)) for r in store_runs.list_runs(s)}


def cli(*args: str, cwd: Path) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "ballbot_lab", *args], cwd=cwd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )


def wait_for(predicate, timeout: float = 120.0) -> None:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if predicate():
            return
        time.sleep(0.1)
    raise AssertionError("condition not reached in time")


# --------------------------------------------------------------------------- the executor matrix


def test_every_executor_stores_the_same_numbers(sweeps: Path, ray_cluster) -> None:
    pytest.importorskip("submitit")
    from ballbot_lab.dispatch.ray_exec import RayOptions, run_tasks_ray
    from ballbot_lab.dispatch.slurm_exec import SlurmOptions, run_tasks_slurm

    stored = {}
    for name in ("local", "ray", "slurm-local"):
        root = sweeps / name
        with open_store(str(root / "results.sqlite")) as store:
            tasks = planned(store, sweeps / "fast.toml")
            if name == "local":
                out = run_tasks(store, tasks, root / "runs", jobs=2, progress=False)
            elif name == "ray":
                out = run_tasks_ray(store, tasks, root / "runs", RayOptions(), progress=False)
            else:
                out = run_tasks_slurm(
                    store, tasks, root / "runs", SlurmOptions(local=True, array_parallelism=2), progress=False
                )
            assert (out.done, out.failed, out.skipped) == (4, 0, 0), name
            stored[name] = results(store)
            with store.session() as s:
                assert all(r.heartbeat_at and r.run_dir for r in store_runs.list_runs(s))
    assert len(stored["local"]) == 4 and all(v[:2] == ("done", 1) for v in stored["local"].values())
    assert stored["ray"] == stored["local"]
    assert stored["slurm-local"] == stored["local"]


# --------------------------------------------------------------------------- Ray


def test_ray_retries_a_crashed_worker_then_fails_the_run_with_the_cause(sweeps: Path, ray_cluster) -> None:
    from ballbot_lab.dispatch.ray_exec import RayOptions, run_tasks_ray

    root = sweeps / "runs"
    crashes = {}  # run id -> how many times its worker dies before the job runs

    def crashing(spec, run_dir, nthread):
        tries = run_dir.parent / f"{run_dir.name}.tries"
        n = int(tries.read_text()) if tries.exists() else 0
        tries.write_text(str(n + 1))
        if n < crashes[run_dir.name]:
            os.kill(os.getpid(), signal.SIGKILL)
        if crashes[run_dir.name] < 0:
            raise ValueError("the job itself failed")
        return execute(spec, run_dir, nthread)

    with open_store(str(sweeps / "results.sqlite")) as store:
        tasks = planned(store, sweeps / "fast.toml")[:3]
        crashes.update({tasks[0].run_id: 1, tasks[1].run_id: 99, tasks[2].run_id: -1})
        root.mkdir()
        out = run_tasks_ray(store, tasks, root, RayOptions(max_retries=1), progress=False, job=crashing)
        assert (out.done, out.failed) == (1, 2)
        with store.session() as s:
            retried, crashed, raised = (store_runs.get_run(s, t.run_id) for t in tasks)
    assert retried.status == "done" and (root / f"{retried.id}.tries").read_text() == "2"
    assert crashed.status == "failed" and "Ray worker died 2 time(s)" in crashed.error
    assert (root / f"{crashed.id}.tries").read_text() == "2"  # the first try and one retry
    assert raised.status == "failed" and "ValueError: the job itself failed" in raised.error
    assert (root / f"{raised.id}.tries").read_text() == "1"  # a job's own exception is not retried


# --------------------------------------------------------------------------- Slurm (submitit, local)


def test_slurm_job_timed_out_is_requeued_and_finishes_from_its_run_dir(sweeps: Path) -> None:
    pytest.importorskip("submitit")
    from ballbot_lab.dispatch.slurm_exec import SlurmOptions, run_tasks_slurm

    def slow_first(spec, run_dir, nthread):
        run_dir.mkdir(parents=True, exist_ok=True)
        mark = run_dir / "first_attempt"
        if not mark.exists():
            mark.touch()  # what a training's checkpoint is: kept for the requeued job
            time.sleep(120)  # until the time-out signal
        return execute(spec, run_dir, nthread)

    with open_store(str(sweeps / "results.sqlite")) as store:
        tasks = planned(store, sweeps / "fast.toml")[:1]
        # 30 s limit, signalled 20 s before: the first attempt is told at 10 s to give its run back.
        options = SlurmOptions(local=True, time_min=0.5, signal_delay_s=20, max_retries=1)
        out = run_tasks_slurm(store, tasks, sweeps / "runs", options, progress=False, job=slow_first)
        assert out.done == 1
        with store.session() as s:
            run = store_runs.get_run(s, tasks[0].run_id)
            assert (run.status, run.attempts) == ("done", 2)
            assert store_results.get_metrics(s, run.id)
    log = "\n".join(p.read_text() for p in (sweeps / "runs" / "_submitit").rglob("*.out"))
    assert "Requeued job" in log or "requeue" in log.lower()


@pytest.mark.parametrize("executor", ["ray", "slurm-local"])
def test_a_running_run_keeps_sending_heartbeats(sweeps: Path, executor: str, request) -> None:
    """Ray: the coordinator beats for its tasks; Slurm: the job's own thread (0.3 s here, 10 s really)."""
    url = str(sweeps / "results.sqlite")

    def watching(spec, run_dir, nthread):
        from ballbot_lab.store import open_store
        from ballbot_lab.store import runs as store_runs

        seen = []
        with open_store(url, create=False) as st:
            for _ in range(3):
                with st.session() as s:
                    seen.append(store_runs.get_run(s, run_dir.name).heartbeat_at.isoformat())
                time.sleep(1.0)
        (run_dir.parent / f"{run_dir.name}.beats").write_text("\n".join(seen))
        return execute(spec, run_dir, nthread)

    with open_store(url) as store:
        tasks = planned(store, sweeps / "fast.toml")[:1]
        root = sweeps / "runs"
        root.mkdir()
        if executor == "ray":
            request.getfixturevalue("ray_cluster")
            from ballbot_lab.dispatch import ray_exec

            out = ray_exec.run_tasks_ray(
                store, tasks, root, ray_exec.RayOptions(), progress=False, job=watching, heartbeat_s=0.3
            )
        else:
            pytest.importorskip("submitit")
            from ballbot_lab.dispatch.slurm_exec import SlurmOptions, run_tasks_slurm

            out = run_tasks_slurm(
                store, tasks, root, SlurmOptions(local=True), progress=False, job=watching, heartbeat_s=0.3
            )
        assert out.done == 1
    beats = (root / f"{tasks[0].run_id}.beats").read_text().splitlines()
    assert beats == sorted(beats) and len(set(beats)) == 3  # a new heartbeat every second


# --------------------------------------------------------------------------- PostgreSQL and SQLite


def test_two_coordinators_never_run_one_run_twice(sweeps: Path, db_url: str) -> None:
    procs = [cli("sweep", "fast.toml", "--db", db_url, "--no-progress", cwd=sweeps) for _ in range(2)]
    errs = []
    for p in procs:
        _, err = p.communicate(timeout=300)
        assert p.returncode == 0, err
        errs.append(err)
    with open_store(db_url, create=False) as store:
        final = results(store)
    assert len(final) == 4 and all(v[:2] == ("done", 1) for v in final.values())
    done = sum(int(e.split("done ")[-1].split(",")[0]) for e in errs)
    skipped = sum(int(e.split("skipped (claimed elsewhere) ")[-1].split()[0]) for e in errs)
    assert done == 4 and done + skipped <= 8


def test_coordinator_killed_on_postgresql_restarts_with_nothing_lost_or_run_twice(sweeps: Path, pg_url: str) -> None:
    def runs():
        with open_store(pg_url, create=False) as store, store.session() as s:
            return {r.id: r for r in store_runs.list_runs(s)}

    proc = cli("sweep", "slow.toml", "--db", pg_url, "--no-progress", cwd=sweeps)
    wait_for(lambda: proc.poll() is None and _safe(runs) and {"done", "running"} <= {r.status for r in runs().values()})
    proc.send_signal(signal.SIGKILL)
    proc.wait(30)
    before = runs()
    done_before = {i: r for i, r in before.items() if r.status == "done"}
    killed = {i for i, r in before.items() if r.status == "running"}
    assert done_before and killed
    rerun = cli("sweep", "slow.toml", "--db", pg_url, "--no-progress", cwd=sweeps)
    _, err = rerun.communicate(timeout=300)
    assert rerun.returncode == 0, err
    after = runs()
    assert all(r.status == "done" for r in after.values()) and len(after) == 5
    for i, r in done_before.items():  # not run again
        assert (after[i].attempts, after[i].started_at, after[i].ended_at) == (r.attempts, r.started_at, r.ended_at)
    for i in killed:  # claimed once more after the crash, and stored once
        assert after[i].attempts == before[i].attempts + 1
    with open_store(pg_url, create=False) as store, store.session() as s:
        keys = {i: [k for k, _, _ in store_results.get_metrics(s, i)] for i in after}
        episodes = store_results.freefall_episodes(s, list(after))
    assert len({len(k) for k in keys.values()}) == 1 and all(len(e) == 48 for e in episodes.values())


def _safe(fn) -> bool:
    try:
        fn()
        return True
    except Exception:  # noqa: BLE001 - the database is being created
        return False


def test_status_shows_stale_runs_and_retry_stale_reruns_them_fencing_the_late_worker(sweeps: Path, db_url: str) -> None:
    with open_store(db_url) as store:
        tasks = planned(store, sweeps / "fast.toml")
        victim = tasks[0]
        with store.session() as s:
            attempt = store_runs.claim_run(s, victim.run_id, host="lost-node", pid=1)
            # Its node went silent a minute ago.
            s.execute(
                update(Run).where(Run.id == victim.run_id).values(heartbeat_at=datetime.now(UTC) - timedelta(minutes=1))
            )
    runner = CliRunner()
    shown = runner.invoke(app, ["status", "--db", db_url], catch_exceptions=False)
    assert shown.exit_code == 0
    assert f"stale {victim.run_id}: on lost-node" in shown.output
    row = next(line for line in shown.output.splitlines() if "fast" in line)
    # sweep, queued, running (live ones only), done, failed, interrupted, stale
    assert [c.strip() for c in row.split("│")[1:-1]] == ["fast", "3", "0", "0", "0", "0", "1"]
    plain = runner.invoke(
        app, ["sweep", str(sweeps / "fast.toml"), "--db", db_url, "--no-progress"], catch_exceptions=False
    )
    assert plain.exit_code == 0 and "3 to run" in plain.output  # stale is not retried unasked
    again = runner.invoke(
        app,
        ["sweep", str(sweeps / "fast.toml"), "--db", db_url, "--retry-stale", "--no-progress"],
        catch_exceptions=False,
    )
    assert again.exit_code == 0 and "1 to run" in again.output
    with open_store(db_url, create=False) as store:
        final = results(store)
        assert final[victim.run_id][:2] == ("done", 2)
        # The lost node comes back with its result: it is not stored over the finished run.
        from ballbot_lab.core.results import JobResult

        assert not store_result(store, victim.run_id, JobResult(metrics=[("late", 0, 1.0)]), sweeps, attempt=attempt)
        assert results(store) == final


# --------------------------------------------------------------------------- bad input


@pytest.mark.parametrize(
    ("args", "hidden", "needle"),
    [
        (["--executor", "rai"], None, "unknown executor 'rai': choose one of local, ray, slurm, slurm-local"),
        (["--executor", "ray"], "ray", "pip install 'ballbot-lab[ray]'"),
        (["--executor", "slurm-local"], "submitit", "pip install 'ballbot-lab[slurm]'"),
        (["--executor", "local", "--ray-address", "auto"], None, "--ray-address is for --executor ray"),
        (
            ["--executor", "ray", "--ray-address", "127.0.0.1:9"],
            None,
            "--ray-address 127.0.0.1:9: no Ray cluster answers there",
        ),
        (["--db", "postgresql+psycopg://me@localhost/lab"], "psycopg", "pip install 'ballbot-lab[postgres]'"),
        (
            ["--db", "postgresql+psycopg://me@127.0.0.1:9/lab"],
            None,
            "cannot open database postgresql+psycopg://me@127.0.0.1:9/lab",
        ),
    ],
)
def test_bad_executor_or_database_exits_2_before_any_work(sweeps: Path, monkeypatch, args, hidden, needle) -> None:
    if hidden:
        monkeypatch.setitem(sys.modules, hidden, None)  # as if not installed
    if hidden is None and "psycopg" in " ".join(args):
        pytest.importorskip("psycopg")
    if hidden is None and args[:2] == ["--executor", "ray"]:
        pytest.importorskip("ray")
    monkeypatch.chdir(sweeps)
    result = CliRunner().invoke(app, ["sweep", "fast.toml", *args, "--no-progress"], catch_exceptions=False)
    assert result.exit_code == 2, result.output
    assert needle in result.output
    assert not (sweeps / "results.sqlite").exists() and not (sweeps / "runs").exists()


def test_slurm_without_sbatch_is_refused(sweeps: Path, monkeypatch) -> None:
    pytest.importorskip("submitit")
    monkeypatch.setenv("PATH", str(sweeps))  # no sbatch there
    monkeypatch.chdir(sweeps)
    result = CliRunner().invoke(
        app, ["sweep", "fast.toml", "--executor", "slurm", "--slurm-partition", "gpu"], catch_exceptions=False
    )
    assert result.exit_code == 2 and "sbatch on PATH" in result.output


def test_bench_executors_reports_ratios_against_local_measured_in_the_same_run(sweeps: Path, ray_cluster) -> None:
    from ballbot_lab.bench.executors import bench_executors

    rows = bench_executors(sweeps / "fast.toml", ("local", "ray"), jobs=2)
    assert [r.executor for r in rows] == ["local", "ray"]
    assert rows[0].ratio == 1.0 and rows[1].ratio == pytest.approx(rows[1].seconds / rows[0].seconds)
    assert all(r.done == r.runs == 4 and r.identical for r in rows)
