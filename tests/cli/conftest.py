import subprocess
import sys


def run_cli(*args: str, timeout: float = 180) -> subprocess.CompletedProcess[str]:
    """``scrapelab <args>`` in a fresh interpreter, as a person runs it (no input), its output captured."""
    return subprocess.run(
        [sys.executable, "-m", "scrapelab.cli", *args],
        capture_output=True,
        text=True,
        timeout=timeout,
        check=False,
        stdin=subprocess.DEVNULL,
    )
