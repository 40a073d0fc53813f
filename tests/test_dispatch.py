"""The local executor through real `ballbot-lab sweep` subprocesses: reruns, SIGINT, SIGKILL."""

from __future__ import annotations

import os
import signal
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

import pytest

SLOW_SWEEP = """
name = "slow"
kind = "freefall"
seeds = [0, 1, 2, 3, 4]
[base]
episodes = 48
sim = { sim_hz = 200.0, control_hz = 200.0, episode_s = 5.0 }
# never 'on the ground': every fall runs its full 5 s, so each run takes a second or two
ground = { trunk_height_m = 0.001 }
"""

FAST_SWEEP = """
name = "fast"
kind = "freefall"
seeds = [0, 1]
[base]
episodes = 3
[grid]
arms = ["along", "both_bent"]
"""


def cli(*args: str, cwd: Path) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "ballbot_lab", *args, "--no-progress"]
        if args[0] == "sweep"
        else [sys.executable, "-m", "ballbot_lab", *args],
        cwd=cwd,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


def statuses(db: Path) -> dict[str, tuple[str, int, str | None, str | None]]:
    if not db.exists():
        return {}
    con = sqlite3.connect(f"file:{db}?mode=ro", uri=True, timeout=30)
    try:
        rows = con.execute("SELECT id, status, attempts, started_at, error FROM runs").fetchall()
    except sqlite3.OperationalError:
        return {}
    finally:
        con.close()
    return {r[0]: (r[1], r[2], r[3], r[4]) for r in rows}


def wait_for(predicate, timeout: float = 60.0) -> None:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if predicate():
            return
        time.sleep(0.05)
    raise AssertionError("condition not reached in time")


EARLY_CPU_S = 0.3
"""CPU seconds within which a worker is surely still early in its run: a run of the slow sweep
needs well over a second of CPU (48 falls of 5 s each), so it cannot have sent its result yet."""


def children(pid: int) -> list[int]:
    out = subprocess.run(["ps", "-o", "pid=", "--ppid", str(pid)], capture_output=True, text=True).stdout
    return [int(p) for p in out.split()]


def cmdline(pid: int) -> bytes | None:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes()
    except OSError:
        return None


def proc_stat(pid: int) -> list[str] | None:
    """The fields of /proc/<pid>/stat after the command name (state first), or None if gone."""
    try:
        text = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    return text[text.rindex(")") + 2 :].split()


def alive(pid: int) -> bool:
    """Running or stopped; a zombie (exited, not yet reaped) is not."""
    fields = proc_stat(pid)
    return fields is not None and fields[0] != "Z"


def cpu_s(pid: int) -> float:
    """User plus system CPU time the process (all its threads) has used."""
    fields = proc_stat(pid)
    assert fields is not None, f"process {pid} is gone"
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def workers(pid: int) -> list[int]:
    """The worker processes of the coordinator `pid`: forks of its forkserver, so with the server's
    own command line. Other children of the server (helpers that imports run, such as a library
    version probe) exec another program, and the coordinator's other child, multiprocessing's
    resource tracker, has none."""
    servers = [c for c in children(pid) if b"multiprocessing.forkserver" in (cmdline(c) or b"")]
    return [w for s in servers for w in children(s) if cmdline(w) == cmdline(s)]


def stop_a_worker_early_in_its_run(proc: subprocess.Popen, db: Path, timeout: float = 120.0) -> tuple[int, str]:
    """SIGSTOP a worker of `proc` (a sweep with --jobs 1) that is early in its run; return its pid
    and its run's id. Stopped, it cannot send a result; under `EARLY_CPU_S` of CPU it has not yet.
    The one running run is its run: the coordinator claims a run before it starts the run's
    worker, starts the next only after this one exits and records a run's end only then."""
    tried: set[int] = set()
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        for pid in workers(proc.pid):
            if pid in tried:
                continue
            tried.add(pid)
            try:
                os.kill(pid, signal.SIGSTOP)
            except ProcessLookupError:
                continue
            running = [run for run, s in statuses(db).items() if s[0] == "running"]
            if alive(pid) and cpu_s(pid) < EARLY_CPU_S and len(running) == 1:
                return pid, running[0]
            os.kill(pid, signal.SIGCONT)  # too late in its run: let it finish, take the next
        time.sleep(0.02)
    raise AssertionError(f"no worker caught early in its run in {timeout:.0f} s (tried {len(tried)})")


@pytest.fixture()
def workdir(tmp_path: Path) -> Path:
    (tmp_path / "slow.toml").write_text(SLOW_SWEEP)
    (tmp_path / "fast.toml").write_text(FAST_SWEEP)
    return tmp_path


def test_rerun_skips_done_runs(workdir):
    first = cli("sweep", "fast.toml", "--jobs", "2", cwd=workdir)
    assert first.wait(120) == 0, first.stderr.read()
    before = statuses(workdir / "results.sqlite")
    assert len(before) == 4 and all(s[0] == "done" and s[1] == 1 for s in before.values())
    second = cli("sweep", "fast.toml", cwd=workdir)
    assert second.wait(120) == 0
    assert "4 already stored, 0 to run" in second.stderr.read()
    assert statuses(workdir / "results.sqlite") == before


