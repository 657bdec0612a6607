"""What one client may hold of the console: connections (a cap below the process's file handles), time to send a request's
head and body, a body's size; repeated trouble (refusals, accept failures, uvicorn's warnings) said once with a count."""
from __future__ import annotations

import asyncio
import logging
import os
import resource
import time
from dataclasses import dataclass, field
from typing import Any, Callable

CONNECTIONS_MAX = 256  # open connections at most (three browsers hold about 3 each)
HANDLES_KEPT = 128  # file handles the cap leaves to the link, the control socket, the camera, the log and the models
BACKLOG = 32  # connections accepted in one turn of the loop before the cap sees them (each a file handle for a moment)
HEAD_TIMEOUT_S = 10.0  # a request's head (request line and headers) must be complete this long after it may start
BODY_TIMEOUT_S = 10.0  # and its body this long after the head
BODY_MAX = 64 * 1024  # bytes of a request body at most (the console's POSTs are a few hundred bytes)
SAY_AGAIN_S = 60.0  # a repeated trouble is said again at most this often, with its count


def connection_cap(wanted: int = CONNECTIONS_MAX) -> int:
    """The connections the console may hold: wanted, or fewer so that HANDLES_KEPT handles and a full backlog's
    remain below RLIMIT_NOFILE beside those open now (at least 4)."""
    soft, _ = resource.getrlimit(resource.RLIMIT_NOFILE)
    if soft == resource.RLIM_INFINITY:
        return wanted
    try:
        open_now = len(os.listdir("/proc/self/fd"))
    except OSError:
        open_now = 64
    return max(4, min(wanted, soft - open_now - HANDLES_KEPT - BACKLOG))


class Repeats:
    """One kind of trouble: said the first time, then at most every SAY_AGAIN_S with how many times it came since."""

    def __init__(self, say: Callable[[str], None], what: str, clock: Callable[[], float] = time.monotonic) -> None:
        self.say, self.what, self.clock = say, what, clock
        self.count = 0  # all together
        self._unsaid = 0
        self._said_at: float | None = None

    def add(self, detail: str = "") -> None:
        """One more time."""
        self.count += 1
        now = self.clock()
        if self._said_at is None:
            self._said_at = now
            self.say(f"{self.what}{detail}; said once, repeats are counted")
            return
        self._unsaid += 1
        if now - self._said_at >= SAY_AGAIN_S:
            self.flush()

    def flush(self) -> None:
        """Say the count not yet said (at the console's close, or when SAY_AGAIN_S passed)."""
        if self._unsaid:
            self.say(f"{self.what}: {self._unsaid} more time(s) in the last {self.clock() - (self._said_at or 0):.0f} s")
            self._unsaid = 0
            self._said_at = self.clock()


@dataclass
class Limits:
    """The limits of one console and the counts of what they refused."""

    say: Callable[[str], None]
    cap: int = CONNECTIONS_MAX
    head_timeout_s: float = HEAD_TIMEOUT_S
    body_timeout_s: float = BODY_TIMEOUT_S
    body_max: int = BODY_MAX
    troubles: dict[str, Repeats] = field(default_factory=dict)

    def trouble(self, key: str, what: str, detail: str = "") -> None:
        """Count one refusal or failure of a kind (what: its sentence, said the first time)."""
        if key not in self.troubles:
            self.troubles[key] = Repeats(self.say, what)
        self.troubles[key].add(detail)

    def flush(self) -> None:
        """Say every count not yet said."""
        for r in self.troubles.values():
            r.flush()


def protocol_class(limits: Limits) -> type[asyncio.Protocol]:
    """uvicorn's h11 protocol with the connection cap (the oldest connection that has not begun a request makes room,
    else the new one is closed at once) and the head timeout (408, then closed); uvicorn itself has neither."""
    import h11
    from uvicorn.protocols.http.h11_impl import H11Protocol

    class Protocol(H11Protocol):
        """One console connection."""

        def __init__(self, *args: Any, **kwargs: Any) -> None:
            super().__init__(*args, **kwargs)
            self._made = 0.0
            self._head_timer: asyncio.TimerHandle | None = None

        def connection_made(self, transport: asyncio.Transport) -> None:  # type: ignore[override]
            """Take the connection if there is room (or room is made), and start the head's clock."""
            if len(self.connections) >= limits.cap and not self._make_room():
                self.transport = transport  # connection_lost closes it again
                limits.trouble("cap", f"refused a connection: {limits.cap} are open, the most it holds")
                transport.abort()
                return
            super().connection_made(transport)
            self._made = self.loop.time()
            self._arm()

        def _make_room(self) -> bool:
            """Close the oldest connection that is waiting for a request's head (idle or trickling); whether one was."""
            waiting = [c for c in self.connections if isinstance(c, Protocol) and c._waiting()]
            if not waiting:
                return False
            oldest = min(waiting, key=lambda c: c._made)
            limits.trouble("evicted", "closed the oldest idle connection to make room for a new one")
            oldest.connections.discard(oldest)
            oldest.transport.close()
            return True

        def _waiting(self) -> bool:
            """Whether this connection is between requests (no request begun, or the last one answered)."""
            return (self.conn.their_state is h11.IDLE and (self.cycle is None or self.cycle.response_complete)
                    and not self.transport.is_closing())

        def _arm(self) -> None:
            """Start (again) the time the next request's head has."""
            if self._head_timer is not None:
                self._head_timer.cancel()
            self._head_timer = self.loop.call_later(limits.head_timeout_s, self._head_late)

        def _head_late(self) -> None:
            """The head did not come in time: 408 and closed."""
            self._head_timer = None
            if self.conn.their_state is h11.IDLE and not self.transport.is_closing():
                limits.trouble("slow", f"closed a connection whose request did not arrive within "
                                       f"{limits.head_timeout_s:g} s (answered 408)")
                text = b"the request's head did not arrive in time\n"
                self.transport.write(b"HTTP/1.1 408 Request Timeout\r\nContent-Type: text/plain\r\nConnection: close\r\n"
                                     b"Content-Length: " + str(len(text)).encode() + b"\r\n\r\n" + text)
                self.transport.close()

        def handle_events(self) -> None:
            """uvicorn's, then the head's clock stops once the head is in."""
            super().handle_events()
            if self._head_timer is not None and self.conn.their_state is not h11.IDLE:
                self._head_timer.cancel()
                self._head_timer = None

        def on_response_complete(self) -> None:
            """uvicorn's, then the clock of the next request's head (on a kept-alive connection)."""
            super().on_response_complete()
            if not self.transport.is_closing() and self.conn.their_state is h11.IDLE:
                self._arm()

        def connection_lost(self, exc: Exception | None) -> None:
            """No clock left behind."""
            if self._head_timer is not None:
                self._head_timer.cancel()
                self._head_timer = None
            super().connection_lost(exc)

    return Protocol


