"""Results database: opening and checking, migrations, repository round trips, concurrency."""

from __future__ import annotations

import json
import math
import sqlite3
import subprocess
import sys
import textwrap
import time
from collections.abc import Iterator
from contextlib import contextmanager
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import pytest
from sqlalchemy import inspect as sa_inspect
from sqlalchemy import text

from ballbot_lab.core.errors import UserError
from ballbot_lab.store import (
    SCHEMA_VERSION,
    ArtifactRecord,
    EpisodeRow,
    Store,
    add_artifact,
    add_freefall_episodes,
    add_metrics,
    claim_run,
    fail_run,
    finish_run,
    freefall_episodes,
    get_metrics,
    get_run,
    heartbeat,
    info,
    interrupt_runs,
    list_artifacts,
    list_runs,
    list_sweeps,
    normalize_url,
    open_store,
    register_run,
    register_runs,
    requeue,
    requeue_stale,
    resolve_run,
    stale_runs,
    status_counts,
    upgrade,
    upsert_sweep,
)
from ballbot_lab.store.models import Base

SHA = "ab" * 32


def spec(**kw: object) -> str:
    return json.dumps(kw, sort_keys=True, separators=(",", ":"))


@pytest.fixture
def store(db_url: str) -> Iterator[Store]:
    """An open store on SQLite, then on PostgreSQL (tests/conftest.py)."""
    st = open_store(db_url)
    yield st
    st.close()


def one_run(store: Store, run_id: str = "r1", kind: str = "freefall") -> str:
    with store.session() as s:
        register_run(s, run_id, kind, spec(id=run_id))
    return run_id


def episode(n: int, **kw: object) -> EpisodeRow:
    values: dict[str, object] = dict(
        episode=n,
        seed=100 + n,
        arms="down",
        duration=1.5,
        on_ground=True,
        flagged=False,
        flag_reason=None,
        max_force_norm=900.0 + n,
        max_fz=800.0 + n,
        max_fz_body="torso",
        max_fz_body_id=3,
        max_fz_time=0.42,
        max_joint_yank=12.5,
        max_momentum_change=3.25,
        ball_max_fz=450.0,
        impact_time=0.4,
        body_max_fz={"torso": 800.0 + n, "ball": 450.0},
    )
    values.update(kw)
    return EpisodeRow(**values)  # type: ignore[arg-type]


# --------------------------------------------------------------------------- URLs and opening


def test_normalize_url(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)
    assert normalize_url("results.sqlite") == f"sqlite:///{tmp_path}/results.sqlite"
    assert normalize_url("sqlite:///x.sqlite") == "sqlite:///x.sqlite"
    pg = "postgresql+psycopg://user:pw@host:5432/lab"
    assert normalize_url(pg) == pg
    assert normalize_url(normalize_url("a.sqlite")) == normalize_url("a.sqlite")
    for bad in ("postgresql+nodriver://u:secret@h/db", "nosuchdb://h/db", "://nothing"):
        with pytest.raises(UserError) as err:
            normalize_url(bad)
        assert "secret" not in str(err.value)
        assert bad.split("://")[0] in str(err.value) or "nothing" in str(err.value)


def test_bare_path_is_the_sqlite_url(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)
    with open_store("bare.sqlite") as st:
        assert st.url == f"sqlite:///{tmp_path / 'bare.sqlite'}"
        with st.session() as s:
            upsert_sweep(s, "sw", "sweeps/sw.toml", "x = 1")
    with open_store(f"sqlite:///{tmp_path / 'bare.sqlite'}", create=False) as st, st.session() as s:
        assert [w.name for w in list_sweeps(s)] == ["sw"]


def test_new_database_is_at_head(tmp_path: Path) -> None:
    from alembic.autogenerate import compare_metadata
    from alembic.runtime.migration import MigrationContext

    with open_store(str(tmp_path / "new.sqlite")) as st:
        with st.engine.connect() as conn:
            assert conn.execute(text("SELECT version FROM schema_info")).scalar() == SCHEMA_VERSION
            assert conn.execute(text("PRAGMA journal_mode")).scalar() == "wal"
            assert conn.execute(text("PRAGMA foreign_keys")).scalar() == 1
            assert conn.execute(text("PRAGMA busy_timeout")).scalar() == 30000
            mc = MigrationContext.configure(conn, opts={"compare_type": True})
            # The hand-written migration creates exactly what models.py declares.
            assert compare_metadata(mc, Base.metadata) == []
        assert info(st).alembic_revision == "0005"


def test_migrations_apply_to_postgresql(pg_url: str) -> None:
    from alembic.autogenerate import compare_metadata
    from alembic.runtime.migration import MigrationContext

    assert upgrade(pg_url) == (0, SCHEMA_VERSION)
    assert upgrade(pg_url) == (SCHEMA_VERSION, SCHEMA_VERSION)
    with open_store(pg_url, create=False) as st:
        with st.engine.connect() as conn:
            mc = MigrationContext.configure(conn, opts={"compare_type": True})
            assert compare_metadata(mc, Base.metadata) == []
        facts = info(st)
        assert (facts.dialect, facts.alembic_revision, facts.schema_version) == ("postgresql", "0005", SCHEMA_VERSION)


