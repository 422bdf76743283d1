"""Tokens and roles: viewers read, operators change things, nobody writes without a token."""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

import pytest
from pydantic import ValidationError

from server.settings import Settings
from tests.server.conftest import SMALL_SCRAPE, TOKENS, Api, auth, make_settings, running_service

WRITES = [("post", "/api/jobs"), ("post", "/api/jobs/x/abort"), ("post", "/api/jobs/x/reset")]


@pytest.mark.parametrize(("method", "path"), WRITES)
def test_every_write_without_a_token_is_401(service: Api, method: str, path: str) -> None:
    response = service.client.request(method, path, json={"kind": "scrape", "params": SMALL_SCRAPE})
    assert response.status_code == 401
    assert "operator token" in response.json()["detail"]
    assert response.headers["www-authenticate"] == "Bearer"


@pytest.mark.parametrize(("method", "path"), WRITES)
def test_a_viewers_write_is_403(service: Api, method: str, path: str) -> None:
    response = service.client.request(
        method, path, json={"kind": "scrape", "params": SMALL_SCRAPE}, headers=auth("viewer")
    )
    assert response.status_code == 403
    assert "vera is a viewer" in response.json()["detail"]


def test_a_wrong_token_is_401_even_for_reads(service: Api) -> None:
    response = service.client.get("/api/jobs", headers={"Authorization": "Bearer not-a-token"})
    assert response.status_code == 401 and "invalid API token" in response.json()["detail"]


def test_operators_and_admins_may_submit(service: Api) -> None:
    for role in ("operator", "admin"):
        assert service.submit("scrape", SMALL_SCRAPE, role=role)["state"] == "queued"


def test_without_public_read_every_read_needs_a_token(tmp_path: Path) -> None:
    with running_service(make_settings(tmp_path / "data", public_read=False)) as api:
        assert api.client.get("/api/jobs").status_code == 401
        assert api.client.get("/api/jobs", headers=auth("viewer")).status_code == 200
        assert api.client.get("/api/jobs", params={"token": TOKENS["viewer"]}).status_code == 200  # EventSource
        assert api.client.get("/api/health").status_code == 200


def test_local_use_makes_an_admin_token_in_the_data_directory(tmp_path: Path) -> None:
    settings = Settings(data_dir=tmp_path / "data")
    token_file = tmp_path / "data" / "admin.token"
    assert token_file.stat().st_mode & 0o777 == 0o600
    with running_service(settings) as api:
        headers = {"Authorization": f"Bearer {token_file.read_text().strip()}"}
        assert api.client.get("/api/me", headers=headers).json()["role"] == "admin"
        assert api.client.post("/api/jobs", json={"kind": "scrape", "params": SMALL_SCRAPE}).status_code == 401


def test_the_service_refuses_to_listen_beyond_loopback_without_tokens(tmp_path: Path) -> None:
    with pytest.raises(ValidationError, match=r"refusing to listen on 0\.0\.0\.0 without API tokens"):
        Settings(data_dir=tmp_path, host="0.0.0.0")
    Settings(data_dir=tmp_path, host="0.0.0.0", api_tokens="operator:long-enough-secret")  # with tokens: fine
    result = subprocess.run(
        [sys.executable, "-m", "scrapelab.cli", "serve", "--host", "0.0.0.0", "--data-dir", str(tmp_path)],
        capture_output=True,
        text=True,
        timeout=60,
        env={"PATH": "/usr/bin:/bin"},
    )
    assert result.returncode == 2
    assert "refusing to listen on 0.0.0.0" in result.stderr and "Traceback" not in result.stderr


@pytest.mark.parametrize(
    ("tokens", "message"),
    [
        ("operator", "entry 1 has no ':': expected role:token"),
        ("chief:secret-secret", "entry 1: the role .* is not viewer, operator or admin"),
        ("viewer:short", "entry 1: the viewer's token is shorter than 8 characters"),
    ],
)
def test_malformed_tokens_are_refused_at_start_up(tmp_path: Path, tokens: str, message: str) -> None:
    with pytest.raises(ValidationError, match=message):
        Settings(data_dir=tmp_path, api_tokens=tokens)