class BodyLimit:
    """ASGI middleware: a body over body_max (by Content-Length, or counted as it streams) is a 413, one slower than
    body_timeout_s a 408, both closing the connection; a body within them is read (at most body_max in memory) and
    handed on."""

    def __init__(self, app: Any, limits: Limits) -> None:
        self.app, self.limits = app, limits

    async def __call__(self, scope: dict[str, Any], receive: Any, send: Any) -> None:
        """Check and read one request's body, then pass the request on."""
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        lim = self.limits
        length = dict(scope["headers"]).get(b"content-length", b"0")
        if not length.isdigit() or int(length) > lim.body_max:
            await self._refuse(send, 413, f"the request body is over {lim.body_max} bytes")
            return
        if scope["method"] in ("GET", "HEAD") and int(length) == 0:
            await self.app(scope, receive, send)
            return
        chunks, size = [], 0
        try:
            async with asyncio.timeout(lim.body_timeout_s):
                while True:
                    message = await receive()
                    if message["type"] == "http.disconnect":
                        return
                    body = message.get("body", b"")
                    size += len(body)
                    if size > lim.body_max:
                        await self._refuse(send, 413, f"the request body is over {lim.body_max} bytes")
                        return
                    chunks.append(body)
                    if not message.get("more_body", False):
                        break
        except TimeoutError:
            await self._refuse(send, 408, f"the request body did not arrive within {lim.body_timeout_s:g} s")
            return
        whole, given = b"".join(chunks), False

        async def replay() -> dict[str, Any]:
            """The body read, then what the connection says next (a disconnect)."""
            nonlocal given
            if not given:
                given = True
                return {"type": "http.request", "body": whole, "more_body": False}
            return await receive()
        await self.app(scope, replay, send)

    async def _refuse(self, send: Any, status: int, problem: str) -> None:
        """Answer status with the problem and close the connection (the rest of the body is not read)."""
        self.limits.trouble(str(status), f"refused a request ({status}): {problem}")
        text = f"refused: {problem}\n".encode()
        await send({"type": "http.response.start", "status": status,
                    "headers": [(b"content-type", b"text/plain; charset=utf-8"), (b"connection", b"close"),
                                (b"content-length", str(len(text)).encode()), (b"cache-control", b"no-store")]})
        await send({"type": "http.response.body", "body": text})


class LogCounter(logging.Handler):
    """uvicorn's log (invalid requests, an exception in a handler) as counted one-line notices, never a traceback each."""

    KINDS_KEPT = 16  # distinct messages counted apart; more share one count

    def __init__(self, limits: Limits) -> None:
        super().__init__(logging.WARNING)
        self.limits = limits
        self.kinds: set[str] = set()

    def emit(self, record: logging.LogRecord) -> None:
        """Count one log record by its message."""
        try:
            message = record.getMessage()
            if record.exc_info and record.exc_info[1] is not None:
                exc = record.exc_info[1]
                message += f": {type(exc).__name__}: {exc}"
            key = message[:100]
            if key not in self.kinds and len(self.kinds) >= self.KINDS_KEPT:
                key = "other"
            self.kinds.add(key)
            self.limits.trouble("log:" + key, f"{message[:300]}")
        except Exception:  # a log call never fails the caller
            self.handleError(record)


def accept_trouble(limits: Limits, sock_fd: int, before: Callable[..., Any] | None) -> Callable[..., Any]:
    """A loop exception handler: a failed accept() on the console's socket (EMFILE and the like; asyncio retries each
    second) counted once, anything else to the handler before (or asyncio's default)."""

    def handler(loop: asyncio.AbstractEventLoop, context: dict[str, Any]) -> None:
        """One exception the loop could not give to anyone."""
        sock = context.get("socket")
        if context.get("message", "").startswith("socket.accept()") and sock is not None and sock.fileno() == sock_fd:
            exc = context.get("exception")
            limits.trouble("accept", f"cannot accept connections ({exc}); retrying every second")
            return
        if before is not None:
            before(loop, context)
        else:
            loop.default_exception_handler(context)
    return handler