def test_sigint_keeps_finished_runs_and_a_rerun_completes(workdir):
    db = workdir / "results.sqlite"
    proc = cli("sweep", "slow.toml", "--jobs", "1", cwd=workdir)
    wait_for(lambda: {"done", "running", "queued"} <= {s[0] for s in statuses(db).values()})
    proc.send_signal(signal.SIGINT)
    assert proc.wait(60) == 130
    after = statuses(db)
    done = {k: v for k, v in after.items() if v[0] == "done"}
    assert len(done) >= 1
    assert "running" not in {s[0] for s in after.values()}
    assert "interrupted" in {s[0] for s in after.values()}
    rerun = cli("sweep", "slow.toml", "--jobs", "2", cwd=workdir)
    assert rerun.wait(300) == 0, rerun.stderr.read()
    final = statuses(db)
    assert all(s[0] == "done" for s in final.values()) and len(final) == 5
    for run_id, (_, attempts, started, _) in done.items():
        assert final[run_id][1] == attempts and final[run_id][2] == started  # not re-run


def test_sigterm_marks_running_runs_interrupted(workdir):
    db = workdir / "results.sqlite"
    proc = cli("sweep", "slow.toml", "--jobs", "2", cwd=workdir)
    wait_for(lambda: {"running", "queued"} <= {s[0] for s in statuses(db).values()})
    wait_for(lambda: bool(workers(proc.pid)))
    helpers = children(proc.pid)  # the forkserver and the resource tracker
    running = workers(proc.pid)
    proc.send_signal(signal.SIGTERM)
    assert proc.wait(60) == 130
    assert "running" not in {s[0] for s in statuses(db).values()}
    # No process of the sweep outlives it: the coordinator ended and joined its workers before it
    # exited; its helpers end when it is gone.
    assert not [w for w in running if alive(w)]
    wait_for(lambda: not [p for p in helpers if alive(p)], timeout=10)


def test_sigkilled_worker_fails_its_run_and_the_sweep_goes_on(workdir):
    db = workdir / "results.sqlite"
    proc = cli("sweep", "slow.toml", "--jobs", "1", cwd=workdir)
    victim, run = stop_a_worker_early_in_its_run(proc, db)
    os.kill(victim, signal.SIGKILL)
    assert proc.wait(300) == 1, proc.stderr.read()  # the sweep finished, with one failure
    final = statuses(db)
    assert final[run][0] == "failed" and "SIGKILL" in final[run][3]
    assert sum(s[0] == "done" for s in final.values()) == 4
    retry = cli("sweep", "slow.toml", "--retry-failed", cwd=workdir)
    assert retry.wait(300) == 0, (retry.stderr.read(), statuses(db))
    assert all(s[0] == "done" for s in statuses(db).values())


def test_two_sweeps_on_one_file_both_succeed_and_never_run_a_run_twice(workdir):
    a = cli("sweep", "fast.toml", cwd=workdir)
    b = cli("sweep", "fast.toml", cwd=workdir)
    assert a.wait(120) == 0, a.stderr.read()
    assert b.wait(120) == 0, b.stderr.read()
    final = statuses(workdir / "results.sqlite")
    assert len(final) == 4 and all(s[0] == "done" and s[1] == 1 for s in final.values())


def test_ctrl_c_while_the_workers_server_still_imports_ends_like_a_later_one(workdir):
    """Ctrl-C in a terminal signals the whole foreground process group: the coordinator and the
    forkserver it just started, which for seconds still imports the job modules. The run claimed
    meanwhile must end `interrupted`, the sweep with exit 130 and no traceback from any process."""
    db = workdir / "results.sqlite"
    proc = subprocess.Popen(
        [sys.executable, "-m", "ballbot_lab", "sweep", "slow.toml", "--jobs", "1", "--no-progress"],
        cwd=workdir,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,  # its own process group, as a terminal's foreground job has
    )
    # The coordinator claims a run (running) before it starts the run's worker.
    wait_for(lambda: "running" in {s[0] for s in statuses(db).values()})
    assert not workers(proc.pid), "too late: a worker already runs (the server finished importing)"
    os.killpg(proc.pid, signal.SIGINT)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, err
    assert "Traceback" not in err and "KeyboardInterrupt" not in err, err
    after = {s[0] for s in statuses(db).values()}
    assert "running" not in after and "interrupted" in after, after


def test_a_worker_that_cannot_be_started_fails_its_claimed_run(tmp_path, monkeypatch):
    from ballbot_lab.core.spec import canonical_json, run_id
    from ballbot_lab.dispatch import local
    from ballbot_lab.dispatch.core import Task
    from ballbot_lab.falls.spec import FreeFallSpec
    from ballbot_lab.store import open_store
    from ballbot_lab.store import runs as store_runs

    def no_worker(*args, **kwargs):
        raise OSError("no more processes")

    monkeypatch.setattr(local, "_start", no_worker)
    spec = FreeFallSpec(episodes=1)
    with open_store(str(tmp_path / "results.sqlite")) as store:
        with store.session() as s:
            store_runs.register_run(s, run_id(spec), spec.kind, canonical_json(spec))
        outcome = local.run_tasks(store, [Task(run_id(spec), spec)], tmp_path / "runs", progress=False)
        with store.session() as s:
            record = store_runs.get_run(s, run_id(spec))
    assert outcome.failed == 1 and record is not None and record.status == "failed"  # not left `running`
    assert "could not be started" in (record.error or "") and "no more processes" in (record.error or "")