def test_postgresql_errors_name_the_problem(pg_url: str) -> None:
    from sqlalchemy.engine import make_url

    with pytest.raises(UserError, match=r"cannot open database .*nosuchdb_x"):
        open_store(make_url(pg_url).set(database="nosuchdb_x").render_as_string(hide_password=False))
    with pytest.raises(UserError, match="no ballbot-lab tables"):
        open_store(pg_url, create=False)


def test_missing_file_without_create(tmp_path: Path) -> None:
    path = tmp_path / "nope.sqlite"
    with pytest.raises(UserError, match="nope.sqlite"):
        open_store(str(path), create=False)
    assert not path.exists()


def test_empty_files_are_initialised(tmp_path: Path) -> None:
    zero = tmp_path / "zero.sqlite"
    zero.touch()
    empty = tmp_path / "empty.sqlite"
    sqlite3.connect(empty).close()
    for path in (zero, empty):
        with open_store(str(path)) as st:
            assert info(st).schema_version == SCHEMA_VERSION


def test_text_file_is_refused_untouched(tmp_path: Path) -> None:
    path = tmp_path / "notes.sqlite"
    path.write_bytes(b"these are my notes, not a database\n" * 10)
    before = path.read_bytes()
    for create in (True, False):
        with pytest.raises(UserError, match=r"notes.sqlite is not a ballbot-lab database"):
            open_store(str(path), create=create)
        with pytest.raises(UserError, match="not a ballbot-lab database"):
            upgrade(str(path))
    assert path.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["notes.sqlite"]


def test_foreign_database_is_refused_untouched(tmp_path: Path) -> None:
    path = tmp_path / "other.sqlite"
    conn = sqlite3.connect(path)
    conn.execute("CREATE TABLE customers (id INTEGER PRIMARY KEY, name TEXT)")
    conn.execute("INSERT INTO customers VALUES (1, 'x')")
    conn.commit()
    conn.close()
    before = path.read_bytes()
    with pytest.raises(UserError, match=r"other.sqlite is not a ballbot-lab database.*customers"):
        open_store(str(path))
    with pytest.raises(UserError, match="customers"):
        upgrade(str(path))
    assert path.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["other.sqlite"]


def test_newer_schema_is_refused_untouched(tmp_path: Path) -> None:
    path = tmp_path / "future.sqlite"
    open_store(str(path)).close()
    conn = sqlite3.connect(path)
    conn.execute("UPDATE schema_info SET version = 99")
    conn.commit()
    conn.close()
    before = path.read_bytes()
    message = rf"schema version 99, newer than this ballbot-lab \({SCHEMA_VERSION}\)"
    with pytest.raises(UserError, match=message):
        open_store(str(path))
    with pytest.raises(UserError, match=message):
        upgrade(str(path))
    assert path.read_bytes() == before
    conn = sqlite3.connect(path)
    assert conn.execute("SELECT version FROM schema_info").fetchall() == [(99,)]
    conn.close()


def test_older_schema_asks_for_upgrade(tmp_path: Path) -> None:
    path = tmp_path / "old.sqlite"
    open_store(str(path)).close()
    conn = sqlite3.connect(path)
    conn.execute("UPDATE schema_info SET version = 0")
    conn.commit()
    conn.close()
    with pytest.raises(UserError, match="ballbot-lab db upgrade"):
        open_store(str(path))
    assert upgrade(str(path)) == (0, SCHEMA_VERSION)
    open_store(str(path), create=False).close()


def test_upgrade_fresh_file(tmp_path: Path) -> None:
    path = tmp_path / "fresh.sqlite"
    assert upgrade(str(path)) == (0, SCHEMA_VERSION)
    assert upgrade(str(path)) == (SCHEMA_VERSION, SCHEMA_VERSION)
    with open_store(str(path), create=False) as st:
        assert info(st).schema_version == SCHEMA_VERSION


def test_session_rolls_back_on_error(store: Store) -> None:
    with pytest.raises(RuntimeError), store.session() as s:
        upsert_sweep(s, "gone", "p", "t")
        raise RuntimeError
    with store.session() as s:
        assert list_sweeps(s) == []


# --------------------------------------------------------------------------- sweeps and runs


