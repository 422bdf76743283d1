"""A submission the data directory cannot take is refused whole: 507 when its disk is full, 503 for
another I/O error, never a bare 500, and nothing half-written (no job row, no job directory).
Freeing the space is enough for submissions to work again."""

from __future__ import annotations

import errno
import os
import signal
import sqlite3
import subprocess
import threading
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import pytest
from sqlalchemy.exc import OperationalError
from sqlalchemy.orm import Session

from server.app import create_app
from server.jobs import channel
from server.jobs.executor import ExitStatus, WorkerHandle
from server.jobs.transport import JobDirectory, Transport
from server.settings import Settings
from tests.server.conftest import SMALL_SCRAPE, Api, auth, make_settings

OTHER = {**SMALL_SCRAPE, "seed": 7}


class HeldWorker:
    """A worker that runs until it is signalled, and does nothing: the job's files stay as submitted."""

    worker_id = "held"

    def __init__(self) -> None:
        self.ended: ExitStatus | None = None

    def poll(self) -> ExitStatus | None:
        return self.ended

    def send_signal(self, sig: signal.Signals) -> None:
        self.ended = ExitStatus(code=None, signal=sig.name)


class HeldExecutor:
    name = "held"

    def launch(self, job_id: str, run_dir: Path, env: dict[str, str]) -> WorkerHandle:
        return HeldWorker()

    def attach(self, worker_id: str, run_dir: Path) -> WorkerHandle | None:
        return None

    def transport(self, run_dir: Path) -> Transport:
        return JobDirectory(run_dir)


@contextmanager
def held_service(settings: Settings) -> Iterator[Api]:
    from fastapi.testclient import TestClient

    with TestClient(create_app(settings, HeldExecutor())) as client:
        yield Api(client, settings)


def _submit(api: Api, params: dict[str, Any]) -> Any:
    return api.client.post("/api/jobs", json={"kind": "scrape", "params": params}, headers=auth("operator"))


def _job_dirs(settings: Settings) -> set[str]:
    return {path.name for path in settings.jobs_dir.iterdir()}


def _assert_nothing_stored(api: Api, count: int, dirs: set[str]) -> None:
    assert api.client.get("/api/jobs").json()["count"] == count
    assert _job_dirs(api.settings) == dirs  # no partial job directory
    leftovers = [p for p in api.settings.jobs_dir.rglob(".*") if p.is_file()]
    assert not leftovers, leftovers  # no temporary file of a half-written job.json


def _assert_intact(api: Api, job: dict[str, Any]) -> None:
    again = api.job(job["id"])
    assert (again["id"], again["params"]) == (job["id"], job["params"])
    assert api.events(job["id"])[0]["kind"] == "submitted"
    written = (Path(api.settings.jobs_dir) / job["id"] / channel.JOB_FILE).read_text()
    assert f'"id": "{job["id"]}"' in written


