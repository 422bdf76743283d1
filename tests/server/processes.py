"""The service as an operator runs it: ``scrapelab serve`` in a process of its own, on loopback."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import httpx

from server.telemetry import free_port
from tests.server.conftest import TOKEN_SETTING

SCRAPELAB = Path(sys.executable).with_name("scrapelab")


class ServiceProcess:
    """``scrapelab serve`` with the given data directory (and database), its output in a log file."""

    def __init__(self, data_dir: Path, log: Path, database_url: str | None = None, **settings: Any) -> None:
        self.port = free_port()
        self.log = log
        self.env = {
            **os.environ,
            "SCRAPELAB_DATA_DIR": str(data_dir),
            "SCRAPELAB_PORT": str(self.port),
            "SCRAPELAB_API_TOKENS": TOKEN_SETTING,
            "SCRAPELAB_POLL_INTERVAL_S": "0.05",
            "SCRAPELAB_RERUN_VIEWER": "false",
            "SCRAPELAB_VISER_VIEW": "false",
            **({"SCRAPELAB_DATABASE_URL": database_url} if database_url else {}),
            **{f"SCRAPELAB_{key.upper()}": str(value) for key, value in settings.items()},
        }
        self.process: subprocess.Popen[bytes] | None = None
        self.url = f"http://127.0.0.1:{self.port}"

    def start(self, timeout: float = 60.0) -> ServiceProcess:
        with open(self.log, "ab") as log:
            self.process = subprocess.Popen(
                [str(SCRAPELAB), "serve"], env=self.env, stdout=log, stderr=subprocess.STDOUT, start_new_session=True
            )
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            assert self.process.poll() is None, f"the service exited: {self.output()[-2000:]}"
            try:
                if httpx.get(f"{self.url}/api/health", timeout=2).status_code == 200:
                    return self
            except httpx.HTTPError:
                pass
            time.sleep(0.2)
        raise AssertionError(f"the service did not start: {self.output()[-2000:]}")

    def health(self) -> dict[str, Any]:
        return httpx.get(f"{self.url}/api/health", timeout=10).json()  # type: ignore[no-any-return]

    def kill(self) -> None:
        """``kill -9``: no shutdown of any kind (the workers it started live on in their own sessions)."""
        assert self.process is not None
        os.kill(self.process.pid, signal.SIGKILL)
        self.process.wait()

    def stop(self) -> None:
        if self.process is not None and self.process.poll() is None:
            self.process.send_signal(signal.SIGTERM)
            try:
                self.process.wait(timeout=30)
            except subprocess.TimeoutExpired:
                self.kill()

    def output(self) -> str:
        return self.log.read_text(errors="replace") if self.log.exists() else ""
