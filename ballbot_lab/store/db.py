"""Opening the results database: URLs, engines, schema checks, migrations.

A database is checked before anything is written to it: a file that is not SQLite, a SQLite
database holding someone else's tables, one at another schema version, a damaged one (``PRAGMA
quick_check``) or one this process may not write is refused with a UserError and left as it was,
its folder too. The checks read through a separate connection that changes nothing (even
switching a SQLite file to WAL mode rewrites its header) and, where the file is writable, opens
it read-write, so that closing it removes the ``-wal`` and ``-shm`` files a read-only connection
would leave beside the file.

Commands that only read open the store with ``read_only``: SQLite connections with
``query_only`` (or ``mode=ro`` where the file may not be written), PostgreSQL sessions whose
transactions are read-only.
"""

from __future__ import annotations

import itertools
import os
import re
import sqlite3
import time
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import TYPE_CHECKING, Any

from sqlalchemy import Engine, create_engine, delete, event, func, insert, inspect, select
from sqlalchemy.engine import URL, Connection, make_url
from sqlalchemy.exc import ArgumentError, DBAPIError, NoSuchModuleError
from sqlalchemy.orm import Session
from sqlalchemy.pool import NullPool, StaticPool

from ballbot_lab.core.errors import UserError
from ballbot_lab.store.models import (
    RUN_STATUSES,
    SCHEMA_VERSION,
    Base,
    Run,
    SchemaInfo,
)

if TYPE_CHECKING:
    from alembic.config import Config

DEFAULT_URL = "sqlite:///results.sqlite"

# Seconds a SQLite connection waits for another writer's lock before failing: long enough that
# two sweeps sharing one file queue up behind each other's short transactions.
_SQLITE_TIMEOUT_S = 30

_SQLITE_MAGIC = b"SQLite format 3\x00"

# Seconds to wait for a PostgreSQL server to answer before calling it unreachable.
_PG_CONNECT_TIMEOUT_S = 10

# Key of the PostgreSQL advisory lock that serialises migrations ("ballbot" in ASCII).
_PG_MIGRATION_LOCK = 0x62616C6C626F74

# Pause between tries of a migration that met "database is locked" (see _migrate).
_LOCKED_RETRY_S = 0.1

_MIGRATIONS_DIR = Path(__file__).resolve().parent / "migrations"


# --------------------------------------------------------------------------- URLs


def _mask_text(text: str) -> str:
    """Hide a password in a URL string that SQLAlchemy may not be able to parse."""
    return re.sub(r"(://[^:/@]*:)[^@/]*@", r"\1***@", text)


def mask_url(url: str) -> str:
    """The URL with its password (if any) replaced by ``***``, for messages and ``info``."""
    try:
        return make_url(url).render_as_string(hide_password=True)
    except ArgumentError:
        return _mask_text(url)


def normalize_url(text: str) -> str:
    """A SQLAlchemy URL for what the user typed.

    A URL (anything with ``://``) passes through unchanged once it parses and names a dialect
    and driver SQLAlchemy knows (the driver package itself is only needed when connecting).
    Anything else is a path to a SQLite file, made absolute so the URL means the same file
    whatever the working directory later is. Raises UserError naming the URL otherwise.
    """
    text = text.strip()
    if not text:
        raise UserError("empty database URL")
    if "://" not in text:
        path = os.path.abspath(os.path.expanduser(text))
        return URL.create("sqlite", database=path).render_as_string(hide_password=False)
    try:
        url = make_url(text)
    except ArgumentError:
        raise UserError(f"malformed database URL '{_mask_text(text)}'") from None
    try:
        dialect = url.get_dialect()
    except NoSuchModuleError:
        raise UserError(f"unknown database dialect or driver '{url.drivername}' in '{mask_url(text)}'") from None
    if getattr(dialect, "is_async", False):
        raise UserError(
            f"'{url.drivername}' in '{mask_url(text)}' is an asyncio driver; "
            "use a synchronous one (e.g. sqlite:// or postgresql+psycopg://)"
        )
    return text


