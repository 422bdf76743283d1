"""The schema is migrated, never silently recreated; records survive restarts."""

from __future__ import annotations

import sqlite3
from pathlib import Path

import pytest
from sqlalchemy import inspect

from server.db import SchemaError, make_engine, migrate
from tests.server.conftest import SMALL_SCRAPE, make_settings, running_service


def test_a_new_database_is_migrated_to_the_head_revision(tmp_path: Path) -> None:
    engine = make_engine(f"sqlite:///{tmp_path / 'db.sqlite'}")
    assert migrate(engine) == "0005"
    assert {"jobs", "job_events", "alembic_version"} <= set(inspect(engine).get_table_names())
    assert migrate(engine) == "0005"  # again: nothing to do


def test_a_database_of_the_first_schema_is_upgraded_in_place(tmp_path: Path) -> None:
    from alembic import command

    from server.db import alembic_config

    path = tmp_path / "db.sqlite"
    engine = make_engine(f"sqlite:///{path}")
    config = alembic_config()
    with engine.begin() as connection:
        config.attributes["connection"] = connection
        command.upgrade(config, "0001")
        connection.exec_driver_sql(
            "insert into jobs (id, kind, params, state, submitted_by, created_at, progress, run_dir, executor, "
            "abort_stage, messages_offset, updated_at) values ('old1', 'scrape', '{}', 'succeeded', 'olive', "
            "'2026-12-01 10:00:00', '{}', '/tmp/old1', 'local', 0, 0, 0)"
        )
    assert migrate(engine) == "0005"
    with engine.connect() as connection:
        row = connection.exec_driver_sql("select id, state, viser_port from jobs").one()
    assert tuple(row) == ("old1", "succeeded", None)  # kept, with the new column empty


def test_records_survive_a_restart(tmp_path: Path) -> None:
    settings = make_settings(tmp_path / "data")
    with running_service(settings) as api:
        job = api.wait(api.submit("scrape", SMALL_SCRAPE)["id"], "succeeded")
        events = api.events(job["id"])
    with running_service(settings) as api:
        assert api.job(job["id"])["state"] == "succeeded"
        assert api.events(job["id"]) == events


def test_a_database_not_made_by_scrapelab_is_refused(tmp_path: Path) -> None:
    path = tmp_path / "other.sqlite"
    with sqlite3.connect(path) as connection:
        connection.execute("create table jobs (id text)")
    with pytest.raises(SchemaError, match="no scrapelab migration history"):
        migrate(make_engine(f"sqlite:///{path}"))
    with sqlite3.connect(path) as connection:  # and left as it was
        assert connection.execute("select name from sqlite_master").fetchall() == [("jobs",)]


def test_a_database_from_a_newer_scrapelab_is_refused(tmp_path: Path) -> None:
    path = tmp_path / "db.sqlite"
    migrate(make_engine(f"sqlite:///{path}"))
    with sqlite3.connect(path) as connection:
        connection.execute("update alembic_version set version_num = '9999'")
    with pytest.raises(SchemaError, match="unknown to this scrapelab"):
        migrate(make_engine(f"sqlite:///{path}"))