def test_sweeps_and_runs_round_trip(store: Store) -> None:
    with store.session() as s:
        a = upsert_sweep(s, "a", "sweeps/a.toml", "[a]")
        assert upsert_sweep(s, "a", "sweeps/a2.toml", "[a2]") == a
        b = upsert_sweep(s, "b", "sweeps/b.toml", "[b]")
        register_runs(s, a, [("r1", "freefall", spec(n=1)), ("r2", "freefall", spec(n=2))])
        register_runs(s, b, [("r3", "train", spec(n=3)), ("r2", "freefall", spec(n=2))])
        register_run(s, "solo", "evaluate", spec(n=9))
    with store.session() as s:
        sweeps = list_sweeps(s)
        assert [(w.name, w.source_path) for w in sweeps] == [("a", "sweeps/a2.toml"), ("b", "sweeps/b.toml")]
        assert sweeps[0].counts == {"queued": 2, "running": 0, "done": 0, "failed": 0, "interrupted": 0}
        assert sweeps[0].created_at.tzinfo is not None

        r2 = get_run(s, "r2")
        assert r2 is not None
        assert (r2.kind, r2.spec, r2.status, r2.attempts, r2.sweeps) == ("freefall", {"n": 2}, "queued", 0, ("a", "b"))
        assert r2.created_at.tzinfo == UTC and r2.versions is None
        assert get_run(s, "missing") is None

        assert [r.id for r in list_runs(s, sweep="a")] == ["r1", "r2"]
        assert [r.id for r in list_runs(s, sweep="b")] == ["r3", "r2"]  # by position in the sweep
        assert [r.id for r in list_runs(s)] == ["r1", "r2", "r3", "solo"]
        assert [r.id for r in list_runs(s, kind="train")] == ["r3"]
        assert list_runs(s, status="done") == []
        assert status_counts(s)["queued"] == 4
        assert status_counts(s, "b")["queued"] == 2
        with pytest.raises(UserError, match="did you mean 'a'"):
            list_runs(s, sweep="aa")
        with pytest.raises(UserError, match="unknown run status"):
            list_runs(s, status="finished")

    # Same id, other spec: a bug in computing ids, refused loudly.
    with store.session() as s, pytest.raises(ValueError, match="r1"):
        register_run(s, "r1", "freefall", spec(n=100))


def test_registering_again_keeps_status_and_results(store: Store) -> None:
    with store.session() as s:
        a = upsert_sweep(s, "a", "a.toml", "")
        register_runs(s, a, [("r1", "freefall", spec(n=1)), ("r2", "freefall", spec(n=2))])
        assert claim_run(s, "r1", host="h", pid=1)
        add_metrics(s, "r1", [("m", 0, 1.0)])
        assert finish_run(s, "r1", versions={"mujoco": "4.0.1"}, run_dir="runs/r1")
    with store.session() as s:
        b = upsert_sweep(s, "b", "b.toml", "")
        register_runs(s, b, [("r1", "freefall", spec(n=1))])
        # The sweep file changed: its membership follows it; r2 stays stored.
        register_runs(s, a, [("r3", "freefall", spec(n=3)), ("r1", "freefall", spec(n=1))])
    with store.session() as s:
        r1 = get_run(s, "r1")
        assert r1 is not None and r1.status == "done" and r1.sweeps == ("a", "b")
        assert get_metrics(s, "r1") == [("m", 0, 1.0)]
        assert [r.id for r in list_runs(s, sweep="a")] == ["r3", "r1"]
        assert get_run(s, "r2") is not None
        assert len(list_runs(s)) == 3


def test_resolve_run(store: Store) -> None:
    with store.session() as s:
        for run_id in ("abc123", "abd456", "ff00"):
            register_run(s, run_id, "freefall", spec(id=run_id))
        assert resolve_run(s, "ff").id == "ff00"
        assert resolve_run(s, "abc123").id == "abc123"
        assert resolve_run(s, " abd").id == "abd456"
        with pytest.raises(UserError, match=r"ambiguous.*abc123.*abd456"):
            resolve_run(s, "ab")
        with pytest.raises(UserError, match="no run"):
            resolve_run(s, "zz")
        with pytest.raises(UserError, match="no run"):
            resolve_run(s, "AB")  # case-sensitive on every dialect


# --------------------------------------------------------------------------- status changes


def test_run_lifecycle(store: Store) -> None:
    one_run(store)
    with store.session() as s:
        assert claim_run(s, "r1", host="node1", pid=42)
    with store.session() as s:
        assert not claim_run(s, "r1", host="node2", pid=7)  # exclusive
        r = get_run(s, "r1")
        assert r is not None
        assert (r.status, r.attempts, r.host, r.pid) == ("running", 1, "node1", 42)
        assert r.started_at is not None and r.heartbeat_at is not None
        first_beat = r.heartbeat_at
    time.sleep(0.01)
    with store.session() as s:
        heartbeat(s, ["r1", "unknown"])
        r = get_run(s, "r1")
        assert r is not None and r.heartbeat_at is not None and r.heartbeat_at > first_beat
    with store.session() as s:
        assert finish_run(s, "r1", versions={"package": "0.1.0"}, run_dir="runs/r1")
        done = get_run(s, "r1")
        assert done is not None and done.status == "done" and done.versions == {"package": "0.1.0"}
    with store.session() as s:
        # A late duplicate changes nothing.
        assert not finish_run(s, "r1", versions={"package": "other"}, run_dir=None)
        assert not fail_run(s, "r1", "late failure")
        assert interrupt_runs(s, ["r1"]) == 0
        assert not claim_run(s, "r1", host="node2", pid=7)
        again = get_run(s, "r1")
        assert again == done