def _sqlite_file(url: URL) -> Path | None:
    """The file of a file-backed SQLite URL; None for other dialects and in-memory SQLite."""
    if url.get_backend_name() != "sqlite":
        return None
    database = url.database
    if not database or database == ":memory:" or database.startswith("file:"):
        # file: URIs (uri=true) are passed to SQLite as they are; no file checks for them.
        return None
    return Path(database)


# --------------------------------------------------------------------------- engines


def _sqlite_on_connect(dbapi_connection: Any, _record: Any) -> None:
    # SQLAlchemy, not the sqlite3 module, decides where transactions begin (see _sqlite_on_begin);
    # the pragmas below must run outside a transaction anyway.
    dbapi_connection.isolation_level = None
    cursor = dbapi_connection.cursor()
    try:
        # busy_timeout first: switching to WAL itself may have to wait for another process.
        cursor.execute(f"PRAGMA busy_timeout={_SQLITE_TIMEOUT_S * 1000}")
        # WAL: readers never block the writer, and concurrent sweeps serialise only on commits.
        cursor.execute("PRAGMA journal_mode=WAL")
        # SQLite ignores foreign keys unless asked, per connection.
        cursor.execute("PRAGMA foreign_keys=ON")
    finally:
        cursor.close()


def _sqlite_on_begin(connection: Connection) -> None:
    # IMMEDIATE takes the write lock up front, waiting (busy_timeout) for another process's
    # transaction to end. A deferred transaction that reads and then writes would instead
    # fail at once with SQLITE_BUSY if another process committed in between; this also
    # makes migrations atomic, since SQLite DDL is transactional once BEGIN is explicit.
    connection.exec_driver_sql("BEGIN IMMEDIATE")


def _sqlite_read_only_on_connect(dbapi_connection: Any, _record: Any) -> None:
    dbapi_connection.isolation_level = None
    cursor = dbapi_connection.cursor()
    try:
        cursor.execute(f"PRAGMA busy_timeout={_SQLITE_TIMEOUT_S * 1000}")
        # Whatever the file allows, this connection changes nothing; the journal mode is left as
        # the file has it.
        cursor.execute("PRAGMA query_only=ON")
    finally:
        cursor.close()


def _sqlite_read_only_on_begin(connection: Connection) -> None:
    # A deferred transaction: a reader takes no write lock (and a mode=ro connection cannot).
    connection.exec_driver_sql("BEGIN")


def _pg_read_only_on_connect(dbapi_connection: Any, _record: Any) -> None:
    cursor = dbapi_connection.cursor()
    try:
        cursor.execute("SET SESSION CHARACTERISTICS AS TRANSACTION READ ONLY")
    finally:
        cursor.close()
    dbapi_connection.commit()


def _writable(path: Path) -> bool:
    """Whether this process may write the SQLite file and create its -wal and -shm beside it."""
    return os.access(path, os.W_OK) and os.access(path.parent, os.W_OK)


def _sqlite_uri(path: Path, *, read_only: bool) -> str:
    """The URI of a connection to an existing SQLite file.

    Read-write wherever the file may be written, reading included: the last connection to close
    then checkpoints and removes the -wal and -shm files, which a read-only connection cannot,
    leaving them beside the file. A file this process may not write is opened ``mode=ro``, and
    also ``immutable`` when it has no -wal file (no one is writing it, so no -shm need be created).
    """
    uri = path.resolve().as_uri()
    if not read_only or _writable(path):
        return uri + "?mode=rw"
    if path.with_name(path.name + "-wal").exists():
        return uri + "?mode=ro"
    return uri + "?mode=ro&immutable=1"


