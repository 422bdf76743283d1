"""The service's settings, read once from the environment (``SCRAPELAB_*``), refused when unsafe."""

from __future__ import annotations

import ipaddress
import os
from functools import cached_property
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Literal, Self

from pydantic import Field, SecretStr, model_validator
from pydantic_settings import BaseSettings, SettingsConfigDict

from server.auth import Token, parse_tokens
from server.robots import RobotRegistry, load_robots

if TYPE_CHECKING:
    from server.notify import NotifyTarget

LOOPBACK_NAMES = frozenset({"localhost", "127.0.0.1", "::1"})


def is_loopback(host: str) -> bool:
    if host in LOOPBACK_NAMES:
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


class Settings(BaseSettings):
    # hide_input_in_errors: a refused setting's error never quotes the environment (API tokens are secrets).
    model_config = SettingsConfigDict(env_prefix="SCRAPELAB_", extra="ignore", hide_input_in_errors=True)

    data_dir: Path = Path("data")
    database_url: str | None = Field(
        default=None, description="Any SQLAlchemy URL; default: SQLite at <data_dir>/scrapelab.db."
    )
    host: str = "127.0.0.1"
    port: Annotated[int, Field(ge=1, le=65_535)] = 8000
    api_tokens: str = Field(default="", description="Comma-separated role:token (or role:token:name) entries.")
    api_tokens_file: Path | None = Field(default=None, description="A file of role:token lines.")
    public_read: bool = Field(default=True, description="Anyone may read (viewer rights) without a token.")
    max_concurrent_jobs: Annotated[int, Field(ge=1, le=256)] = max(1, os.cpu_count() or 1)
    abort_grace_s: Annotated[float, Field(gt=0, le=600)] = 10.0
    kill_grace_s: Annotated[float, Field(gt=0, le=600)] = 5.0
    heartbeat_timeout_s: Annotated[float, Field(gt=0, le=3600)] = 60.0
    poll_interval_s: Annotated[float, Field(gt=0, le=5)] = 0.1
    web_dir: Path = Field(
        default=Path(__file__).resolve().parents[1] / "web", description="The dashboard's files, served at /."
    )
    rerun_viewer: bool = Field(default=True, description="Run the Rerun gRPC proxy and web viewer for live runs.")
    rerun_grpc_port: Annotated[int, Field(ge=1, le=65_535)] = 9876
    rerun_web_port: Annotated[int, Field(ge=1, le=65_535)] = 9090
    rerun_memory_limit: str = "1GiB"
    viser_view: bool = Field(default=True, description="Give each scraping run a live viser 3D view.")
    public_host: str | None = Field(default=None, description="The host name in viewer links (default: host).")
    worker_nice: Annotated[int, Field(ge=0, le=19, description="Workers' niceness: requests before jobs.")] = 10
    robots: str = Field(
        default="",
        description="The robots scraping jobs may name besides 'sim': inline JSON, or a YAML or JSON file's path.",
    )
    session_ttl_s: Annotated[
        float, Field(gt=0, le=7 * 86_400, description="How long a browser's sign-in (the read-only cookie) lasts.")
    ] = 12 * 3600.0
    # Notifications outside the browser (server/notify.py) when a run needs attention or fails.
    notify_urls: str = Field(
        default="",
        description="Apprise URLs, separated by commas or spaces (e.g. 'ntfy://ntfy.sh/lab-robot, "
        "mailto://user:pass@example.org'): each gets one message per run that needs attention or fails.",
    )
    notify_timeout_s: Annotated[float, Field(gt=0, le=120, description="The limit of one try to send.")] = 5.0
    notify_retries: Annotated[int, Field(ge=0, le=20, description="Tries after a failed one, with backoff.")] = 3
    notify_backoff_s: Annotated[
        float, Field(ge=0, le=600, description="The wait before the first retry (doubled each time).")
    ] = 2.0
    public_url: str | None = Field(
        default=None,
        description="The dashboard's address in notifications' links (default: http://<public host>:<port>).",
    )
    replay_idle_s: Annotated[
        float, Field(gt=0, le=7 * 86_400, description="A 3D replay's process ends after this long without a viewer.")
    ] = 600.0
    max_replays: Annotated[
        int,
        Field(
            ge=1,
            le=64,
            description="How many 3D replays (a process of a few hundred MB each) may run at once; beyond, "
            "opening another is refused (503) until one ends.",
        ),
    ] = 4
    # Where workers run (server/jobs/executor.py): this machine's processes, or a Ray cluster's nodes.
    executor: Literal["local", "ray", "inline"] = Field(
        default="local",
        description="local: OS processes here; ray: a cluster; inline: threads of the service (tests, a demo).",
    )
    ray_address: str | None = Field(
        default=None, description="The Ray cluster's head, host:port of its GCS (e.g. 10.0.0.5:6379), for executor ray."
    )
    ray_namespace: str = Field(default="scrapelab", description="The Ray namespace of the jobs' actors.")
    ray_auth_token: SecretStr | None = Field(
        default=None,
        description="The cluster's Ray token (its nodes started with RAY_AUTH_MODE=token and this "
        "RAY_AUTH_TOKEN): given to the service's Ray driver only. Unset: the driver takes Ray's own "
        "RAY_AUTH_MODE / RAY_AUTH_TOKEN / ~/.ray/auth_token from the service's environment.",
    )
    ray_place_timeout_s: Annotated[
        float, Field(gt=0, le=3600, description="How long a job may wait for a node that can take it.")
    ] = 30.0

    @model_validator(mode="after")
    def _ray_configured(self) -> Self:
        if self.executor == "ray":
            import importlib.util

            if not self.ray_address:
                raise ValueError(
                    "SCRAPELAB_EXECUTOR=ray needs SCRAPELAB_RAY_ADDRESS: the head's host:port "
                    "(ray start --head prints it)"
                )
            if importlib.util.find_spec("ray") is None:
                raise ValueError("SCRAPELAB_EXECUTOR=ray needs Ray: pip install -e '.[ray]'")
        return self

    @model_validator(mode="after")
    def _safe(self) -> Self:
        if not is_loopback(self.host) and not self.configured_tokens:
            raise ValueError(
                f"refusing to listen on {self.host} without API tokens: set SCRAPELAB_API_TOKENS "
                "(e.g. 'operator:<secret>,viewer:<secret>') or SCRAPELAB_API_TOKENS_FILE, or listen on 127.0.0.1"
            )
        self.tokens  # noqa: B018  (parse now: a malformed token list fails at start-up, not on a request)
        self.robot_registry  # noqa: B018  (and a robot the service cannot drive safely, too)
        if self.notify_urls.strip():
            self.notify_targets  # noqa: B018  (and a notification URL Apprise cannot use)
        if self.public_url is not None and not self.public_url.startswith(("http://", "https://")):
            raise ValueError(
                "SCRAPELAB_PUBLIC_URL must be the dashboard's http:// or https:// address, e.g. https://lab.example.org"
            )
        return self

    @property
    def sqlalchemy_url(self) -> str:
        return self.database_url or f"sqlite:///{(self.data_dir / 'scrapelab.db').resolve()}"

    @property
    def jobs_dir(self) -> Path:
        return self.data_dir / "jobs"

    @property
    def local_token_file(self) -> Path:
        return self.data_dir / "admin.token"

    @cached_property
    def configured_tokens(self) -> list[Token]:
        tokens = parse_tokens(self.api_tokens, "SCRAPELAB_API_TOKENS")
        if self.api_tokens_file is not None:
            try:
                text = self.api_tokens_file.read_text()
            except (OSError, UnicodeDecodeError) as err:
                reason = err.strerror if isinstance(err, OSError) else "not a text file"
                raise ValueError(f"cannot read SCRAPELAB_API_TOKENS_FILE {self.api_tokens_file}: {reason}") from err
            tokens += parse_tokens(text, f"SCRAPELAB_API_TOKENS_FILE ({self.api_tokens_file})")
        return tokens

    @cached_property
    def robot_registry(self) -> RobotRegistry:
        """The built-in simulation and the robots of ``SCRAPELAB_ROBOTS``, validated."""
        return load_robots(self.robots)

    @cached_property
    def notify_targets(self) -> list[NotifyTarget]:
        """The notification URLs of ``SCRAPELAB_NOTIFY_URLS``, each checked by Apprise."""
        from server.notify import parse_targets  # Apprise loads its plugins: only when notifications are set

        return parse_targets(self.notify_urls, self.notify_timeout_s)

    @property
    def dashboard_url(self) -> str:
        """The dashboard as people reach it, without a trailing slash."""
        if self.public_url:
            return self.public_url.rstrip("/")
        host = self.public_host or ("localhost" if self.host in ("0.0.0.0", "::") else self.host)
        host = f"[{host}]" if ":" in host else host
        return f"http://{host}:{self.port}"

    @cached_property
    def tokens(self) -> list[Token]:
        """The configured tokens; on loopback without any, one admin token made for local use."""
        if self.configured_tokens:
            return self.configured_tokens
        return [local_admin_token(self.local_token_file)]


def local_admin_token(path: Path) -> Token:
    """An admin token kept in ``data/admin.token`` (mode 0600), made on first start."""
    import secrets

    path.parent.mkdir(parents=True, exist_ok=True)
    if not path.exists():
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
        with os.fdopen(fd, "w") as handle:
            handle.write(secrets.token_urlsafe(24) + "\n")
    return Token(role="admin", secret=path.read_text().strip(), name="local-admin")
