"""What the service tells a job besides its job file (the live viewer's address, the 3D view's port).

A worker process gets it as its environment. A job run in a thread of the service (the inline
executor) cannot have an environment of its own, so it is given to the thread here instead:
``get`` reads the thread's overlay first, then the process's environment.
"""

from __future__ import annotations

import os
import threading
from collections.abc import Iterator, Mapping
from contextlib import contextmanager

_local = threading.local()


def get(name: str, default: str | None = None) -> str | None:
    overlay: Mapping[str, str] | None = getattr(_local, "env", None)
    if overlay is not None and name in overlay:
        return overlay[name]
    return os.environ.get(name, default)


def environ() -> dict[str, str]:
    """The environment for a process the job starts: the process's, with the thread's overlay."""
    return {**os.environ, **(getattr(_local, "env", None) or {})}


@contextmanager
def given(env: Mapping[str, str]) -> Iterator[None]:
    """Run the block with ``env`` as this thread's job environment."""
    before = getattr(_local, "env", None)
    _local.env = dict(env)
    try:
        yield
    finally:
        _local.env = before
