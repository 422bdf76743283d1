"""The security review's findings (issue 12, items 4 and 8): no token in URLs or in the access log,
event streams read with a browser's read-only session cookie, and security headers on every response."""

from __future__ import annotations

import logging
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest
from uvicorn.logging import AccessFormatter

from server.telemetry import free_port
from tests.server.conftest import (
    SMALL_SCRAPE,
    TOKENS,
    Api,
    auth,
    kill_leftover_workers,
    make_settings,
    running_service,
    serving,
    wait_for,
)

COOKIE = "scrapelab_session"


@pytest.fixture(scope="module")
def closed(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Api]:
    """A service whose reads need a token (so only the cookie can let a stream be read)."""
    settings = make_settings(tmp_path_factory.mktemp("security") / "data", public_read=False)
    try:
        with running_service(settings) as api:
            yield api
    finally:
        kill_leftover_workers(settings)


@pytest.fixture(scope="module")
def finished(closed: Api) -> dict[str, Any]:
    """A scraping run that has ended: its stream is finite (the record, then the end), its files are there."""
    job_id = closed.submit("scrape", SMALL_SCRAPE)["id"]
    deadline = time.monotonic() + 90
    while time.monotonic() < deadline:
        job: dict[str, Any] = closed.client.get(f"/api/jobs/{job_id}", headers=auth("viewer")).json()
        if job["state"] in ("succeeded", "failed", "aborted"):
            break
        time.sleep(0.2)
    assert job["state"] == "succeeded" and job["viewers"]["recording"], job
    return job


def sign_in(api: Api, role: str) -> httpx.Response:
    """POST /api/session with the token in the header; the client's cookie jar keeps nothing."""
    response = api.client.post("/api/session", headers=auth(role))
    api.client.cookies.clear()
    return response


def with_cookie(value: str) -> dict[str, str]:
    return {"Cookie": f"{COOKIE}={value}"}


# -- security headers ----------------------------------------------------------------------------


def csp_directives(response: httpx.Response) -> dict[str, str]:
    policy = response.headers["content-security-policy"]
    return {part.strip().split(" ", 1)[0]: part.strip().partition(" ")[2] for part in policy.split(";") if part.strip()}


def test_no_other_site_may_frame_the_dashboard_and_it_runs_only_its_own_scripts(closed: Api) -> None:
    for path in ("/", "/index.html", "/js/app.js"):
        response = closed.client.get(path)
        assert response.status_code == 200
        assert response.headers["x-frame-options"] == "DENY"
        assert response.headers["x-content-type-options"] == "nosniff"
        assert response.headers["referrer-policy"] in ("no-referrer", "same-origin")
        csp = csp_directives(response)
        assert csp["frame-ancestors"] == "'none'"
        assert csp["default-src"] == "'self'"
        assert csp["script-src"] == "'self'", "no inline or foreign scripts"
        assert "unsafe-inline" not in csp["style-src"], "inline style attributes only (style-src-attr)"
        assert "unsafe-eval" not in response.headers["content-security-policy"]
        # The viewers it embeds: the Rerun web viewer and viser views, on ports of the public host.
        assert csp["frame-src"].split() == ["'self'", "http://127.0.0.1:*"]


def test_the_dashboard_frames_viewers_on_the_public_host(tmp_path: Path) -> None:
    with running_service(make_settings(tmp_path / "data", public_host="lab-pc.example")) as api:
        assert "http://lab-pc.example:*" in csp_directives(api.client.get("/"))["frame-src"].split()


def test_api_responses_are_not_sniffed(closed: Api, finished: dict[str, Any]) -> None:
    for path in ("/api/jobs", f"/api/jobs/{finished['id']}", "/api/health", "/openapi.json"):
        response = closed.client.get(path, headers=auth("viewer"))
        assert response.status_code == 200 and response.headers["content-type"].startswith("application/json")
        assert response.headers["x-content-type-options"] == "nosniff", path
        assert response.headers["referrer-policy"] in ("no-referrer", "same-origin")


def test_a_job_file_never_runs_as_a_page_of_the_service(closed: Api, finished: dict[str, Any]) -> None:
    run_dir = Path(closed.settings.jobs_dir) / finished["id"]
    (run_dir / "report.html").write_text("<script>fetch('/api/jobs', {method: 'POST'})</script>")
    for path in ("files/report.html", "files/summary.json", "recording.rrd"):
        response = closed.client.get(f"/api/jobs/{finished['id']}/{path}", headers=auth("viewer"))
        assert response.status_code == 200, path
        csp = csp_directives(response)
        assert csp["default-src"] == "'none'" and "sandbox" in csp, path
        assert response.headers["x-content-type-options"] == "nosniff"


# -- the access log ------------------------------------------------------------------------------


