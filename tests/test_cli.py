"""The command line through Typer's CliRunner: the tour of the README, and bad input."""

from __future__ import annotations

import gc
import hashlib
import json
import sqlite3
from pathlib import Path

import pytest
from typer.testing import CliRunner

from ballbot_lab.cli.main import app
from ballbot_lab.store.models import SCHEMA_VERSION

REPO = Path(__file__).resolve().parents[1]
SWEEP = """
name = "tiny"
kind = "freefall"
seeds = [0, 1]
[base]
episodes = 3
[grid]
arms = ["along", "left_bent"]
"""


@pytest.fixture()
def runner(tmp_path, monkeypatch) -> CliRunner:
    monkeypatch.chdir(tmp_path)
    (tmp_path / "tiny.toml").write_text(SWEEP)
    return CliRunner()


def invoke(runner: CliRunner, *args: str):
    return runner.invoke(app, list(args), catch_exceptions=False)


def run_count(db: Path) -> int:
    con = sqlite3.connect(db)
    try:
        return con.execute("SELECT count(*) FROM runs").fetchone()[0]
    finally:
        con.close()


def test_freefall_one_off_is_stored_and_reused(runner, tmp_path):
    first = invoke(runner, "freefall", "--arms", "along", "--episodes", "3")
    assert first.exit_code == 0, first.output
    assert "3 episodes stored" in first.output
    assert (tmp_path / "results.sqlite").exists()
    again = invoke(runner, "freefall", "--arms", "along", "--episodes", "3")
    assert again.exit_code == 0
    runs = json.loads(invoke(runner, "runs", "--format", "json").output)
    assert len(runs) == 1 and runs[0]["status"] == "done" and runs[0]["attempts"] == 1


def test_sweep_tour(runner, tmp_path):
    dry = invoke(runner, "sweep", "tiny.toml", "--dry-run")
    assert dry.exit_code == 0 and dry.output.count(" new ") == 4
    assert not (tmp_path / "results.sqlite").exists()  # a dry run writes nothing
    assert invoke(runner, "sweep", "tiny.toml", "--no-progress").exit_code == 0
    dry = invoke(runner, "sweep", "tiny.toml", "--dry-run")
    assert dry.output.count(" done ") == 4

    runs = json.loads(invoke(runner, "runs", "--format", "json").output)
    assert {r["status"] for r in runs} == {"done"} and {r["sweep"] for r in runs} == {"tiny"}
    assert set(runs[0]) >= {"id", "sweep", "kind", "status", "attempts", "started_at", "ended_at", "error"}
    shown = invoke(runner, "show", runs[0]["id"][:6])
    assert shown.exit_code == 0
    assert "worst_episode_fz" in shown.output and "max_fz_worst_env" in shown.output
    assert "mujoco 4.0" in shown.output
    status = invoke(runner, "status")
    assert status.exit_code == 0 and "tiny" in status.output

    table = invoke(runner, "report", "--table", "freefall")
    assert table.exit_code == 0
    assert "along" in table.output and "excluded from the metrics" in table.output
    assert "right_bent: no free-fall runs stored; run `ballbot-lab sweep sweeps/freefall.toml`" in table.output
    csv = invoke(runner, "report", "--table", "freefall", "--format", "csv", "--paper").output
    assert csv.splitlines()[0].startswith("Arms,Physics,Episodes")
    assert "8.04e3 N" in csv  # the thesis' Table 3.5 free fall, beside ours
    latex = invoke(runner, "report", "--table", "freefall", "--format", "latex").output
    assert r"\toprule" in latex and r"\bottomrule" in latex
    markdown = invoke(runner, "report", "--table", "freefall", "--format", "markdown").output
    assert "| Arms |" in markdown and r"Max \|\|F\|\| (global)" in markdown

    info = invoke(runner, "db", "info")
    assert info.exit_code == 0 and f"schema_version: {SCHEMA_VERSION}" in info.output
    assert invoke(runner, "db", "upgrade").exit_code == 0


def test_report_numbers_come_from_the_database(runner, tmp_path):
    invoke(runner, "sweep", "tiny.toml", "--no-progress")
    con = sqlite3.connect(tmp_path / "results.sqlite")
    fz = sorted(
        v
        for (v,) in con.execute(
            "SELECT e.max_fz FROM freefall_episodes e JOIN runs r ON r.id = e.run_id "
            'WHERE r.spec_json LIKE \'%"arms":"along"%\''
        )
    )
    con.close()
    csv = invoke(runner, "report", "--table", "freefall", "--format", "csv").output
    along = next(line for line in csv.splitlines() if line.startswith("along,"))
    assert f"{max(fz):.2e}".replace("e+0", "e") + " N" in along
    assert f"{min(fz):.2e}".replace("e+0", "e") + " N" in along