def make_engine(url: str, *, read_only: bool = False) -> Engine:
    """An engine for a normalised URL, with ballbot-lab's SQLite settings where it is SQLite.

    ``read_only``: connections that cannot change the database (for commands that only read; an
    existing SQLite file is then opened as :func:`_sqlite_uri` says). No connection is made and
    nothing is checked; use :func:`open_store` for that.
    """
    sa_url = make_url(url)
    try:
        if sa_url.get_backend_name() == "sqlite":
            kwargs: dict[str, Any] = {"connect_args": {"timeout": _SQLITE_TIMEOUT_S}}
            path = _sqlite_file(sa_url)
            if sa_url.database in (None, "", ":memory:"):
                # A private in-memory database exists once per connection: share one.
                kwargs = {
                    "connect_args": {"check_same_thread": False},
                    "poolclass": StaticPool,
                }
            elif read_only and path is not None and path.exists():
                uri = _sqlite_uri(path, read_only=True)
                kwargs = {"creator": lambda: sqlite3.connect(uri, uri=True, timeout=_SQLITE_TIMEOUT_S)}
            engine = create_engine(sa_url, **kwargs)
            if read_only:
                event.listen(engine, "connect", _sqlite_read_only_on_connect)
                event.listen(engine, "begin", _sqlite_read_only_on_begin)
            else:
                event.listen(engine, "connect", _sqlite_on_connect)
                event.listen(engine, "begin", _sqlite_on_begin)
            return engine
        server: dict[str, Any] = {"pool_pre_ping": True}
        if sa_url.get_backend_name() == "postgresql" and "connect_timeout" not in sa_url.query:
            # An unreachable server is an error within seconds, not after the OS's TCP timeout.
            server["connect_args"] = {"connect_timeout": _PG_CONNECT_TIMEOUT_S}
        engine = create_engine(sa_url, **server)
        if read_only and sa_url.get_backend_name() == "postgresql":
            event.listen(engine, "connect", _pg_read_only_on_connect)
        return engine
    except ImportError as exc:
        hint = " (pip install 'ballbot-lab[postgres]')" if sa_url.get_backend_name() == "postgresql" else ""
        raise UserError(f"cannot open '{mask_url(url)}': driver not installed ({exc}){hint}") from None


# --------------------------------------------------------------------------- checks


def _check_sqlite_header(path: Path) -> None:
    """Refuse a path that is not a SQLite file, reading only its first bytes."""
    if path.is_dir():
        raise UserError(f"{path} is not a ballbot-lab database: it is a directory")
    try:
        with path.open("rb") as f:
            head = f.read(len(_SQLITE_MAGIC))
    except OSError as exc:
        raise UserError(f"{path} cannot be read: {exc.strerror}") from None
    # A zero-byte file is a valid, empty SQLite database (sqlite3 creates files that way).
    if head and head != _SQLITE_MAGIC:
        raise UserError(f"{path} is not a ballbot-lab database: not a SQLite file")


def _stored_version(connection: Connection, where: str) -> int | None:
    """The schema version recorded in the database; None for a database with no tables.

    Raises UserError for a database with tables but no schema_info (someone else's), and
    reads only.
    """
    tables = set(inspect(connection).get_table_names())
    if not tables:
        return None
    if SchemaInfo.__tablename__ not in tables:
        shown = ", ".join(sorted(tables)[:8]) + (", ..." if len(tables) > 8 else "")
        raise UserError(f"{where} is not a ballbot-lab database: it has other tables ({shown}) and no schema_info")
    version = connection.execute(select(func.max(SchemaInfo.version))).scalar()
    # A schema_info without a row is an interrupted initialisation: old enough to upgrade.
    return 0 if version is None else int(version)


def _damage(exc: DBAPIError) -> str | None:
    """SQLite's words for a damaged file, when that is what `exc` reports."""
    text = str(exc.orig)
    return text if "malformed" in text or "corrupt" in text else None


def _damaged_error(where: str, problems: Sequence[str]) -> UserError:
    more = f" (and {len(problems) - 1} more)" if len(problems) > 1 else ""
    return UserError(
        f"database {where} is damaged: {problems[0]}{more}; nothing was written to it: restore it from a "
        "backup (`ballbot-lab db check` lists the problems)"
    )


def _quick_check(connection: Connection) -> list[str]:
    """The problems ``PRAGMA quick_check`` finds in a SQLite database (at most 20); [] if none."""
    rows = [str(row[0]) for row in connection.exec_driver_sql("PRAGMA quick_check(20)")]
    return [] if rows == ["ok"] else rows


