"""Notifications through Apprise, against real receivers on loopback: a stuck run and a failed one
each send one message with the run's name, the reason and the link; a receiver that is down or
never answers delays nothing, and /api/health says what failed, without the URL's secrets."""

from __future__ import annotations

import json
import logging
import os
import signal
import socket
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path
from typing import Any

import pytest
from pydantic import ValidationError

from server.settings import Settings
from tests.server.conftest import (
    STUCK_SCRAPE,
    Api,
    auth,
    kill_leftover_workers,
    make_settings,
    running_service,
    wait_for,
    worker_pid,
)


class Receiver:
    """A JSON webhook on loopback that keeps what it is sent."""

    def __init__(self) -> None:
        self.messages: list[dict[str, Any]] = []
        received = self.messages

        class Handler(BaseHTTPRequestHandler):
            def do_POST(self) -> None:
                body = self.rfile.read(int(self.headers.get("Content-Length", 0)))
                received.append({"path": self.path, **json.loads(body)})
                self.send_response(200)
                self.end_headers()

            def log_message(self, *_: Any) -> None:
                pass

        self.server = ThreadingHTTPServer(("127.0.0.1", 0), Handler)
        self.port = self.server.server_address[1]
        self.thread = threading.Thread(target=self.server.serve_forever, daemon=True)
        self.thread.start()

    def close(self) -> None:
        self.server.shutdown()
        self.server.server_close()


@pytest.fixture
def receiver() -> Iterator[Receiver]:
    found = Receiver()
    yield found
    found.close()


@pytest.fixture
def silent_port() -> Iterator[int]:
    """A port that accepts connections (the kernel completes them) and never answers."""
    sock = socket.socket()
    sock.bind(("127.0.0.1", 0))
    sock.listen(16)
    yield sock.getsockname()[1]
    sock.close()


@contextmanager
def service_of(settings: Settings) -> Iterator[Api]:
    try:
        with running_service(settings) as api:
            yield api
    finally:
        kill_leftover_workers(settings)


def closed_port() -> int:
    sock = socket.socket()
    sock.bind(("127.0.0.1", 0))
    port = sock.getsockname()[1]
    sock.close()
    return int(port)


def submit(api: Api, kind: str, params: dict[str, Any], **details: Any) -> dict[str, Any]:
    response = api.client.post("/api/jobs", json={"kind": kind, "params": params, **details}, headers=auth("operator"))
    assert response.status_code == 201, response.text
    return response.json()


def state_reason(api: Api, job_id: str, state: str) -> str:
    return next(e["message"] for e in api.events(job_id) if e["kind"] == "state" and e["data"].get("to") == state)


@pytest.mark.process  # the failed run's worker is killed
def test_a_stuck_run_and_a_failed_one_each_notify_once_with_name_reason_and_link(
    tmp_path: Path, receiver: Receiver
) -> None:
    settings = make_settings(tmp_path / "data", notify_urls=f"json://127.0.0.1:{receiver.port}/hook")
    with service_of(settings) as api:
        job = submit(api, "scrape", STUCK_SCRAPE, name="Vial 12, second try", sample="V-12")
        api.wait(job["id"], "needs_attention")
        wait_for(lambda: receiver.messages, 30, "the notification of the stuck run")
        api.supervised(rounds=10)  # the supervisor goes on publishing the stuck run: still one message
        assert len(receiver.messages) == 1, receiver.messages
        message = receiver.messages[0]
        text = f"{message['title']}\n{message['message']}"
        reason = state_reason(api, job["id"], "needs_attention")
        assert "Vial 12, second try" in text and "V-12" in text and "needs attention" in text
        assert reason in text
        link = f"{settings.dashboard_url}/#/jobs/{job['id']}"
        assert link == f"http://127.0.0.1:{settings.port}/#/jobs/{job['id']}"
        assert link in message["message"]
        assert message["path"] == "/hook" and message["type"] == "warning"

        os.killpg(worker_pid(job, settings), signal.SIGKILL)  # the run dies: it fails
        failed = api.wait(job["id"], "failed", timeout=30)
        wait_for(lambda: len(receiver.messages) == 2, 30, "the notification of the failed run")
        second = receiver.messages[1]
        assert "failed" in second["title"] and "Vial 12, second try" in second["title"]
        assert failed["exit_reason"] in second["message"] and link in second["message"]
        assert second["type"] == "failure"

        health = api.client.get("/api/health").json()
        assert health["notifications"]["configured"] == 1
        assert health["notifications"]["sent"] == 2 and health["notifications"]["failed"] == 0
        assert health["notifications"]["last_error"] is None and health["status"] == "ok"


