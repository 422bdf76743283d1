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
    assert migrate(engine) == "0001"
    assert {"jobs", "job_events", "alembic_version"} <= set(inspect(engine).get_table_names())
    assert migrate(engine) == "0001"  # again: nothing to do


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
