"""What a process that starts others on a cluster's node asks of the kernel for them."""

from __future__ import annotations

import ctypes
import signal
from collections.abc import Callable
from typing import Any

_PR_SET_PDEATHSIG = 1


def _load_prctl() -> Callable[..., Any] | None:
    try:
        return ctypes.CDLL(None, use_errno=True).prctl  # type: ignore[no-any-return]
    except (OSError, AttributeError):  # not Linux: no parent-death signal
        return None


# Looked up once, in the parent: between fork and exec the child only calls it (no dlopen, no lock).
_prctl = _load_prctl()


def die_with_parent() -> None:
    """A ``preexec_fn``: the child gets SIGTERM when the process that started it dies (on a node
    that is lost, its Ray worker goes and takes the job's processes with it).

    .. warning:: The signal follows the *thread* that started the child: start it from the main
       thread, where Ray runs a synchronous actor's methods.
    """
    if _prctl is not None:
        _prctl(_PR_SET_PDEATHSIG, int(signal.SIGTERM), 0, 0, 0)