def test_tokens_can_come_from_a_file(tmp_path: Path) -> None:
    token_file = tmp_path / "tokens"
    token_file.write_text("# the lab's tokens\noperator:file-secret-01:otto\n")
    with running_service(Settings(data_dir=tmp_path / "data", api_tokens_file=token_file)) as api:
        me = api.client.get("/api/me", headers={"Authorization": "Bearer file-secret-01"}).json()
        assert me == {"who": "otto", "role": "operator", "can_write": True}


SECRET = "Zq7x-Wv3k-Jp9m-Qf2h"  # distinctive: none of its 4-character pieces is in any message


def _serve(tmp_path: Path, **env: str) -> subprocess.CompletedProcess[str]:
    started = time.monotonic()
    result = subprocess.run(
        [str(Path(sys.executable).with_name("scrapelab")), "serve"],
        capture_output=True,
        text=True,
        timeout=60,
        env={"PATH": "/usr/bin:/bin", "SCRAPELAB_DATA_DIR": str(tmp_path / "data"), **env},
    )
    assert time.monotonic() - started < 30, "a refused setting must stop the service at once"
    return result


def _assert_no_piece_of(secret: str, result: subprocess.CompletedProcess[str]) -> None:
    output = result.stdout + result.stderr
    leaked = [secret[i : i + 4] for i in range(len(secret) - 3) if secret[i : i + 4] in output]
    assert not leaked, f"{leaked} of the secret in: {output}"


@pytest.mark.parametrize(
    ("tokens", "words"),
    [
        (f"admin:ada-secret-0001,opertor:{SECRET}", "SCRAPELAB_API_TOKENS entry 2: role 'opertor' is not viewer"),
        (f"admin:ada-secret-0001,{SECRET}", "SCRAPELAB_API_TOKENS entry 2 has no ':'"),
        (f"{SECRET}:operator", "SCRAPELAB_API_TOKENS entry 1: the role (before the first ':') is not viewer"),
        (f"viewer:{SECRET[:7]}", "SCRAPELAB_API_TOKENS entry 1: the viewer's token is shorter than 8 characters"),
        (f"operator :{SECRET}", "entry 1: role 'operator ' is not viewer, operator or admin"),  # a stray space
    ],
)
def test_a_bad_token_entry_stops_serve_without_echoing_the_secret(tmp_path: Path, tokens: str, words: str) -> None:
    result = _serve(tmp_path, SCRAPELAB_API_TOKENS=tokens)
    assert result.returncode == 2, result.stderr
    assert words in result.stderr, result.stderr
    assert result.stderr.count("\n") == 1 and "Traceback" not in result.stderr  # one paragraph
    _assert_no_piece_of(SECRET if "viewer:" not in tokens else SECRET[:7], result)


def test_a_bad_line_of_the_token_file_is_named_by_its_line(tmp_path: Path) -> None:
    token_file = tmp_path / "tokens"
    token_file.write_text(f"# the lab's tokens\nviewer:vera-secret-0001:vera\n\nopertor:{SECRET}:otto\n")
    result = _serve(tmp_path, SCRAPELAB_API_TOKENS_FILE=str(token_file))
    assert result.returncode == 2, result.stderr
    assert f"SCRAPELAB_API_TOKENS_FILE ({token_file}) entry 2 (line 4): role 'opertor'" in result.stderr
    _assert_no_piece_of(SECRET, result)
    missing = _serve(tmp_path, SCRAPELAB_API_TOKENS_FILE=str(tmp_path / "nowhere"))
    assert missing.returncode == 2 and "cannot read SCRAPELAB_API_TOKENS_FILE" in missing.stderr, missing.stderr
    assert "Traceback" not in missing.stderr


def test_a_refused_setting_never_shows_the_environment(tmp_path: Path) -> None:
    """pydantic's own message quotes the input (every setting, the tokens too) unless told not to."""
    with pytest.raises(ValidationError) as refused:
        Settings(data_dir=tmp_path, api_tokens=f"opertor:{SECRET}")
    assert SECRET not in str(refused.value) and "opertor" in str(refused.value)
    result = _serve(tmp_path, SCRAPELAB_API_TOKENS=f"operator:{SECRET}", SCRAPELAB_PORT="70000")
    assert result.returncode == 2 and "SCRAPELAB_PORT: Input should be less than or equal to 65535" in result.stderr
    _assert_no_piece_of(SECRET, result)