@contextmanager
def small_tmpfs(where: Path, size: str = "8m") -> Iterator[Path]:
    where.mkdir(parents=True, exist_ok=True)
    mounted = subprocess.run(
        ["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(where)], capture_output=True, text=True
    )
    if mounted.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here ({mounted.stderr.strip()}): the injected-error tests cover this")
    try:
        yield where
    finally:
        if subprocess.run(["umount", str(where)], capture_output=True).returncode != 0:
            subprocess.run(["umount", "-l", str(where)], capture_output=True)


def fill(directory: Path) -> Path:
    """A file that takes every byte left on the disk of ``directory``."""
    filler = directory / "filler"
    fd = os.open(filler, os.O_WRONLY | os.O_CREAT, 0o644)
    chunk = b"\0" * (1 << 16)
    try:
        while True:
            try:
                os.write(fd, chunk)
            except OSError as err:
                assert err.errno == errno.ENOSPC, err
                break
        for size in (4096, 512, 1):  # what a large write could not take
            while True:
                try:
                    os.write(fd, b"\0" * size)
                except OSError:
                    break
    finally:
        os.close(fd)
    return filler


def test_a_full_disk_is_507_and_freeing_it_is_enough(tmp_path: Path) -> None:
    with small_tmpfs(tmp_path / "disk") as disk:
        settings = make_settings(disk / "data")
        with held_service(settings) as api:
            earlier = api.submit("scrape", SMALL_SCRAPE)
            api.wait(earlier["id"], "running")
            dirs = _job_dirs(settings)
            filler = fill(disk)

            for _ in range(3):  # and again: a refusal leaves nothing that makes the next one different
                response = _submit(api, OTHER)
                assert response.status_code == 507, response.text
                detail = response.json()["detail"]
                assert "disk of the data directory" in detail and "full" in detail and "Free space" in detail
                assert str(settings.data_dir.resolve()) in detail
                _assert_nothing_stored(api, 1, dirs)

            filler.unlink()
            later = api.submit("scrape", OTHER)
            assert api.client.get("/api/jobs").json()["count"] == 2
            _assert_intact(api, earlier)
            _assert_intact(api, later)


def _failing_write(error: OSError) -> Callable[[Path, Any], None]:
    def write(path: Path, data: Any) -> None:
        (path.parent / f".{path.stem}.partial.tmp").write_text(str(data)[:10])  # half of it made it to the disk
        raise error

    return write


@pytest.mark.parametrize(
    ("error", "code", "words"),
    [
        (OSError(errno.ENOSPC, "No space left on device"), 507, "disk of the data directory"),
        (OSError(errno.EDQUOT, "Disk quota exceeded"), 507, "disk of the data directory"),
        (OSError(errno.EIO, "Input/output error"), 503, "could not be recorded (Input/output error)"),
        (PermissionError(errno.EACCES, "Permission denied"), 503, "writable"),
    ],
)
def test_an_error_writing_the_job_file_is_507_or_503_and_leaves_nothing(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, error: OSError, code: int, words: str
) -> None:
    settings = make_settings(tmp_path / "data")
    with held_service(settings) as api:
        earlier = api.submit("scrape", SMALL_SCRAPE)
        dirs = _job_dirs(settings)
        with monkeypatch.context() as patch:
            patch.setattr(channel, "atomic_write_json", _failing_write(error))
            response = _submit(api, OTHER)
        assert response.status_code == code, response.text
        assert words in response.json()["detail"]
        _assert_nothing_stored(api, 1, dirs)
        later = api.submit("scrape", OTHER)
        _assert_intact(api, earlier)
        _assert_intact(api, later)


def _sqlite_error(message: str, code: int) -> OperationalError:
    driver = sqlite3.OperationalError(message)
    driver.sqlite_errorcode = code  # type: ignore[attr-defined]
    return OperationalError("COMMIT", {}, driver)


@pytest.mark.parametrize(
    ("error", "code", "words"),
    [
        (_sqlite_error("database or disk is full", sqlite3.SQLITE_FULL), 507, "or of the database is full"),
        (OSError(errno.ENOSPC, "No space left on device"), 507, "or of the database is full"),
        (_sqlite_error("disk I/O error", sqlite3.SQLITE_IOERR), 503, "the database are reachable and writable"),
    ],
)
def test_an_error_committing_the_job_is_507_or_503_and_leaves_nothing(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, error: Exception, code: int, words: str
) -> None:
    settings = make_settings(tmp_path / "data")
    with held_service(settings) as api:
        earlier = api.submit("scrape", SMALL_SCRAPE)
        dirs = _job_dirs(settings)
        # The commit fails in the request's thread alone, after job.json is written (the supervisor's go on).
        armed: set[int] = set()
        write_job_file, commit = channel.write_job_file, Session.commit

        def write_then_arm(*args: Any) -> None:
            write_job_file(*args)
            armed.add(threading.get_ident())

        def failing_commit(session: Session) -> None:
            if threading.get_ident() in armed:
                armed.discard(threading.get_ident())
                raise error
            commit(session)

        with monkeypatch.context() as patch:
            patch.setattr(channel, "write_job_file", write_then_arm)
            patch.setattr(Session, "commit", failing_commit)
            response = _submit(api, OTHER)
        assert response.status_code == code, response.text
        assert words in response.json()["detail"]
        _assert_nothing_stored(api, 1, dirs)
        _assert_intact(api, earlier)
        api.submit("scrape", OTHER)