def _read_only_error(path: Path) -> UserError:
    what = "the file" if not os.access(path, os.W_OK) else f"its folder {path.parent}"
    return UserError(
        f"database {path} is read-only ({what} may not be written): this command writes to it; "
        "the commands that only read (runs, show, status, report, db info) work on it"
    )


def _probe_sqlite_file(path: Path, *, write: bool) -> int | None:
    """:func:`_stored_version` of an existing SQLite file through a connection that changes nothing;
    before a write, also its ``quick_check`` (UserError if damaged)."""
    uri = _sqlite_uri(path, read_only=not write)
    engine = create_engine(
        "sqlite://",
        creator=lambda: sqlite3.connect(uri, uri=True, timeout=_SQLITE_TIMEOUT_S),
        poolclass=NullPool,
    )
    try:
        with engine.connect() as connection:
            connection.exec_driver_sql("PRAGMA query_only=ON")
            version = _stored_version(connection, str(path))
            if write and version is not None:
                problems = _quick_check(connection)
                if problems:
                    raise _damaged_error(str(path), problems)
            return version
    except DBAPIError as exc:
        problem = _damage(exc)
        if problem is not None:
            raise _damaged_error(str(path), [problem]) from None
        raise UserError(f"{path} is not a ballbot-lab database: {exc.orig}") from None
    finally:
        engine.dispose()


def _probe(engine: Engine, where: str) -> int | None:
    """:func:`_stored_version` for a server database (or in-memory SQLite)."""
    try:
        with engine.connect() as connection:
            return _stored_version(connection, where)
    except DBAPIError as exc:
        raise UserError(f"cannot open database {where}: {exc.orig}") from None


def _newer_error(where: str, version: int) -> UserError:
    return UserError(
        f"database {where} has schema version {version}, newer than this ballbot-lab "
        f"({SCHEMA_VERSION}): upgrade ballbot-lab"
    )


def _alembic_config(url: str) -> Config:
    """Alembic configuration built in code: no alembic.ini on disk is needed."""
    # Imported here: alembic is only needed when migrating, not on every import of the store.
    from alembic.config import Config

    config = Config()
    config.set_main_option("script_location", str(_MIGRATIONS_DIR))
    # configparser interpolation: a literal % (e.g. in a quoted password) must be doubled.
    config.set_main_option("sqlalchemy.url", url.replace("%", "%%"))
    return config


def _migrate(engine: Engine, url: str, where: str, run_root: Path | None = None) -> None:
    """Alembic ``upgrade head`` and the schema_info row, in one transaction.

    On SQLite the transaction starts with BEGIN IMMEDIATE, so two processes initialising the
    same new file take turns, and the second finds the schema at head and does nothing.
    ``run_root``: the root stored run folders are made relative to (migration 0005).
    """
    from alembic import command

    config = _alembic_config(url)
    if run_root is not None:
        config.attributes["run_root"] = str(run_root)
    for attempt in itertools.count(1):
        try:
            with engine.begin() as connection:
                if connection.dialect.name == "postgresql":
                    # Two processes initialising one new database take turns (SQLite: BEGIN
                    # IMMEDIATE); the later one finds the schema at head. Released at commit.
                    connection.exec_driver_sql(f"SELECT pg_advisory_xact_lock({_PG_MIGRATION_LOCK})")
                config.attributes["connection"] = connection
                command.upgrade(config, "head")
                connection.execute(delete(SchemaInfo))
                connection.execute(insert(SchemaInfo).values(version=SCHEMA_VERSION))
            return
        except DBAPIError as exc:
            # Two processes creating one new file: switching it to WAL can fail at once with
            # "database is locked", without SQLite's busy handler (seen under load). The migration
            # is one transaction, so trying again is safe; the later one finds the schema at head.
            if "locked" in str(exc.orig) and attempt * _LOCKED_RETRY_S < _SQLITE_TIMEOUT_S:
                engine.dispose()
                time.sleep(_LOCKED_RETRY_S)
                continue
            if "readonly" in str(exc.orig):
                raise UserError(f"database {where} is read-only: cannot write it ({exc.orig})") from None
            # e.g. a full disk, a server refusing the connection.
            raise UserError(f"cannot write database {where}: {exc.orig}") from None