def test_fail_interrupt_and_requeue(store: Store) -> None:
    for run_id in ("q", "f", "i", "d"):
        one_run(store, run_id)
    with store.session() as s:
        for run_id in ("f", "i", "d"):
            assert claim_run(s, run_id, host="h", pid=1)
        assert fail_run(s, "f", "Traceback: boom")
        assert interrupt_runs(s, ["i", "q"]) == 1
        assert finish_run(s, "d", versions={}, run_dir=None)
        assert fail_run(s, "q", "bad spec")  # queued runs can fail too
    with store.session() as s:
        assert {r.id: r.status for r in list_runs(s)} == {"q": "failed", "f": "failed", "i": "interrupted", "d": "done"}
        failed = get_run(s, "f")
        assert failed is not None and failed.error == "Traceback: boom" and failed.ended_at
    with store.session() as s:
        assert claim_run(s, "i", host="h2", pid=2)  # interrupted runs are claimable
        assert get_run(s, "i").attempts == 2  # type: ignore[union-attr]
        assert requeue(s, ["q", "f", "i", "d", "nope"]) == 3  # running "i" is left alone
        assert status_counts(s) == {"queued": 3, "running": 1, "done": 0, "failed": 0, "interrupted": 0}
        f = get_run(s, "f")
        assert f is not None and f.error is None and f.attempts == 1


def test_requeue_done_clears_results(store: Store) -> None:
    one_run(store)
    one_run(store, "other")
    with store.session() as s:
        for run_id in ("r1", "other"):
            assert claim_run(s, run_id, host="h", pid=1)
            add_metrics(s, run_id, [("fz", 0, 1.0), ("fz", 1, 2.0)])
            add_artifact(s, run_id, "worst_episode_fz", f"{run_id}/worst.npz", SHA, 10)
            add_freefall_episodes(s, run_id, [episode(0), episode(1)])
            assert finish_run(s, run_id, versions={"package": "0.1.0"}, run_dir=run_id)
    with store.session() as s:
        assert requeue(s, ["r1"]) == 1
    with store.session() as s:
        r = get_run(s, "r1")
        assert r is not None and r.status == "queued" and r.versions is None and r.run_dir is None
        assert get_metrics(s, "r1") == []
        assert list_artifacts(s, "r1") == []
        assert freefall_episodes(s, ["r1"]) == {"r1": []}
        assert len(get_metrics(s, "other")) == 2
    assert info(store).counts["episode_body_forces"] == 4  # only "other"'s remain
    with store.session() as s:
        # The requeued run runs again and stores fresh results under the same keys.
        assert claim_run(s, "r1", host="h", pid=1)
        add_metrics(s, "r1", [("fz", 0, 5.0)])
        add_freefall_episodes(s, "r1", [episode(0)])


def test_claim_clears_partial_results_of_interrupted_attempt(store: Store) -> None:
    one_run(store)
    with store.session() as s:
        assert claim_run(s, "r1", host="h", pid=1)
        add_metrics(s, "r1", [("loss", 0, 1.0)])
        assert interrupt_runs(s, ["r1"]) == 1
    with store.session() as s:
        assert claim_run(s, "r1", host="h", pid=2)
        assert get_metrics(s, "r1") == []
        add_metrics(s, "r1", [("loss", 0, 0.5)])
        assert get_metrics(s, "r1") == [("loss", 0, 0.5)]


def test_stale_runs_are_requeued_and_their_late_worker_is_fenced_off(store: Store) -> None:
    from datetime import timedelta

    for run_id in ("r1", "r2"):
        one_run(store, run_id)
    with store.session() as s:
        first = claim_run(s, "r1", host="node1", pid=1)
        assert first == 1 and claim_run(s, "r2", host="node1", pid=1) == 1
    later = datetime.now(UTC) + timedelta(seconds=1)
    with store.session() as s:
        assert stale_runs(s, datetime.now(UTC) - timedelta(hours=1)) == []  # both beat just now
        assert [r.id for r in stale_runs(s, later)] == ["r1", "r2"]
        add_metrics(s, "r1", [("partial", 0, 1.0)])
        assert finish_run(s, "r2", versions={}, run_dir=None, attempt=1)
        # Only running runs silent since the cutoff: r2 finished meanwhile and stays done.
        assert requeue_stale(s, ["r1", "r2"], later) == 1
    with store.session() as s:
        r1 = get_run(s, "r1")
        assert r1 is not None and r1.status == "queued" and get_metrics(s, "r1") == []
        assert get_run(s, "r2").status == "done"  # type: ignore[union-attr]
        second = claim_run(s, "r1", host="node2", pid=2)
        assert second == 2
    with store.session() as s:
        # The silent first worker wakes up: none of its writes land on the new claim.
        heartbeat(s, ["r1"], attempt=first)
        assert not finish_run(s, "r1", versions={"late": True}, run_dir=None, attempt=first)
        assert not fail_run(s, "r1", "late failure", attempt=first)
        assert interrupt_runs(s, ["r1"], attempt=first) == 0
        assert get_run(s, "r1").host == "node2"  # type: ignore[union-attr]
        assert finish_run(s, "r1", versions={}, run_dir=None, attempt=second)
        assert get_run(s, "r1").status == "done"  # type: ignore[union-attr]


