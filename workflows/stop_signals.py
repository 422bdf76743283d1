"""A job's stop signals (SIGTERM, SIGINT), wherever the job runs.

A job in a process of its own (``python -m server.worker``, ``scrapelab train``) gets them from the
operating system: :func:`on_stop_signal` installs the handler with :func:`signal.signal`. A job run in
a thread of the service (the inline executor, ``server/jobs/inline_executor.py``) cannot: Python
gives signals to the main thread only. There the handler is kept for the job's thread, and its
executor delivers the signal with :func:`deliver`, which calls the handler as the interpreter would
and, when the handler raises (an evaluation's ``Stopped``), raises that exception in the job's
thread, where a signal's would surface.
"""

from __future__ import annotations

import ctypes
import signal
import threading
from collections.abc import Callable
from types import FrameType
from typing import Any

Handler = Callable[[int, FrameType | None], Any]
STOP_SIGNALS = (signal.SIGTERM, signal.SIGINT)

_lock = threading.Lock()
_thread_handlers: dict[int, dict[signal.Signals, Handler]] = {}


def on_stop_signal(handler: Handler, signals: tuple[signal.Signals, ...] = STOP_SIGNALS) -> Callable[[], None]:
    """Have ``handler`` called on each of ``signals``; returns what puts the previous handlers back."""
    if threading.current_thread() is threading.main_thread():
        previous = {sig: signal.signal(sig, handler) for sig in signals}

        def restore_process() -> None:
            for sig, old in previous.items():
                signal.signal(sig, old)

        return restore_process
    ident = threading.get_ident()
    with _lock:
        table = _thread_handlers.setdefault(ident, {})
        saved = {sig: table.get(sig) for sig in signals}
        table.update(dict.fromkeys(signals, handler))

    def restore_thread() -> None:
        with _lock:
            table = _thread_handlers.get(ident, {})
            for sig, old in saved.items():
                if old is None:
                    table.pop(sig, None)
                else:
                    table[sig] = old

    return restore_thread


def forget(thread_ident: int) -> None:
    """The thread's job has ended: its handlers go with it."""
    with _lock:
        _thread_handlers.pop(thread_ident, None)


def deliver(thread_ident: int, sig: signal.Signals) -> bool:
    """``sig`` for the job running in thread ``thread_ident``: its handler runs here; an exception it
    raises is raised in that thread. False when the thread installed no handler for ``sig``."""
    with _lock:
        handler = _thread_handlers.get(thread_ident, {}).get(sig)
    if handler is None:
        return False
    try:
        handler(int(sig), None)
    except BaseException as err:  # the handler's way to stop the job: it must surface in the job
        raise_in_thread(thread_ident, _carrying(err))
    return True


def _carrying(err: BaseException) -> type[BaseException]:
    """A subclass of ``err``'s class whose instances carry ``err``'s arguments: an asynchronous
    exception is raised by its class alone."""
    cls = type(err)
    args = err.args

    def __init__(self: BaseException) -> None:
        cls.__init__(self, *args)

    return type(cls.__name__, (cls,), {"__init__": __init__, "__module__": cls.__module__})


def raise_in_thread(thread_ident: int, exception: type[BaseException]) -> bool:
    """Raise ``exception`` in thread ``thread_ident`` at its next Python instruction (CPython's
    ``PyThreadState_SetAsyncExc``). A thread blocked in native code sees it once it returns."""
    done = ctypes.pythonapi.PyThreadState_SetAsyncExc(ctypes.c_ulong(thread_ident), ctypes.py_object(exception))
    if done > 1:  # more than one thread state touched: undo, as CPython's documentation asks
        ctypes.pythonapi.PyThreadState_SetAsyncExc(ctypes.c_ulong(thread_ident), None)
        return False
    return done == 1