def _open(text: str, *, create: bool, read_only: bool = False) -> tuple[str, Engine, str, int | None]:
    """URL, engine, display name and stored version of a database, after checks that change nothing
    (before a write, also that a SQLite file may be written and is not damaged)."""
    url = normalize_url(text)
    path = _sqlite_file(make_url(url))
    if path is None:
        where = mask_url(url)
        engine = make_engine(url, read_only=read_only)
        try:
            return url, engine, where, _probe(engine, where)
        except BaseException:
            engine.dispose()
            raise
    if path.exists():
        _check_sqlite_header(path)
        if not read_only and not _writable(path):
            raise _read_only_error(path)
        version = _probe_sqlite_file(path, write=not read_only)
    elif not create or read_only:
        raise UserError(f"{path} does not exist: no ballbot-lab database there")
    else:
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise UserError(f"cannot create {path}: {exc.strerror}") from None
        version = None
    return url, make_engine(url, read_only=read_only), str(path), version


# --------------------------------------------------------------------------- store


class Store:
    """An open, checked results database: an engine and a way to get sessions from it.

    ``read_only``: opened by a command that only reads; its sessions cannot write.
    """

    def __init__(self, url: str, engine: Engine, *, read_only: bool = False) -> None:
        self.url = url
        self.engine = engine
        self.read_only = read_only

    @contextmanager
    def session(self) -> Iterator[Session]:
        """A session inside one transaction: committed if the block succeeds, else rolled back.

        On SQLite every writing session holds the database's write lock for its duration (see
        _sqlite_on_begin), so keep them short, one unit of work each, and never open a second
        session while one is open: it would wait for the first until busy_timeout and fail.
        A damaged SQLite file met while reading is a UserError naming it, not a driver traceback.
        """
        try:
            with Session(self.engine) as session, session.begin():
                yield session
        except DBAPIError as exc:
            problem = _damage(exc)
            if problem is None:
                raise
            raise UserError(
                f"database {_where(self.url)} is damaged: {problem}; restore it from a backup "
                "(`ballbot-lab db check` lists the problems)"
            ) from None

    def close(self) -> None:
        """Close all pooled connections (the Store is unusable afterwards)."""
        self.engine.dispose()

    def __enter__(self) -> Store:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    def __repr__(self) -> str:
        return f"Store({mask_url(self.url)!r})"


def _where(url: str) -> str:
    path = _sqlite_file(make_url(url))
    return mask_url(url) if path is None else str(path)


def open_store(url: str, *, create: bool = True, read_only: bool = False) -> Store:
    """Open the results database at ``url`` (a URL or a SQLite path), checking it first.

    A missing SQLite file (or an empty database) is created at the current schema when
    ``create`` is true (never with ``read_only``). Raises UserError, leaving the database and its
    folder untouched, for a missing file with ``create=False``, a file that is not SQLite, a
    database with foreign tables, or a schema version other than this code's (older: run
    ``ballbot-lab db upgrade``); unless ``read_only``, also for a SQLite file this process may not
    write or one that ``PRAGMA quick_check`` finds damaged.
    """
    url, engine, where, version = _open(url, create=create, read_only=read_only)
    try:
        if version is None:
            if not create:
                raise UserError(f"{where} has no ballbot-lab tables (it was never initialised)")
            _migrate(engine, url, where)
        elif version > SCHEMA_VERSION:
            raise _newer_error(where, version)
        elif version < SCHEMA_VERSION:
            raise UserError(
                f"database {where} has schema version {version}, older than this ballbot-lab "
                f"({SCHEMA_VERSION}): run `ballbot-lab db upgrade`"
            )
    except BaseException:
        engine.dispose()
        raise
    return Store(url, engine, read_only=read_only)


