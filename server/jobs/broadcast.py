"""Fan-out of live job messages to stream subscribers (server-sent events), never blocking the sender.

Each subscriber has a bounded queue; when it is full the oldest message is dropped, so a slow
browser loses frames instead of slowing the supervisor or the other subscribers.
"""

from __future__ import annotations

import asyncio
import threading
from typing import Any

ALL_JOBS = "*"


class Subscription:
    def __init__(self, topic: str, loop: asyncio.AbstractEventLoop, maxsize: int) -> None:
        self.topic = topic
        self.loop = loop
        self.queue: asyncio.Queue[dict[str, Any]] = asyncio.Queue(maxsize=maxsize)
        self.dropped = 0

    def _put(self, item: dict[str, Any]) -> None:  # on the subscriber's event loop
        if self.queue.full():
            self.queue.get_nowait()
            self.dropped += 1
        self.queue.put_nowait(item)


class Broadcaster:
    def __init__(self, maxsize: int = 512) -> None:
        self.maxsize = maxsize
        self._subscriptions: dict[str, set[Subscription]] = {}
        self._lock = threading.Lock()

    def subscribe(self, topic: str) -> Subscription:
        subscription = Subscription(topic, asyncio.get_running_loop(), self.maxsize)
        with self._lock:
            self._subscriptions.setdefault(topic, set()).add(subscription)
        return subscription

    def unsubscribe(self, subscription: Subscription) -> None:
        with self._lock:
            self._subscriptions.get(subscription.topic, set()).discard(subscription)

    def publish(self, topic: str, item: dict[str, Any]) -> None:
        """From any thread."""
        with self._lock:
            targets = list(self._subscriptions.get(topic, ()))
        for subscription in targets:
            try:
                subscription.loop.call_soon_threadsafe(subscription._put, item)
            except RuntimeError:  # its loop has closed: the client is gone
                self.unsubscribe(subscription)
