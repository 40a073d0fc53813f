"""Alembic environment for the results database.

ballbot-lab runs migrations itself (``ballbot_lab.store.db``), handing over a connection that is
already inside its transaction, so that the migration and the schema_info update commit
together or not at all. Without one (the ``alembic`` command line with a hand-written .ini),
an engine is made from ``sqlalchemy.url`` with the same SQLite settings ballbot-lab uses.
"""

from __future__ import annotations

from alembic import context
from sqlalchemy.engine import Connection

from ballbot_lab.store.models import Base

config = context.config
target_metadata = Base.metadata


def _configure(connection: Connection) -> None:
    context.configure(
        connection=connection,
        target_metadata=target_metadata,
        # SQLite can ALTER almost nothing in place; batch mode recreates the table instead,
        # and is a plain ALTER on PostgreSQL.
        render_as_batch=True,
        compare_type=True,
    )


def run_migrations_offline() -> None:
    """Emit the migration as SQL text (``alembic upgrade --sql``)."""
    context.configure(
        url=config.get_main_option("sqlalchemy.url"),
        target_metadata=target_metadata,
        literal_binds=True,
        render_as_batch=True,
    )
    with context.begin_transaction():
        context.run_migrations()


def run_migrations_online() -> None:
    """Run the migration on the connection handed over, or on a fresh engine."""
    connection = config.attributes.get("connection")
    if connection is not None:
        _configure(connection)
        with context.begin_transaction():
            context.run_migrations()
        return

    # Imported here: db imports alembic lazily and this path is only for the alembic CLI.
    from ballbot_lab.store.db import make_engine

    engine = make_engine(config.get_main_option("sqlalchemy.url") or "")
    try:
        with engine.begin() as connection:
            _configure(connection)
            with context.begin_transaction():
                context.run_migrations()
    finally:
        engine.dispose()


if context.is_offline_mode():
    run_migrations_offline()
else:
    run_migrations_online()