def test_the_access_log_never_shows_a_token_sent_in_the_query(tmp_path: Path) -> None:
    settings = make_settings(tmp_path / "data", public_read=False, port=free_port())
    access = logging.getLogger("uvicorn.access")
    lines: list[str] = []

    class Collect(logging.Handler):
        def emit(self, record: logging.LogRecord) -> None:
            lines.append(self.format(record))

    collect = Collect()
    collect.setFormatter(AccessFormatter('%(client_addr)s - "%(request_line)s" %(status_code)s', use_colors=False))
    with serving(settings) as url:
        level = access.level
        access.setLevel(logging.INFO)  # serving() logs warnings only
        access.addHandler(collect)
        try:
            secret = TOKENS["viewer"]
            # Old scripts keep working (the query is still accepted), and their token stays out of the log.
            for query in (f"token={secret}", f"limit=5&token={secret}&kind=scrape", f"%74oken={secret}"):
                assert httpx.get(f"{url}/api/jobs?{query}").status_code == 200, query
            assert httpx.get(f"{url}/api/jobs?ticket=abc-ticket-123").status_code == 401
        finally:
            access.removeHandler(collect)
            access.setLevel(level)
    assert len(lines) == 4, lines
    assert not [line for line in lines if secret in line or "abc-ticket-123" in line], lines
    assert "/api/jobs?limit=5&token=***&kind=scrape" in lines[1], "only the credential is masked"


# -- streams with a session cookie ---------------------------------------------------------------


def test_a_browser_signs_in_once_with_its_token_and_gets_a_read_only_cookie(closed: Api) -> None:
    response = sign_in(closed, "operator")
    assert response.status_code == 200
    assert response.json() == {"who": "olive", "role": "operator", "can_write": True}
    set_cookie = response.headers["set-cookie"]
    assert TOKENS["operator"] not in set_cookie, "the cookie holds a session id, never the token"
    attributes = {part.strip().lower() for part in set_cookie.split(";")}
    assert {"httponly", "samesite=strict", "path=/api"} <= attributes
    assert len(response.cookies[COOKIE]) >= 32


def test_the_cookie_lets_a_stream_be_read(closed: Api, finished: dict[str, Any]) -> None:
    stream = f"/api/jobs/{finished['id']}/stream"
    assert closed.client.get(stream).status_code == 401, "reads are closed: without the cookie, no stream"
    cookie = sign_in(closed, "viewer").cookies[COOKIE]
    with closed.client.stream("GET", stream, headers=with_cookie(cookie)) as response:
        assert response.status_code == 200
        assert response.headers["content-type"].startswith("text/event-stream")
        body = "".join(response.iter_text())
    assert "event: job" in body and finished["id"] in body
    # And the other reads a browser makes without headers: links to files.
    response = closed.client.get(f"/api/jobs/{finished['id']}/files/summary.json", headers=with_cookie(cookie))
    assert response.status_code == 200


def test_the_cookie_never_allows_a_write(closed: Api, finished: dict[str, Any]) -> None:
    cookie = sign_in(closed, "admin").cookies[COOKIE]
    submit = closed.client.post(
        "/api/jobs", json={"kind": "scrape", "params": SMALL_SCRAPE}, headers=with_cookie(cookie)
    )
    assert submit.status_code == 401, "a forged request would carry the cookie: it must not be enough"
    abort = closed.client.post(f"/api/jobs/{finished['id']}/abort", headers=with_cookie(cookie))
    assert abort.status_code == 401  # not 409: the cookie did not sign the request in
    me = closed.client.get("/api/me", headers=with_cookie(cookie)).json()
    assert me == {"who": "ada", "role": "viewer", "can_write": False}


@pytest.mark.parametrize("how", ["unknown", "signed out"])
def test_a_bad_or_ended_session_is_401_and_forgotten(closed: Api, how: str) -> None:
    cookie = "x" * 43
    if how == "signed out":
        cookie = sign_in(closed, "viewer").cookies[COOKIE]
        response = closed.client.delete("/api/session", headers=with_cookie(cookie))
        assert response.status_code == 204 and f"{COOKIE}=;" in response.headers["set-cookie"]
    response = closed.client.get("/api/stream", headers=with_cookie(cookie))
    assert response.status_code == 401
    assert "sign in again" in response.json()["detail"]
    assert f"{COOKIE}=;" in response.headers["set-cookie"], "the browser is told to drop it"


def test_an_expired_session_is_401(tmp_path: Path) -> None:
    # Long enough for the first request to be in time on a loaded machine (0.5 s was not always).
    with running_service(make_settings(tmp_path / "data", session_ttl_s=3.0)) as api:
        cookie = sign_in(api, "viewer").cookies[COOKIE]
        assert api.client.get("/api/jobs", headers=with_cookie(cookie)).status_code == 200
        # Waited for, not slept through: it is 401 once its time is up, however busy the machine.
        wait_for(
            lambda: api.client.get("/api/me", headers=with_cookie(cookie)).status_code == 401,
            60,
            "the session to expire",
        )
        assert api.client.get("/api/stream", headers=with_cookie(cookie)).status_code == 401
        # Reads are public here: once the browser has dropped the cookie, it reads anonymously again.
        assert api.client.get("/api/jobs").status_code == 200


def test_signing_in_needs_a_valid_token_in_the_header(closed: Api) -> None:
    assert closed.client.post("/api/session").status_code == 401
    assert closed.client.post("/api/session", headers={"Authorization": "Bearer not-a-token"}).status_code == 401
    assert closed.client.post("/api/session", params={"token": TOKENS["viewer"]}).status_code == 401
    cookie = sign_in(closed, "viewer").cookies[COOKIE]
    assert closed.client.post("/api/session", headers=with_cookie(cookie)).status_code == 401, "no cookie from a cookie"
