"""The database: one engine per service, sessions per request, the schema migrated by Alembic."""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any

from alembic import command
from alembic.config import Config
from alembic.runtime.migration import MigrationContext
from alembic.script import ScriptDirectory
from sqlalchemy import Engine, create_engine, event, inspect
from sqlalchemy.orm import Session, sessionmaker

MIGRATIONS = Path(__file__).with_name("migrations")


class SchemaError(RuntimeError):
    """The database holds a schema this version of scrapelab cannot use."""


def make_engine(url: str) -> Engine:
    # A server's connections die with it (a restart, a dropped network): test each before use.
    kwargs: dict[str, Any] = {"pool_pre_ping": True}
    if url.startswith("sqlite"):
        # The supervisor thread and the request threads share it; SQLite serialises the writes.
        kwargs["connect_args"] = {"check_same_thread": False, "timeout": 30}
    engine = create_engine(url, **kwargs)
    if url.startswith("sqlite"):

        @event.listens_for(engine, "connect")
        def _sqlite_pragmas(dbapi_connection: Any, _record: Any) -> None:
            cursor = dbapi_connection.cursor()
            cursor.execute("PRAGMA journal_mode=WAL")  # readers never wait for the writer
            cursor.execute("PRAGMA synchronous=NORMAL")
            cursor.execute("PRAGMA foreign_keys=ON")
            cursor.close()

    return engine


def make_session_factory(engine: Engine) -> sessionmaker[Session]:
    return sessionmaker(engine, expire_on_commit=False)


def alembic_config() -> Config:
    config = Config()
    config.set_main_option("script_location", str(MIGRATIONS))
    return config


def migrate(engine: Engine) -> str:
    """Bring the schema to this version's head; returns the revision. Never drops or recreates.

    Refuses a database that has tables but no migration history (not made by scrapelab), and one
    migrated by a newer scrapelab (a revision this version does not know).
    """
    logging.getLogger("alembic").setLevel(logging.WARNING)  # its plugin chatter is not news
    config = alembic_config()
    script = ScriptDirectory.from_config(config)
    with engine.begin() as connection:
        current = MigrationContext.configure(connection).get_current_revision()
        tables = set(inspect(connection).get_table_names())
        if current is None and tables - {"alembic_version"}:
            raise SchemaError(
                f"the database has tables ({', '.join(sorted(tables))}) but no scrapelab migration history: "
                "point SCRAPELAB_DATABASE_URL at an empty database or at one made by scrapelab"
            )
        if current is not None and current not in {rev.revision for rev in script.walk_revisions()}:
            raise SchemaError(
                f"the database is at schema revision {current!r}, unknown to this scrapelab "
                "(made by a newer version?): upgrade scrapelab, or use another SCRAPELAB_DATABASE_URL"
            )
        config.attributes["connection"] = connection
        command.upgrade(config, "head")
        head = MigrationContext.configure(connection).get_current_revision()
    return str(head)