# --------------------------------------------------------------------------- results


def test_metrics_round_trip(store: Store) -> None:
    import numpy as np

    one_run(store)
    with store.session() as s:
        add_metrics(s, "r1", [("b", 1, 2.5), ("a", 0, np.float32(0.25)), ("b", np.int64(0), -1.0)])
        add_metrics(s, "r1", [("nan", 0, float("nan")), ("inf", 0, float("inf"))])
        add_metrics(s, "r1", [])
    with store.session() as s:
        rows = get_metrics(s, "r1")
        assert rows[:3] == [("a", 0, 0.25), ("b", 0, -1.0), ("b", 1, 2.5)]
        assert rows[3] == ("inf", 0, math.inf)
        assert rows[4][:2] == ("nan", 0) and math.isnan(rows[4][2])
        assert get_metrics(s, "r1", "b") == [("b", 0, -1.0), ("b", 1, 2.5)]
    with pytest.raises(Exception, match="(?i)unique"), store.session() as s:
        add_metrics(s, "r1", [("a", 0, 9.0)])
    with pytest.raises(Exception, match="(?i)foreign key"), store.session() as s:
        add_metrics(s, "no-such-run", [("a", 0, 9.0)])


def test_artifacts_round_trip(store: Store) -> None:
    one_run(store)
    with store.session() as s:
        add_artifact(s, "r1", "worst_episode_fz", "r1/worst_fz.npz", SHA, 1234)
        add_artifact(s, "r1", "config", "r1/config.json", "cd" * 32, 56)
    with store.session() as s:
        assert list_artifacts(s, "r1") == [
            ArtifactRecord("r1", "config", "r1/config.json", "cd" * 32, 56),
            ArtifactRecord("r1", "worst_episode_fz", "r1/worst_fz.npz", SHA, 1234),
        ]


def test_freefall_episodes_round_trip(store: Store) -> None:
    import numpy as np

    one_run(store)
    one_run(store, "r2")
    eps = [
        episode(1),
        episode(0, impact_time=None, on_ground=np.bool_(False), body_max_fz={}),
        episode(2, flagged=True, flag_reason="diverged", max_fz=float("nan")),
    ]
    with store.session() as s:
        add_freefall_episodes(s, "r1", eps)
    with store.session() as s:
        got = freefall_episodes(s, ["r1", "r2"])
    assert list(got) == ["r1", "r2"] and got["r2"] == []
    assert [e.episode for e in got["r1"]] == [0, 1, 2]
    assert got["r1"][0] == episode(0, impact_time=None, on_ground=False, body_max_fz={})
    assert got["r1"][1] == episode(1)
    flagged = got["r1"][2]
    assert flagged.flagged and flagged.flag_reason == "diverged" and math.isnan(flagged.max_fz)
    assert flagged.body_max_fz == {"ball": 450.0, "torso": 802.0}


def test_info_counts(store: Store) -> None:
    with store.session() as s:
        sw = upsert_sweep(s, "a", "a.toml", "")
        register_runs(s, sw, [("r1", "freefall", spec(n=1)), ("r2", "freefall", spec(n=2))])
        assert claim_run(s, "r1", host="h", pid=1)
        add_metrics(s, "r1", [("m", i, float(i)) for i in range(5)])
        add_artifact(s, "r1", "x", "r1/x", SHA, 1)
        add_freefall_episodes(s, "r1", [episode(0)])
        assert finish_run(s, "r1", versions={}, run_dir=None)
    facts = info(store)
    assert facts.dialect == store.engine.dialect.name and facts.schema_version == SCHEMA_VERSION
    assert facts.counts == {
        "sweeps": 1,
        "runs": 2,
        "sweep_runs": 2,
        "metrics": 5,
        "artifacts": 1,
        "freefall_episodes": 1,
        "episode_body_forces": 2,
        # chapter 4 tables: every table of the schema is counted
        "pose_datasets": 0,
        "pose_features": 0,
        "clusterings": 0,
        "cluster_labels": 0,
        "silhouette_scans": 0,
        "calibrations": 0,
        "run_events": 0,
    }
    assert facts.runs_by_status == {"queued": 1, "running": 0, "done": 1, "failed": 0, "interrupted": 0}
    assert (
        (facts.file_size is not None and facts.file_size > 0) if facts.dialect == "sqlite" else facts.file_size is None
    )
    assert facts.url == store.url


def test_info_masks_password() -> None:
    from ballbot_lab.store import mask_url

    assert mask_url("postgresql+psycopg://me:secret@db/lab") == "postgresql+psycopg://me:***@db/lab"


# --------------------------------------------------------------------------- concurrency

