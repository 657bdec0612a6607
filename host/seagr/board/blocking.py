"""BlockingLink: the board link with plain blocking calls, run on a private asyncio loop thread: for one-shot commands (doctor, calibrate, stop without a session, sim --session) and tests."""
from __future__ import annotations

import asyncio
import queue
import threading
from typing import Any, Awaitable, Callable, TypeVar

from .. import _protocol as P
from .link import Link, LinkEvent, LinkStats

T = TypeVar("T")
EVENTS_KEPT = 10_000  # events kept for next_event(); the oldest go first when nobody reads them
CLOSE_WAIT_S = 5.0


class BlockingLink:
    """A Link owned by its own loop thread ("seagr-link-loop"); each call hands its work to that loop and waits."""

    def __init__(self, port: str, **options: Any) -> None:
        self._events: queue.Queue[LinkEvent] = queue.Queue(maxsize=EVENTS_KEPT)
        self.link = Link(port, on_event=self._event, **options)
        self._loop = asyncio.new_event_loop()
        self._thread = threading.Thread(target=self._loop.run_forever, name="seagr-link-loop", daemon=True)
        self._thread.start()
        self._closed = False

    def _event(self, ev: LinkEvent) -> None:
        """Keep an event for next_event() (on the loop's thread)."""
        if self._events.full():
            self._events.get_nowait()
        self._events.put_nowait(ev)

    def run(self, work: Callable[..., Awaitable[T]], *args: Any, timeout_s: float | None = None) -> T:
        """Run work(*args) (a coroutine function, e.g. one of board.config's) on the link's loop; its result."""
        return asyncio.run_coroutine_threadsafe(work(*args), self._loop).result(timeout_s)

    def call(self, fn: Callable[..., T], *args: Any) -> T:
        """Run a plain function on the link's loop (send_raw, say); its result."""
        async def wrapper() -> T:
            """fn on the loop."""
            return fn(*args)
        return self.run(wrapper)

    @property
    def port(self) -> str:
        """The port's path."""
        return self.link.port

    @property
    def up(self) -> bool:
        """Whether the link is up."""
        return self.link.up

    @property
    def stats(self) -> LinkStats:
        """The link's counters (read-only from here)."""
        return self.link.stats

    @property
    def hello(self) -> P.Hello | None:
        """The board's last HELLO."""
        return self.link.hello

    def firmware_ms(self) -> float | None:
        """The firmware's clock now."""
        return self.link.firmware_ms()

    def open(self) -> P.Hello:
        """Open the port and wait for HELLO."""
        return self.run(self.link.open)

    def close(self) -> None:
        """Close the link and end the loop thread."""
        if self._closed:
            return
        self._closed = True
        try:
            self.run(self.link.close, timeout_s=CLOSE_WAIT_S)
        finally:
            self._loop.call_soon_threadsafe(self._loop.stop)
            self._thread.join(CLOSE_WAIT_S)
            if not self._thread.is_alive():
                self._loop.close()

    def __enter__(self) -> BlockingLink:
        self.open()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def command(self, msg: P.Message, reply: type[P.Message] | None = None,
                answer_ms: float | None = None) -> tuple[float, P.Message | None]:
        """Link.command, waited for."""
        return self.run(self.link.command, msg, reply, answer_ms)

    def greet(self, culture_id: int, gesture: int, alpha_q15: int, beta_q15: int, tone: int) -> float:
        """Link.greet, waited for."""
        return self.run(self.link.greet, culture_id, gesture, alpha_q15, beta_q15, tone)

    def status(self) -> P.Status:
        """Link.status, waited for."""
        return self.run(self.link.status)

    def config_get(self, key: int, index: int = 0) -> int:
        """Link.config_get, waited for."""
        return self.run(self.link.config_get, key, index)

    def config_set(self, key: int, index: int, value: int) -> int:
        """Link.config_set, waited for."""
        return self.run(self.link.config_set, key, index, value)

    def send_raw(self, data: bytes) -> None:
        """Link.send_raw, on the loop."""
        self.call(self.link.send_raw, data)

    def next_event(self, timeout_s: float | None = None) -> LinkEvent | None:
        """The next item of the event stream, or None after timeout_s."""
        try:
            return self._events.get(timeout=timeout_s)
        except queue.Empty:
            return None