@pytest.mark.parametrize(
    "args, needle",
    [
        (["sweep", "missing.toml"], "does not exist"),
        (["freefall", "--arms", "alng"], "did you mean 'along'"),
        (["freefall", "--episodes", "0"], "episodes must be at least 1"),
        (["freefall", "--physics-hz", "-5"], "physics.hz must be in"),
        (["report", "--table", "3.55"], "unknown table"),
        (["report", "--format", "pdf"], "--format 'pdf'"),
        (["runs", "--status", "finished"], "--status 'finished'"),
        (["runs"], "does not exist"),
        (["show", "abc"], "does not exist"),
        (["freefall", "--db", "mysql+nodriver://x/y"], "mysql+nodriver://x/y"),
    ],
)
def test_bad_input_exits_2_with_a_message(runner, args, needle):
    result = runner.invoke(app, args)
    assert result.exit_code == 2, result.output
    assert needle in result.output


def test_bad_sweep_key_writes_nothing(runner, tmp_path):
    assert invoke(runner, "sweep", "tiny.toml", "--no-progress").exit_code == 0
    db = tmp_path / "results.sqlite"
    before = run_count(db)
    (tmp_path / "bad.toml").write_text("[grid]\narmz = ['along']\n")
    result = runner.invoke(app, ["sweep", "bad.toml"])
    assert result.exit_code == 2
    assert "unknown key grid.armz (did you mean 'arms'?)" in result.output and "line 2" in result.output
    assert run_count(db) == before


def test_not_a_database_is_refused_and_left_untouched(runner, tmp_path):
    notes = tmp_path / "notes.txt"
    notes.write_text("my lab notes\n" * 100)
    digest = hashlib.sha256(notes.read_bytes()).hexdigest()
    result = runner.invoke(app, ["sweep", "tiny.toml", "--db", str(notes)])
    assert result.exit_code == 2 and "notes.txt" in result.output
    assert hashlib.sha256(notes.read_bytes()).hexdigest() == digest


def test_newer_schema_is_refused_and_nothing_is_written(runner, tmp_path):
    assert invoke(runner, "freefall", "--episodes", "2").exit_code == 0
    db = tmp_path / "results.sqlite"
    con = sqlite3.connect(db)
    con.execute("UPDATE schema_info SET version = 99")
    con.commit()
    con.close()
    result = runner.invoke(app, ["sweep", "tiny.toml"])
    assert result.exit_code == 2 and "99" in result.output
    assert run_count(db) == 1


def test_every_command_has_help_with_an_example(runner):
    for command in (
        ["sweep"],
        ["freefall"],
        ["train"],
        ["evaluate"],
        ["render"],
        ["cluster"],
        ["runs"],
        ["show"],
        ["status"],
        ["report"],
        ["export"],
        ["db", "info"],
        ["db", "check"],
        ["db", "upgrade"],
        ["bench", "freefall"],
        ["bench", "train"],
        ["bench", "executors"],
    ):
        result = invoke(runner, *command, "--help")
        assert result.exit_code == 0, command
        assert "Example: ballbot-lab" in result.output, command
    readme = (REPO / "README.md").read_text()
    for name in (
        "sweep",
        "freefall",
        "train",
        "evaluate",
        "render",
        "cluster",
        "runs",
        "show",
        "status",
        "report",
        "db info",
        "db check",
        "db upgrade",
        "bench freefall",
        "bench train",
        "bench executors",
    ):
        assert f"ballbot-lab {name}" in readme, name


def test_help_shows_the_toml_tables_it_names(runner):
    # Typer reads help as Rich markup, where an unescaped "[grid]" is a style tag and disappears.
    sweep = invoke(runner, "sweep", "--help").output
    assert all(word in sweep for word in ("[base]", "[grid]", "[[cases]]", "seeds")), sweep
    train = invoke(runner, "train", "--help").output
    assert all(word in train for word in ("[sim]", "[reward]", "[ppo]", "[eval]")), train