def upgrade(url: str, run_root: Path | None = None) -> tuple[int, int]:
    """Bring the database at ``url`` to the current schema; returns (from, to) versions.

    ``from`` is 0 for a new or empty database, which is created. A database newer than this
    code, not a ballbot-lab database, read-only or damaged is refused with UserError and left
    untouched. ``run_root``: where the stored run folders lie, which migration 0005 makes them
    relative to (default: ``runs/`` beside a SQLite file; on PostgreSQL they are left as they are).
    """
    url, engine, where, version = _open(url, create=True)
    try:
        if version is not None and version > SCHEMA_VERSION:
            raise _newer_error(where, version)
        _migrate(engine, url, where, run_root)
        with engine.connect() as connection:
            to_version = connection.execute(select(func.max(SchemaInfo.version))).scalar_one()
    finally:
        engine.dispose()
    return (version or 0, int(to_version))


# --------------------------------------------------------------------------- info


@dataclass(frozen=True)
class DbInfo:
    """What ``ballbot-lab db info`` shows."""

    url: str  # password masked
    dialect: str
    schema_version: int | None
    alembic_revision: str | None
    counts: dict[str, int]  # rows per table
    runs_by_status: dict[str, int]  # every status, zeros included
    file_size: int | None  # bytes of the SQLite file and its WAL; None if not a file
    quick_check: str | None  # "ok" for a SQLite database (a damaged one is refused); None otherwise


def _sqlite_size(path: Path) -> int | None:
    # Until a checkpoint, recent writes live in the -wal file, so the main file alone understates.
    if not path.exists():
        return None
    wal = path.with_name(path.name + "-wal")
    return path.stat().st_size + (wal.stat().st_size if wal.exists() else 0)


def info(store: Store) -> DbInfo:
    """Schema version, Alembic revision and row counts of an open store; a SQLite database is
    first checked with ``PRAGMA quick_check`` and refused (UserError) if damaged."""
    from alembic.runtime.migration import MigrationContext

    tables = sorted(
        (m.class_ for m in Base.registry.mappers if m.class_ is not SchemaInfo), key=lambda model: model.__tablename__
    )
    sqlite = store.engine.dialect.name == "sqlite"
    with store.session() as session:
        connection = session.connection()
        if sqlite:
            problems = _quick_check(connection)
            if problems:
                raise _damaged_error(_where(store.url), problems)
        revision = MigrationContext.configure(connection).get_current_revision()
        version = session.execute(select(func.max(SchemaInfo.version))).scalar()
        counts = {
            model.__tablename__: int(session.execute(select(func.count()).select_from(model)).scalar_one())
            for model in tables
        }
        by_status = dict.fromkeys(RUN_STATUSES, 0)
        for status, n in session.execute(select(Run.status, func.count()).group_by(Run.status)):
            by_status[status] = int(n)
    path = _sqlite_file(store.engine.url)
    return DbInfo(
        url=mask_url(store.url),
        dialect=store.engine.dialect.name,
        schema_version=None if version is None else int(version),
        alembic_revision=revision,
        counts=counts,
        runs_by_status=by_status,
        file_size=None if path is None else _sqlite_size(path),
        quick_check="ok" if sqlite else None,
    )


def check(store: Store) -> list[str]:
    """Every problem SQLite's ``integrity_check`` and ``foreign_key_check`` find in the database
    (at most 100 of the first); [] when there are none, and always on other dialects, whose
    servers keep their own files consistent."""
    if store.engine.dialect.name != "sqlite":
        return []
    problems: list[str] = []
    # A plain connection, rolled back when closed: in a damaged file even a COMMIT can fail.
    with store.engine.connect() as connection:
        try:
            rows = [str(row[0]) for row in connection.exec_driver_sql("PRAGMA integrity_check(100)")]
            problems += [] if rows == ["ok"] else rows
            for table, rowid, parent, _ in connection.exec_driver_sql("PRAGMA foreign_key_check"):
                problems.append(f"row {rowid} of {table} refers to a missing row of {parent}")
        except DBAPIError as exc:
            # So damaged that the check itself cannot read on: that is its finding.
            problem = _damage(exc)
            if problem is None:
                raise
            problems.append(problem)
    return problems