def test_an_unnamed_run_is_called_by_its_kind_and_id(tmp_path: Path, receiver: Receiver) -> None:
    settings = make_settings(
        tmp_path / "data", notify_urls=f"json://127.0.0.1:{receiver.port}/", public_url="https://lab.example.org/"
    )
    with service_of(settings) as api:
        job = submit(api, "scrape", STUCK_SCRAPE)
        api.wait(job["id"], "needs_attention")
        wait_for(lambda: receiver.messages, 30, "the notification")
        assert f"scrape job {job['id']}" in receiver.messages[0]["title"]
        assert f"https://lab.example.org/#/jobs/{job['id']}" in receiver.messages[0]["message"]
        assert api.post(job["id"], "abort").status_code == 200


def test_unreachable_notification_urls_delay_nothing_and_show_in_health(
    tmp_path: Path, silent_port: int, caplog: pytest.LogCaptureFixture
) -> None:
    down = closed_port()
    urls = f"json://olive:s3cret-pass@127.0.0.1:{down}/hook, json://127.0.0.1:{silent_port}/never"
    settings = make_settings(
        # Each try at the silent receiver is held for 30 s: it is still under way when the actions answer.
        tmp_path / "data",
        notify_urls=urls,
        notify_timeout_s=30.0,
        notify_retries=2,
        notify_backoff_s=0.2,
    )
    caplog.set_level(logging.DEBUG, logger="scrapelab.notify")
    with service_of(settings) as api:
        # Stuck at once, then long enough after its reset for the abort to find it running.
        long_stuck = {**STUCK_SCRAPE, "regions": 24, "passes": 5}
        job = submit(api, "scrape", long_stuck, name="unheard")
        api.wait(job["id"], "needs_attention", timeout=60)

        # The silent receiver holds a try (30 s, three times) while the service goes on.
        def pending() -> int:
            return int(api.client.get("/api/health").json()["notifications"]["pending"])

        wait_for(lambda: pending() >= 1, 30, "a try under way")
        for action, then in (("reset", "running"), ("abort", "aborted")):
            response = api.post(job["id"], action)
            assert response.status_code == 200, response.text
            # Answered while the stuck notice's try is still held: the action did not wait for it.
            assert pending() >= 1, f"{action} answered only once the notifications were done"
            api.wait(job["id"], then, until=lambda job: job["reset_requested_by"] is None, timeout=30)

        def failures() -> Any:
            health = api.client.get("/api/health").json()
            return health if health["notifications"]["failed"] >= 1 else None

        health = wait_for(failures, 30, "the closed port's notification to be given up")
    notes = health["notifications"]
    assert notes["configured"] == 2 and notes["sent"] == 0
    assert notes["last_error"] and notes["last_error_at"].endswith(("Z", "+00:00"))
    assert health["status"] == "degraded" and any("notifications fail" in p for p in health["problems"])
    assert "s3cret-pass" not in json.dumps(health) and "olive" not in json.dumps(notes["targets"])
    assert notes["targets"] == [f"json://127.0.0.1:{down}", f"json://127.0.0.1:{silent_port}"]
    warnings = [r.getMessage() for r in caplog.records if r.name == "scrapelab.notify" and r.levelno >= logging.WARNING]
    assert all("s3cret-pass" not in line for line in caplog.messages)
    closed = [line for line in warnings if f"to json://127.0.0.1:{down}: " in line and "try" in line]
    assert len(closed) == 1, warnings  # once per distinct error, not once per try


class FailingReceiver:
    """A JSON webhook on loopback that refuses every message (HTTP 500), quoting what it was sent."""

    def __init__(self) -> None:
        self.tries = 0
        receiver = self

        class Handler(BaseHTTPRequestHandler):
            def do_POST(self) -> None:
                receiver.tries += 1
                self.rfile.read(int(self.headers.get("Content-Length", 0)))
                said = f"refused {self.path} {dict(self.headers)}".encode()
                self.send_response(500)
                self.send_header("Content-Length", str(len(said)))
                self.end_headers()
                self.wfile.write(said)

            def log_message(self, *_: Any) -> None:
                pass

        self.server = ThreadingHTTPServer(("127.0.0.1", 0), Handler)
        self.port = self.server.server_address[1]
        threading.Thread(target=self.server.serve_forever, daemon=True).start()

    def close(self) -> None:
        self.server.shutdown()
        self.server.server_close()


