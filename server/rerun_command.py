"""The installed ``rerun`` command, and the environment every process scrapelab runs Rerun in gets.

That environment turns Rerun's usage analytics off. Rerun 0.41 reads the switch from one place:
``analytics.json`` in its configuration directory (``$XDG_CONFIG_HOME/rerun``, else
``~/.config/rerun``), the file ``rerun analytics disable`` writes. There is no variable to turn them
off (``FORCE_RERUN_ANALYTICS`` only forces them on; ``CI`` turns them off, but changes other tools'
behaviour too). So the environment points ``XDG_CONFIG_HOME`` at a directory of scrapelab's own
with that file, analytics off, and sets ``FORCE_RERUN_ANALYTICS=0`` against an inherited ``1``.
Every ``rerun`` command records a usage event when analytics are on (``rerun rrd verify`` too); the
Python SDK collects none on its own (no login, no catalog here), and gets the same environment so
that none of its native code could either.

.. warning:: A configuration file rerun cannot parse makes it write a fresh one, analytics on.
   The file is therefore written whole (all the fields rerun requires) and atomically.

.. warning:: The web viewer that ``rerun --serve-web`` serves sends its own usage events from the
   browser (to ``tel.rerun.io``), whatever this file says, and no page can switch them off: the
   service serves that viewer's files itself, under a policy that blocks them
   (server/api/routes/viewer.py).
"""

from __future__ import annotations

import functools
import json
import os
import re
import shutil
import subprocess
import tempfile
from pathlib import Path

import rerun_cli

RERUN = Path(rerun_cli.__file__).with_name("rerun")
"""The rerun binary itself (``.venv/bin/rerun`` is a Python script that runs it as its child)."""


def analytics_off_env(config_home: Path | None = None) -> dict[str, str]:
    """The variables that give a process Rerun's settings with analytics off, kept in
    ``config_home`` (default: a directory of scrapelab's own, in the user's cache)."""
    if config_home is None:
        return dict(_default_env())
    settings = config_home / "rerun" / "analytics.json"
    text = json.dumps(
        {
            "analytics_enabled": False,
            "analytics_id": "scrapelab-analytics-off",
            "metadata": {},
            "config_file_path": str(settings),
            "data_dir_path": str(config_home / "rerun" / "analytics-data"),  # never written while off
        }
    )
    try:
        current = settings.read_text()
    except OSError:
        current = None
    if current != text:
        settings.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=settings.parent, prefix=".analytics.", suffix=".json")
        with os.fdopen(fd, "w") as handle:
            handle.write(text)
        os.replace(tmp, settings)
    return {"XDG_CONFIG_HOME": str(config_home), "FORCE_RERUN_ANALYTICS": "0"}


@functools.cache
def _default_env() -> dict[str, str]:
    cache = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache")
    try:
        return analytics_off_env(cache / "scrapelab" / "rerun-config")
    except OSError:  # no writable home: a private directory for this process's life
        return analytics_off_env(Path(tempfile.mkdtemp(prefix="scrapelab-rerun-config-")))


def rerun_environ(config_home: Path | None = None) -> dict[str, str]:
    """This process's environment with Rerun's analytics off: for a ``rerun`` child."""
    return {**os.environ, **analytics_off_env(config_home)}


def run_rerun(args: list[str], timeout: float) -> subprocess.CompletedProcess[str]:
    """``rerun *args`` with analytics off; output captured; TimeoutExpired past ``timeout`` seconds."""
    command = str(RERUN) if RERUN.exists() else (shutil.which("rerun") or "rerun")
    return subprocess.run(
        [command, *args],
        env=rerun_environ(),
        stdin=subprocess.DEVNULL,
        capture_output=True,
        text=True,
        timeout=timeout,
        check=False,
    )


def verify(path: Path, timeout: float) -> str | None:
    """None if ``rerun rrd verify`` accepts the recording, else what it found wrong (one line)."""
    done = run_rerun(["rrd", "verify", str(path)], timeout)
    if done.returncode == 0:
        return None
    found = _first_error(done.stderr).removeprefix(f'"{path}": ')  # the path is the caller's to give
    return found or f"rerun rrd verify exited with code {done.returncode}"


def rewrite(source: Path, target: Path, timeout: float) -> int:
    """Write what decodes of ``source`` (recording and blueprint) to ``target``, a complete
    ``.rrd`` with its footer (``rerun rrd merge --continue-on-error``); returns its chunk count.
    RuntimeError when rerun fails."""
    done = run_rerun(["rrd", "merge", "--continue-on-error", str(source), "-o", str(target)], timeout)
    if done.returncode != 0 or not target.exists():
        raise RuntimeError(_first_error(done.stderr) or f"rerun rrd merge exited with code {done.returncode}")
    return chunk_count(target, timeout)


def chunk_count(path: Path, timeout: float) -> int:
    """How many chunks a recording holds (``rerun rrd stats --no-decode``: read, not decoded)."""
    done = run_rerun(["rrd", "stats", "--no-decode", str(path)], timeout)
    found = re.search(r"^num_chunks = (.+)$", done.stdout, re.MULTILINE)
    digits = re.sub(r"\D", "", found.group(1)) if found else ""  # thousands are set apart by thin spaces
    if done.returncode != 0 or not digits:
        raise RuntimeError(_first_error(done.stderr) or "rerun rrd stats gave no chunk count")
    return int(digits)


_ANSI = re.compile(r"\x1b\[[0-9;]*m")


def _first_error(output: str) -> str:
    lines = [_ANSI.sub("", line).strip() for line in output.splitlines()]
    for line in lines:
        if line and " INFO " not in line and not line.startswith("Error: Verification failed"):
            return line[:300]
    return ""
