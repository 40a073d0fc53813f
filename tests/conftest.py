"""Shared fixtures: a database URL on each dialect (SQLite file, real PostgreSQL), a local Ray cluster.

PostgreSQL tests need a server: BALLBOT_LAB_TEST_PG is the SQLAlchemy URL of one where we may
create databases (`.ci/run` starts one with scripts/test-postgres.sh; locally:
`eval "$(scripts/test-postgres.sh start)"`). Without it they are skipped, saying so. Each test
gets a database of its own, dropped afterwards.
"""

from __future__ import annotations

import os
import uuid
from collections.abc import Iterator
from pathlib import Path

import pytest

PG_ENV = "BALLBOT_LAB_TEST_PG"


def pytest_addoption(parser: pytest.Parser) -> None:
    parser.addoption(
        "--warp-device",
        default="cpu",
        help="Device of the MuJoCo Warp engine tests (tests/test_warp_engine.py): cpu (default), cuda or cuda:N.",
    )


@pytest.fixture(scope="session")
def pg_server() -> str:
    url = os.environ.get(PG_ENV)
    if not url and os.environ.get("CI"):
        pytest.fail(f"{PG_ENV} is not set: .ci/run starts a PostgreSQL server and must export it")
    if not url:
        pytest.skip(f"PostgreSQL variant: set {PG_ENV} to a server's URL (scripts/test-postgres.sh start)")
    pytest.importorskip("psycopg", reason="PostgreSQL variant: pip install 'ballbot-lab[postgres]'")
    return url


@pytest.fixture
def pg_url(pg_server: str) -> Iterator[str]:
    """The URL of a new, empty PostgreSQL database, dropped after the test."""
    from sqlalchemy import create_engine, text
    from sqlalchemy.engine import make_url

    name = f"t_{uuid.uuid4().hex[:12]}"
    admin = create_engine(pg_server, isolation_level="AUTOCOMMIT")
    try:
        with admin.connect() as c:
            c.execute(text(f'CREATE DATABASE "{name}"'))
        yield make_url(pg_server).set(database=name).render_as_string(hide_password=False)
        with admin.connect() as c:
            c.execute(text(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)'))
    finally:
        admin.dispose()


@pytest.fixture(params=["sqlite", "postgresql"])
def db_url(request: pytest.FixtureRequest, tmp_path: Path) -> str:
    """A fresh results database URL: a SQLite file, then a PostgreSQL database."""
    if request.param == "sqlite":
        return str(tmp_path / "results.sqlite")
    return request.getfixturevalue("pg_url")


@pytest.fixture(scope="session")
def ray_cluster() -> Iterator[object]:
    """A real local Ray cluster of 2 CPUs, started once per test session."""
    ray = pytest.importorskip("ray", reason="Ray executor: pip install 'ballbot-lab[ray]'")
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False, configure_logging=False)
    yield ray
    ray.shutdown()
