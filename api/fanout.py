"""Fan-out of a run's live events from the worker reader threads to the SSE subscribers' event loops.

Each subscriber owns a bounded asyncio queue on its own loop. Publishing never blocks the publisher: when a
slow subscriber's queue is full its oldest event is dropped, so the newest state and the end always arrive.
"""

from __future__ import annotations

import asyncio
import threading
from collections import defaultdict
from dataclasses import dataclass, field
from typing import Any

END_EVENT = "end"


@dataclass(eq=False)
class Subscription:
    """One SSE client's view of one run."""

    run_id: str
    loop: asyncio.AbstractEventLoop
    events: asyncio.Queue = field(default_factory=lambda: asyncio.Queue(maxsize=512))

    def offer(self, event: dict[str, Any]) -> None:
        """Enqueue on the subscriber's loop, dropping the oldest event when full."""
        if self.events.full():
            self.events.get_nowait()
        self.events.put_nowait(event)


class Fanout:
    """Registry of subscriptions per run; safe to publish from any thread."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._subscribers: dict[str, set[Subscription]] = defaultdict(set)

    def subscribe(self, run_id: str) -> Subscription:
        """Register a subscriber (call on the subscriber's running event loop)."""
        subscription = Subscription(run_id, asyncio.get_running_loop())
        with self._lock:
            self._subscribers[run_id].add(subscription)
        return subscription

    def unsubscribe(self, subscription: Subscription) -> None:
        with self._lock:
            subscribers = self._subscribers.get(subscription.run_id)
            if subscribers is not None:
                subscribers.discard(subscription)
                if not subscribers:
                    del self._subscribers[subscription.run_id]

    def publish(self, run_id: str, event: dict[str, Any]) -> None:
        """Hand `event` ({"event": name, "data": {...}}) to every subscriber of `run_id`."""
        with self._lock:
            subscribers = tuple(self._subscribers.get(run_id, ()))
        for subscription in subscribers:
            try:
                subscription.loop.call_soon_threadsafe(subscription.offer, event)
            except RuntimeError:  # that subscriber's loop has closed; it unsubscribes itself
                pass


class Decimator:
    """Lets a telemetry sample through only when at least `1 / max_rate_hz` of run time has passed (pure)."""

    def __init__(self, max_rate_hz: float) -> None:
        self._min_interval_s = 1.0 / max_rate_hz
        self._last_t_s: float | None = None

    def admit(self, t_s: float) -> bool:
        if self._last_t_s is not None and t_s - self._last_t_s < self._min_interval_s * 0.999:
            return False
        self._last_t_s = t_s
        return True