def test_dry_run_shows_every_factor_a_case_or_the_grid_sets(runner, tmp_path):
    (tmp_path / "cases.toml").write_text(
        """
name = "cases"
kind = "freefall"
[grid]
episodes = [10, 3]
[[cases]]
arms = "along"
[[cases]]
arms = "both_bent"
count_ball = false
"""
    )
    lines = invoke(runner, "sweep", "cases.toml", "--dry-run").output.splitlines()[1:]
    assert len(lines) == 4
    # episodes = 10 and count_ball = false are the defaults, shown since the sweep sets them
    assert sum("episodes=10 " in line for line in lines) == 2 and all("episodes=" in line for line in lines)
    assert sum("count_ball=False" in line for line in lines) == 2
    # chapter 5: the capsule runs set paradigm = "aniso_capsules", the default paradigm
    ch5 = invoke(runner, "sweep", str(REPO / "sweeps" / "ch5.toml"), "--dry-run").output
    capsules = [line for line in ch5.splitlines() if "paradigm=aniso_capsules" in line]
    assert len(capsules) == 2 and sum("controller=lqr" in line for line in capsules) == 1, ch5


def test_bench_freefall_prints_the_ratio(runner):
    result = invoke(runner, "bench", "freefall", "--nsim", "4", "--seconds", "0.2", "--repeats", "1")
    assert result.exit_code == 0
    assert "ratio" in result.output and "bare Batch loop" in result.output


def test_force_reruns_done_runs_and_retry_failed_leaves_done_ones(runner):
    assert invoke(runner, "sweep", "tiny.toml", "--no-progress").exit_code == 0
    first = {r["id"]: r for r in json.loads(invoke(runner, "runs", "--format", "json").output)}
    assert invoke(runner, "sweep", "tiny.toml", "--retry-failed", "--no-progress").exit_code == 0
    same = {r["id"]: r for r in json.loads(invoke(runner, "runs", "--format", "json").output)}
    assert same == first
    assert invoke(runner, "sweep", "tiny.toml", "--force", "--no-progress").exit_code == 0
    forced = {r["id"]: r for r in json.loads(invoke(runner, "runs", "--format", "json").output)}
    assert forced.keys() == first.keys()
    assert all(r["status"] == "done" and r["attempts"] == 2 for r in forced.values())
    shown = invoke(runner, "show", next(iter(forced)))
    assert shown.output.count("  episode ") == 3  # the old results were replaced, not added to


def test_bench_train_prints_the_ratio_and_the_split(runner):
    result = invoke(
        runner, "bench", "train", "--num-envs", "8", "--horizon", "4", "--steps", "2", "--iterations", "1",
        "--policy-seed", "3",
    )  # fmt: skip
    assert result.exit_code == 0, result.output
    assert "ratio to the bare engine" in result.output and "ratio to the loop's own physics" in result.output
    assert "seed 3" in result.output and "simulation" in result.output and "learning" in result.output
    assert runner.invoke(app, ["bench", "train", "--control-hz", "30"]).exit_code == 2


def test_a_chapter_4_sweep_without_its_clustering_stops_before_any_run(runner, tmp_path):
    (tmp_path / "ch4.toml").write_text('kind = "ch4_policy"\n[base]\nmethod = "single"\nclustering = "k7"\n')
    result = runner.invoke(app, ["sweep", "ch4.toml"])
    assert result.exit_code == 2
    assert "k7" in result.output and "ballbot-lab cluster --k 7" in result.output
    assert not (tmp_path / "results.sqlite").exists()  # refused before the database was created


def listing(folder: Path) -> dict[str, str]:
    """Every file under `folder` with its SHA-256 (what a refused command must leave as it was)."""
    return {
        str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(folder.rglob("*"))
        if p.is_file()
    }


def damage(db: Path) -> None:
    """16 KB of garbage written into the middle of a database file, once every connection the
    commands run here left open is closed (and so the file holds everything, no -wal beside it)."""
    gc.collect()
    assert not db.with_name(db.name + "-wal").exists()
    data = bytearray(db.read_bytes())
    middle = len(data) // 2
    data[middle : middle + 16384] = bytes((i * 7919) % 251 for i in range(16384))
    db.write_bytes(bytes(data))


def test_a_damaged_database_is_never_written_and_db_info_and_db_check_say_so(runner, tmp_path):
    assert invoke(runner, "sweep", "tiny.toml", "--no-progress").exit_code == 0
    (tmp_path / "more.toml").write_text(SWEEP.replace('"tiny"', '"more"').replace("[0, 1]", "[7, 8]"))
    db = tmp_path / "results.sqlite"
    damage(db)
    before = listing(tmp_path)
    for args in (["sweep", "more.toml", "--no-progress"], ["freefall", "--episodes", "2"], ["db", "upgrade"]):
        result = runner.invoke(app, args)
        assert result.exit_code == 2, (args, result.output)
        assert "results.sqlite is damaged" in result.output and len(result.output.strip().splitlines()) == 1
    for args in (["db", "info"], ["db", "check"]):
        result = runner.invoke(app, args)
        assert result.exit_code == 2 and "is damaged" in result.output, (args, result.output)
    # Reading commands: what they read is shown, a damaged page they meet is one line and exit 2.
    for args in (["runs"], ["status"], ["show", "x"], ["report", "--table", "freefall"]):
        result = runner.invoke(app, args)
        assert result.exception is None or isinstance(result.exception, SystemExit), (args, result.output)
        assert result.exit_code in (0, 2), (args, result.output)
    gc.collect()
    assert listing(tmp_path) == before


