"""The record bus: stamps each record once and offers it to isolated subscribers (inline folds, or threads with bounded queues)."""
from __future__ import annotations

import queue
import threading
import time
from typing import Any, Callable

from .kinds import Record, wall_now

QUEUE_SIZE = 10_000  # records a threaded subscriber may fall behind before its records are dropped


class Subscription:
    """One subscriber: its callback, and how many records it was given, missed or failed on."""

    def __init__(self, name: str, callback: Callable[[Record], None], inline: bool, queue_size: int) -> None:
        self.name, self.callback, self.inline = name, callback, inline
        self.delivered = 0
        self.dropped = 0  # its queue was full: the record was not given to it
        self.failed = 0  # its callback raised
        self.last_error: str | None = None
        self._queue: queue.Queue[Record | None] | None = None if inline else queue.Queue(maxsize=queue_size)
        self._thread: threading.Thread | None = None
        if not inline:
            self._thread = threading.Thread(target=self._run, name=f"seagr-sub-{name}", daemon=True)
            self._thread.start()

    def offer(self, record: Record) -> None:
        """Give it a record without ever blocking the publisher."""
        if self._queue is None:
            self._call(record)
            return
        try:
            self._queue.put_nowait(record)
        except queue.Full:
            self.dropped += 1

    def _call(self, record: Record) -> None:
        """Run the callback, counting an exception instead of raising it."""
        try:
            self.callback(record)
            self.delivered += 1
        except Exception as exc:  # a failing subscriber is isolated from the publisher and the others
            self.failed += 1
            self.last_error = f"{type(exc).__name__}: {exc}"

    def _run(self) -> None:
        """The subscriber's thread: deliver queued records until told to stop (None)."""
        assert self._queue is not None
        while True:
            record = self._queue.get()
            try:
                if record is None:
                    return
                self._call(record)
            finally:
                self._queue.task_done()

    def flush(self, timeout_s: float) -> bool:
        """Wait until its queue is empty (True) or timeout_s passed (False)."""
        if self._queue is None:
            return True
        deadline = time.monotonic() + timeout_s
        while self._queue.unfinished_tasks:
            if time.monotonic() >= deadline:
                return False
            time.sleep(0.002)
        return True

    def close(self, timeout_s: float) -> None:
        """Stop its thread after the records already queued."""
        if self._queue is None or self._thread is None:
            return
        try:
            self._queue.put(None, timeout=timeout_s)
        except queue.Full:
            return
        self._thread.join(timeout_s)

    def health(self) -> dict[str, Any]:
        """Its counters as plain values."""
        return {"name": self.name, "delivered": self.delivered, "dropped": self.dropped, "failed": self.failed,
                "last_error": self.last_error}


class RecordBus:
    """Stamps each published record once (wall clock, monotonic, since start) and offers it to every subscriber."""

    def __init__(self, clock: Callable[[], float] = time.monotonic, wall: Callable[[], str] = wall_now) -> None:
        self._clock, self._wall = clock, wall
        self.t0 = clock()
        self._subs: list[Subscription] = []
        self._lock = threading.Lock()
        self.published = 0

    def t_ms(self) -> float:
        """Milliseconds since the bus was created (the t_ms of every record)."""
        return (self._clock() - self.t0) * 1000.0

    def subscribe(self, name: str, callback: Callable[[Record], None], inline: bool = False,
                  queue_size: int = QUEUE_SIZE) -> Subscription:
        """Add a subscriber: on its own thread with a bounded queue, or inline for cheap non-blocking folds."""
        sub = Subscription(name, callback, inline, queue_size)
        with self._lock:
            self._subs.append(sub)
        return sub

    def unsubscribe(self, sub: Subscription) -> None:
        """Remove a subscriber and stop its thread."""
        with self._lock:
            if sub in self._subs:
                self._subs.remove(sub)
        sub.close(1.0)

    def publish(self, record: Record) -> Record:
        """Stamp the record and offer it to every subscriber; never raises from a subscriber, never blocks."""
        now = self._clock()
        record.mono_ms = now * 1000.0
        record.t_ms = (now - self.t0) * 1000.0
        record.wall = self._wall()
        with self._lock:
            subs = list(self._subs)
            self.published += 1
        for sub in subs:
            sub.offer(record)
        return record

    def flush(self, timeout_s: float = 5.0) -> bool:
        """Wait until every threaded subscriber has taken what was published (False when one is still behind)."""
        deadline = time.monotonic() + timeout_s
        with self._lock:
            subs = list(self._subs)
        return all([s.flush(max(0.0, deadline - time.monotonic())) for s in subs])

    def health(self) -> list[dict[str, Any]]:
        """Every subscriber's delivered, dropped and failed counts."""
        with self._lock:
            return [s.health() for s in self._subs]

    def trouble(self) -> list[str]:
        """One sentence per subscriber that dropped or failed records."""
        out = []
        for h in self.health():
            if h["dropped"] or h["failed"]:
                out.append(f"subscriber {h['name']}: {h['dropped']} record(s) dropped (queue full), "
                           f"{h['failed']} failed" + (f" (last: {h['last_error']})" if h["last_error"] else ""))
        return out

    def close(self, timeout_s: float = 5.0) -> None:
        """Deliver what is queued and stop every subscriber's thread."""
        self.flush(timeout_s)
        with self._lock:
            subs, self._subs = list(self._subs), []
        for s in subs:
            s.close(timeout_s)