# Each a secret in one of the places of a URL that Apprise's privacy form keeps in clear (or masks).
SECRET_FORMS = {
    "header": "json://127.0.0.1:{port}/hook?+X-Api-Key=hdr-Kq7v-secret",
    "query": "json://127.0.0.1:{port}/hook?token=qry-Wm3p-secret",
    "param": "json://127.0.0.1:{port}/hook?-param=prm-Zx8d-secret",
    "payload": "json://127.0.0.1:{port}/hook?:field=fld-Jb4n-secret",
    "password": "json://olive:pw-Rt6c-secret@127.0.0.1:{port}/hook",
    "path token": "json://127.0.0.1:{port}/hook/path-Hy2s-secret-token",
}
SECRETS = ["hdr-Kq7v-secret", "qry-Wm3p-secret", "prm-Zx8d-secret", "fld-Jb4n-secret", "pw-Rt6c-secret", "Hy2s"]


@pytest.mark.parametrize("form", SECRET_FORMS.values(), ids=SECRET_FORMS.keys())
def test_a_notification_url_is_shown_as_its_scheme_host_and_port_only(tmp_path: Path, form: str) -> None:
    settings = Settings(data_dir=tmp_path, notify_urls=form.format(port=8123))
    assert [target.shown for target in settings.notify_targets] == ["json://127.0.0.1:8123"]


def test_no_secret_of_a_notification_url_reaches_health_or_the_log(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    failing = FailingReceiver()
    down = closed_port()
    urls = [form.format(port=failing.port) for form in SECRET_FORMS.values()]
    urls += [form.format(port=down) for form in SECRET_FORMS.values()]
    settings = make_settings(tmp_path / "data", notify_urls=", ".join(urls), notify_retries=0, notify_timeout_s=3.0)
    caplog.set_level(logging.DEBUG)
    try:
        with service_of(settings) as api:
            job = submit(api, "scrape", STUCK_SCRAPE, name="secretive")
            api.wait(job["id"], "needs_attention")

            def all_given_up() -> Any:
                health = api.client.get("/api/health").json()
                return health if health["notifications"]["failed"] >= len(urls) else None

            wait_for(all_given_up, 60, "every notification to be given up")
            bodies = {
                who: api.client.get("/api/health", headers=auth(who) if who else {}).text
                for who in ("", "viewer", "operator")
            }
            assert api.post(job["id"], "abort").status_code == 200
    finally:
        failing.close()
    assert failing.tries >= len(SECRET_FORMS)  # the receiver saw them: the failures are its answers
    health = json.loads(bodies[""])
    assert health["status"] == "degraded" and health["notifications"]["failed"] == len(urls)
    assert set(health["notifications"]["targets"]) == {f"json://127.0.0.1:{failing.port}", f"json://127.0.0.1:{down}"}
    logged = "\n".join(f"{record.name}: {record.getMessage()}" for record in caplog.records)
    assert "a notification failed to json://127.0.0.1:" in logged
    for secret in SECRETS:
        for who, body in bodies.items():
            assert secret not in body, f"{secret} in /api/health as {who or 'anonymous'}: {body}"
        assert secret not in logged, f"{secret} in the log: {logged}"


def test_a_notification_url_apprise_cannot_use_is_refused_at_start_without_its_secret(tmp_path: Path) -> None:
    with pytest.raises(ValidationError) as refused:
        Settings(data_dir=tmp_path, notify_urls="json://127.0.0.1:9/ok, nosuchservice://olive:hunter22@host/x")
    assert "SCRAPELAB_NOTIFY_URLS entry 2" in str(refused.value) and "hunter22" not in str(refused.value)


def test_without_notification_urls_health_says_none_are_configured(service: Api) -> None:
    notes = service.client.get("/api/health").json()["notifications"]
    assert notes == {
        "configured": 0,
        "targets": [],
        "sent": 0,
        "failed": 0,
        "pending": 0,
        "last_error": None,
        "last_error_at": None,
    }