def test_db_check_says_ok_for_a_sound_database(runner, tmp_path):
    assert invoke(runner, "freefall", "--episodes", "2").exit_code == 0
    result = invoke(runner, "db", "check")
    assert result.exit_code == 0 and result.output.strip().endswith(": ok")
    assert "quick_check: ok" in invoke(runner, "db", "info").output


def test_refused_commands_leave_the_folder_as_it_was(runner, tmp_path):
    assert invoke(runner, "freefall", "--episodes", "2").exit_code == 0
    rid = json.loads(invoke(runner, "runs", "--format", "json").output)[0]["id"]
    con = sqlite3.connect(tmp_path / "results.sqlite")
    con.execute("UPDATE schema_info SET version = 99")
    con.commit()
    con.close()
    gc.collect()  # the connections the commands above left open in this process
    before = listing(tmp_path)
    assert not [name for name in before if name.endswith(("-wal", "-shm"))]
    for args in (
        ["runs"],
        ["show", rid],
        ["status"],
        ["report", "--table", "freefall"],
        ["db", "info"],
        ["db", "check"],
        ["db", "upgrade"],
        ["sweep", "tiny.toml", "--no-progress"],
        ["sweep", "tiny.toml", "--dry-run"],
        ["freefall", "--episodes", "2"],
        ["evaluate", rid],
        ["render", rid, "--out", "f.mp4"],
    ):
        result = runner.invoke(app, args)
        assert result.exit_code == 2 and "schema version 99" in result.output, (args, result.output)
        assert listing(tmp_path) == before, args


def _unprivileged() -> list[str]:
    """A command prefix under which file permissions apply: root ignores them unless it gives up
    CAP_DAC_OVERRIDE (and CAP_DAC_READ_SEARCH), which setpriv does."""
    import os
    import shutil

    if os.geteuid() != 0:
        return []
    if shutil.which("setpriv") is None:
        pytest.skip("running as root without setpriv: file permissions cannot be made to apply")
    return ["setpriv", "--bounding-set=-dac_override,-dac_read_search"]


def test_a_read_only_database_is_read_and_writing_commands_say_read_only(runner, tmp_path):
    import os
    import subprocess
    import sys

    assert invoke(runner, "sweep", "tiny.toml", "--no-progress").exit_code == 0
    rid = json.loads(invoke(runner, "runs", "--format", "json").output)[0]["id"]
    db = tmp_path / "results.sqlite"
    prefix = _unprivileged()
    env = {**os.environ, "PYTHONPATH": str(REPO)}

    def cli(*args: str) -> subprocess.CompletedProcess:
        return subprocess.run(
            [*prefix, sys.executable, "-m", "ballbot_lab", *args],
            cwd=tmp_path,
            env=env,
            capture_output=True,
            text=True,
            timeout=300,
        )

    gc.collect()  # the connections the commands above left open in this process: no -wal now
    reads = {
        "file": (["runs"], ["show", rid], ["status"], ["report", "--table", "freefall"], ["db", "info"]),
        "folder": (["runs"],),
    }
    writes = {
        "file": (["sweep", "tiny.toml", "--force", "--no-progress"], ["freefall", "--episodes", "2"]),
        "folder": (["freefall", "--episodes", "2"],),
    }
    for locked in ("file", "folder"):
        (tmp_path if locked == "folder" else db).chmod(0o555 if locked == "folder" else 0o444)
        try:
            before = listing(tmp_path)
            for args in reads[locked]:
                result = cli(*args)
                assert result.returncode == 0, (locked, args, result.stderr)
                assert args != ["runs"] or rid in result.stdout
            for args in writes[locked]:
                result = cli(*args)
                assert result.returncode == 2 and "read-only" in result.stderr, (locked, args, result.stderr)
            assert listing(tmp_path) == before, locked
        finally:
            tmp_path.chmod(0o755)
            db.chmod(0o644)