_WRITER = textwrap.dedent(
    """
    import sys, time
    from pathlib import Path
    from ballbot_lab.store import open_store, add_metrics
    url, key, go = sys.argv[1], sys.argv[2], Path(sys.argv[3])
    store = open_store(url, create=False)
    (go.parent / f"ready-{key}").touch()
    while not go.exists():
        time.sleep(0.005)
    for step in range(200):  # one transaction per row: as much lock contention as possible
        with store.session() as s:
            add_metrics(s, "shared", [(key, step, float(step))])
        time.sleep(0.001)  # a little work between writes, as a sweep has
    store.close()
    """
)


def test_two_processes_write_concurrently(tmp_path: Path, db_url: str) -> None:
    path = db_url
    with open_store(str(path)) as st, st.session() as s:
        register_run(s, "shared", "freefall", spec(n=0))
    go = tmp_path / "go"
    procs = [
        subprocess.Popen(
            [sys.executable, "-c", _WRITER, str(path), key, str(go)],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        for key in ("p1", "p2")
    ]
    # Start both together, once both are ready, so their transactions really interleave.
    deadline = time.monotonic() + 30
    while not all((tmp_path / f"ready-{key}").exists() for key in ("p1", "p2")):
        assert time.monotonic() < deadline and all(p.poll() is None for p in procs)
        time.sleep(0.005)
    go.touch()
    for p in procs:
        out, err = p.communicate(timeout=60)
        assert p.returncode == 0, err
    with open_store(str(path), create=False) as st, st.session() as s:
        rows = get_metrics(s, "shared")
    for key in ("p1", "p2"):
        assert [(k, step) for k, step, _ in rows if k == key] == [(key, i) for i in range(200)]


def test_two_processes_create_the_same_file(db_url: str) -> None:
    path = db_url
    code = (
        "import sys; from ballbot_lab.store import open_store, upsert_sweep\n"
        "st = open_store(sys.argv[1])\n"
        "with st.session() as s: upsert_sweep(s, sys.argv[2], 'p', 't')\n"
    )
    procs = [
        subprocess.Popen([sys.executable, "-c", code, str(path), name], stderr=subprocess.PIPE, text=True)
        for name in ("one", "two")
    ]
    for p in procs:
        _, err = p.communicate(timeout=60)
        assert p.returncode == 0, err
    with open_store(str(path), create=False) as st, st.session() as s:
        assert sorted(w.name for w in list_sweeps(s)) == ["one", "two"]


def test_timestamps_are_utc(store: Store) -> None:
    before = datetime.now(UTC)
    one_run(store)
    with store.session() as s:
        r = get_run(s, "r1")
    assert r is not None and r.created_at.tzinfo == UTC
    assert before.replace(microsecond=0) <= r.created_at <= datetime.now(UTC)


# --------------------------------------------------------------------------- schema 5: migration 0005

_NAIVE = datetime(2026, 12, 1, 10, 30, 15, 123456)  # as the 0004 code stored it: naive UTC


def _database_at_0004(url: str, root: Path) -> None:
    """A database as the code of schema version 4 left it: Alembic at 0004, a done run whose folder
    lies under the default run root, one whose folder lies elsewhere, a queued one, all with naive
    UTC timestamps (written through plain DateTime columns, as 0004's UTCDateTime did)."""
    import sqlalchemy as sa
    from alembic import command

    from ballbot_lab.store.db import _alembic_config, make_engine

    url = normalize_url(url)
    engine = make_engine(url)
    config = _alembic_config(url)
    meta = sa.MetaData()
    runs = sa.Table(
        "runs",
        meta,
        *(sa.Column(c, sa.String) for c in ("id", "kind", "spec_json", "status", "run_dir", "error")),
        sa.Column("attempts", sa.Integer),
        *(sa.Column(c, sa.DateTime()) for c in ("created_at", "started_at", "ended_at", "heartbeat_at")),
    )
    artifacts = sa.Table(
        "artifacts",
        meta,
        *(sa.Column(c, sa.String) for c in ("run_id", "name", "path", "sha256")),
        sa.Column("size", sa.Integer),
        sa.Column("created_at", sa.DateTime()),
    )
    try:
        with engine.begin() as connection:
            config.attributes["connection"] = connection
            command.upgrade(config, "0004")
            connection.execute(sa.text("DELETE FROM schema_info"))
            connection.execute(sa.text("INSERT INTO schema_info VALUES (4)"))
            common = {"kind": "freefall", "status": "done", "attempts": 1, "created_at": _NAIVE}
            common |= {"started_at": _NAIVE, "ended_at": _NAIVE, "heartbeat_at": _NAIVE}
            connection.execute(
                sa.insert(runs),
                [
                    common | {"id": "inside", "spec_json": spec(n=1), "run_dir": str(root / "inside")},
                    common | {"id": "outside", "spec_json": spec(n=2), "run_dir": "/elsewhere/runs/outside"},
                    common
                    | {"id": "queued", "spec_json": spec(n=3), "status": "queued", "run_dir": None, "attempts": 0}
                    | {"started_at": None, "ended_at": None, "heartbeat_at": None},
                ],
            )
            connection.execute(
                sa.insert(artifacts),
                [
                    {
                        "run_id": "inside",
                        "name": "x",
                        "path": "inside/x.npz",
                        "sha256": SHA,
                        "size": 1,
                        "created_at": _NAIVE,
                    }
                ],
            )
    finally:
        engine.dispose()


def _alembic(url: str, how: str, revision: str, root: Path) -> None:
    from alembic import command

    from ballbot_lab.store.db import _alembic_config, make_engine

    url = normalize_url(url)
    engine, config = make_engine(url), _alembic_config(url)
    config.attributes["run_root"] = str(root)
    try:
        with engine.begin() as connection:
            config.attributes["connection"] = connection
            getattr(command, how)(config, revision)
    finally:
        engine.dispose()


@contextmanager
def _raw(url: str) -> Iterator[Any]:
    from ballbot_lab.store.db import make_engine

    engine = make_engine(normalize_url(url))
    try:
        with engine.connect() as connection:
            yield connection
    finally:
        engine.dispose()


def test_migration_0005_upgrades_a_version_4_database(db_url: str, tmp_path: Path) -> None:
    from alembic.autogenerate import compare_metadata
    from alembic.runtime.migration import MigrationContext

    from ballbot_lab.store import run_events

    root = tmp_path / "runs"
    _database_at_0004(db_url, root)
    with pytest.raises(UserError, match="schema version 4, older"):
        open_store(db_url, create=False)
    assert upgrade(db_url, root) == (4, SCHEMA_VERSION)
    with open_store(db_url, create=False) as st:
        with st.session() as s:
            inside, outside, queued = (get_run(s, i) for i in ("inside", "outside", "queued"))
            assert inside is not None and outside is not None and queued is not None
            # Under the run root: relative, so the database and its runs folder can move together.
            assert inside.run_dir == "inside"
            # Elsewhere: kept, readable where it is, and its history says so.
            assert outside.run_dir == "/elsewhere/runs/outside"
            assert queued.run_dir is None
            events = run_events(s, "outside")
            assert [e.kind for e in events] == ["run_dir_kept_absolute"]
            assert "/elsewhere/runs/outside" in events[0].detail and str(root) in events[0].detail
            assert run_events(s, "inside") == []
            # The naive UTC values of before are read as the same instants, now aware.
            assert inside.created_at == _NAIVE.replace(tzinfo=UTC) and inside.ended_at == _NAIVE.replace(tzinfo=UTC)
            assert queued.started_at is None
            assert list_artifacts(s, "inside")[0].path == "inside/x.npz"
        with st.engine.connect() as conn:
            mc = MigrationContext.configure(conn, opts={"compare_type": True})
            assert compare_metadata(mc, Base.metadata) == []
            if conn.dialect.name == "sqlite":
                raw_at = conn.execute(text("SELECT created_at FROM runs WHERE id = 'inside'")).scalar()
                assert raw_at == "2026-12-01 10:30:15.123456+00:00"
            else:
                kinds = conn.execute(
                    text(
                        "SELECT DISTINCT data_type FROM information_schema.columns WHERE table_schema = 'public' "
                        "AND column_name IN ('created_at', 'started_at', 'ended_at', 'heartbeat_at', 'at')"
                    )
                ).scalars()
                assert list(kinds) == ["timestamp with time zone"]
        assert info(st).alembic_revision == "0005"
    # And back: absolute folders under the same root, naive UTC timestamps, no history table.
    _alembic(db_url, "downgrade", "0004", root)
    with _raw(db_url) as conn:
        rows = {i: (d, at) for i, d, at in conn.execute(text("SELECT id, run_dir, created_at FROM runs"))}
        assert rows["inside"][0] == str(root / "inside") and rows["outside"][0] == "/elsewhere/runs/outside"
        assert {str(at) for _, at in rows.values()} == {"2026-12-01 10:30:15.123456"}
        assert "run_events" not in sa_inspect(conn).get_table_names()


def test_timestamps_are_stored_with_their_zone(db_url: str) -> None:
    url = db_url
    if db_url.startswith("postgresql"):
        # A session in another time zone: the stored instant must not shift with it.
        url += "&" if "?" in db_url else "?"
        url += "options=-c%20TimeZone%3DAsia%2FTokyo"
    before = datetime.now(UTC)
    with open_store(url) as st:
        one_run(st)
        with st.session() as s:
            r = get_run(s, "r1")
            raw = s.execute(text("SELECT created_at FROM runs")).scalar()
        with pytest.raises(Exception, match="naive datetime"), st.session() as s:
            s.execute(Base.metadata.tables["runs"].update().values(created_at=datetime(2026, 1, 1)))
    after = datetime.now(UTC)
    assert r is not None and r.created_at.tzinfo == UTC and before <= r.created_at <= after
    if isinstance(raw, str):  # SQLite: text with the offset written out
        assert raw.endswith("+00:00") and datetime.fromisoformat(raw) == r.created_at
    else:  # PostgreSQL: timestamp with time zone, handed back in the session's zone
        assert raw.utcoffset().total_seconds() == 9 * 3600 and raw == r.created_at
    with open_store(db_url, create=False) as st2, st2.session() as s:
        assert get_run(s, "r1") == r


def test_run_history_round_trip(store: Store) -> None:
    from ballbot_lab.store import add_run_event, run_events

    one_run(store)
    one_run(store, "r2")
    with store.session() as s:
        add_run_event(s, "r1", "trusted_changed_artifact", "first")
        add_run_event(s, "r1", "trusted_changed_artifact", "second")
        assert claim_run(s, "r1", host="h", pid=1)
        assert finish_run(s, "r1", versions={}, run_dir="r1")
        assert requeue(s, ["r1"]) == 1
    with store.session() as s:
        events = run_events(s, "r1")
        # Oldest first, kept through a requeue (the history is not a result of an attempt).
        assert [(e.kind, e.detail) for e in events] == [("trusted_changed_artifact", d) for d in ("first", "second")]
        assert events[0].at.tzinfo == UTC and events[0].at <= events[1].at
        assert run_events(s, "r2") == []
    with pytest.raises(Exception, match="(?i)foreign key"), store.session() as s:
        add_run_event(s, "no-such-run", "x", "y")


# --------------------------------------------------------------------------- damaged, read-only, left files


def _damaged(path: Path) -> bytes:
    """A database of a few hundred KB with 16 KB of garbage written into its middle; its bytes."""
    with open_store(str(path)) as st, st.session() as s:
        register_run(s, "r1", "freefall", spec(n=1))
        add_metrics(s, "r1", [(f"key/{i}", i, float(i)) for i in range(5000)])
    data = bytearray(path.read_bytes())
    middle = len(data) // 2
    data[middle : middle + 16384] = bytes((i * 7919) % 251 for i in range(16384))
    path.write_bytes(bytes(data))
    return bytes(data)


def test_damaged_file_is_refused_for_writing_and_left_as_it_was(tmp_path: Path) -> None:
    from ballbot_lab.store import check

    path = tmp_path / "damaged.sqlite"
    before = _damaged(path)
    for open_it in (lambda: open_store(str(path)), lambda: upgrade(str(path))):
        with pytest.raises(UserError, match=r"damaged.sqlite is damaged: .*nothing was written.*db check"):
            open_it()
    assert path.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["damaged.sqlite"]
    # Reading: info runs quick_check; a query meeting a bad page is a UserError, not a traceback.
    with open_store(str(path), create=False, read_only=True) as st:
        with pytest.raises(UserError, match="is damaged"):
            info(st)
        problems = check(st)
        assert problems and all(isinstance(p, str) for p in problems)
        with pytest.raises(UserError, match="is damaged"), st.session() as s:
            get_metrics(s, "r1")
    assert path.read_bytes() == before


def test_refusals_leave_no_files_beside_the_database(tmp_path: Path) -> None:
    path = tmp_path / "future.sqlite"
    open_store(str(path)).close()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["future.sqlite"]
    conn = sqlite3.connect(path)
    conn.execute("UPDATE schema_info SET version = 99")
    conn.commit()
    conn.close()
    before = path.read_bytes()
    for read_only in (False, True):
        with pytest.raises(UserError, match="newer"):
            open_store(str(path), create=False, read_only=read_only)
    with pytest.raises(UserError, match="newer"):
        upgrade(str(path))
    # No -wal, no -shm: the checks' connection removed what opening the WAL database created.
    assert sorted(p.name for p in tmp_path.iterdir()) == ["future.sqlite"]
    assert path.read_bytes() == before


def test_read_only_store_reads_and_cannot_write(tmp_path: Path) -> None:
    path = tmp_path / "r.sqlite"
    with open_store(str(path)) as st:
        one_run(st)
    with open_store(str(path), create=False, read_only=True) as st:
        assert st.read_only
        with st.session() as s:
            assert [r.id for r in list_runs(s)] == ["r1"]
        with pytest.raises(Exception, match="(?i)readonly|read-only"), st.session() as s:
            register_run(s, "r2", "freefall", spec(n=2))
    with open_store(str(path), create=False) as st, st.session() as s:
        assert [r.id for r in list_runs(s)] == ["r1"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["r.sqlite"]
    with pytest.raises(UserError, match="does not exist"):
        open_store(str(tmp_path / "new.sqlite"), read_only=True)
    assert not (tmp_path / "new.sqlite").exists()


def test_read_only_postgresql_store_cannot_write(pg_url: str) -> None:
    open_store(pg_url).close()
    with open_store(pg_url, create=False, read_only=True) as st:
        with st.session() as s:
            assert list_runs(s) == []
        with pytest.raises(Exception, match="(?i)read-only"), st.session() as s:
            register_run(s, "r1", "freefall", spec(n=1))
