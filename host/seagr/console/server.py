"""The console's server: a session hook that serves the console (Starlette on uvicorn, on the session's loop) while the session runs."""
from __future__ import annotations

import asyncio
import contextlib
import logging
import socket
import time
from typing import Any, Callable

from .. import records as R
from .app import Page, default_pages, make_app
from .calibration import Calibration
from .limits import (BACKLOG, BODY_MAX, CONNECTIONS_MAX, HEAD_TIMEOUT_S, BodyLimit, Limits, LogCounter, accept_trouble,
                     connection_cap, protocol_class)
from .security import Guard, is_loopback, new_secret, write_token
from .state import ConsoleState

__all__ = ["Console", "ConsoleError", "Page"]
DEFAULT_HOST = "127.0.0.1"
START_WAIT_S = 5.0
STOP_WAIT_S = 5.0


class ConsoleError(Exception):
    """The console cannot start; the message says why."""


class Console:
    """One console for one session: open(session) binds and serves, close(session) stops; see the module docstring."""

    def __init__(self, host: str = DEFAULT_HOST, port: int = 0, *, preview: bool = True,
                 echo: Callable[[str], None] = print, token: bool | None = None,
                 max_connections: int = CONNECTIONS_MAX, head_timeout_s: float = HEAD_TIMEOUT_S,
                 body_max: int = BODY_MAX) -> None:
        self.host, self.port, self.echo = host, port, echo
        self.limits = Limits(self._say, cap=max_connections, head_timeout_s=head_timeout_s, body_max=body_max)
        self.preview_mode = "blur" if preview else "off"
        self.need_token = (not is_loopback(host)) if token is None else token
        self.token = new_secret() if self.need_token else None
        self.csrf = new_secret()
        self.pages: list[Page] = default_pages()
        self.state = ConsoleState()
        self.closing = False
        self.viewers = 0  # preview streams open now
        self.images_sent = 0  # preview pictures sent, all streams together
        self.events_sent = 0  # state events sent, all event streams together
        self.session: Any = None
        self.tap: Any = None
        self.calibration: Calibration | None = None
        self.token_path: Any = None
        self._sub: Any = None
        self._server: Any = None
        self._task: asyncio.Task[None] | None = None
        self._sock: socket.socket | None = None
        self._log: LogCounter | None = None
        self._loop_handler: Any = None
        self._loop_before: Any = None
        self._propagated = True  # the uvicorn logger's propagate before the console counted its records

    def bind(self) -> None:
        """Take the address now (before the link opens), so a port in use is said at start; ValueError when it cannot."""
        if self._sock is not None:
            return
        family = socket.AF_INET6 if ":" in self.host else socket.AF_INET
        try:
            sock = socket.socket(family, socket.SOCK_STREAM)
        except OSError as exc:
            raise ValueError(f"--console {self.host}:{self.port}: {exc.strerror}") from None
        try:
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            sock.bind((self.host, self.port))
            sock.listen(BACKLOG)
        except OSError as exc:
            sock.close()
            raise ValueError(f"--console {self.host}:{self.port}: cannot listen there: {exc.strerror}") from None
        self._sock = sock
        self.port = sock.getsockname()[1]

    @property
    def operator(self) -> Any:
        """The session's operator (STOP/RESUME, as from the keys and the control socket)."""
        return self.session.operator

    @property
    def url(self) -> str:
        """The console's address for a browser."""
        host = f"[{self.host}]" if ":" in self.host else self.host
        return f"http://{'127.0.0.1' if host in ('0.0.0.0', '[::]') else host}:{self.port}/"

    async def open(self, session: Any) -> None:
        """On the session's loop: fold its records, read the board's state, bind and serve (uvicorn on this loop)."""
        import uvicorn
        self.session = session
        self.state.fold = session.orchestrator.summary.fold  # the session's one fold: today's counters
        self._sub = session.bus.subscribe("console", self.state.add, inline=True)  # presentation only, on the loop
        await self._read_board(session.link)
        self.calibration = Calibration(session.link, echo=session.echo)
        loop = asyncio.get_running_loop()
        if self.preview_mode == "blur" and session.images is not None:
            from .preview import ImageTap
            self.tap = ImageTap(session.images, lambda: getattr(session.orchestrator, "tracker", None), loop,
                                on_fps=self.state.set_preview_fps)
        try:
            self.bind()
        except ValueError as exc:
            await self.close(session)
            raise ConsoleError(str(exc)) from None
        sock = self._sock
        assert sock is not None
        self.limits.cap = connection_cap(self.limits.cap)
        guard = Guard(make_app(self), port=self.port, bind_host=self.host, token=self.token, csrf=self.csrf)
        config = uvicorn.Config(BodyLimit(guard, self.limits), log_config=None, log_level="warning", access_log=False,
                                lifespan="off", http=protocol_class(self.limits), ws="none", backlog=BACKLOG,
                                timeout_graceful_shutdown=1)
        self._count_troubles(loop, sock)
        self._server = _LoopServer(config)
        self._task = loop.create_task(self._server.serve(sockets=[sock]), name="seagr-console-server")
        deadline = time.monotonic() + START_WAIT_S
        while not self._server.started and not self._task.done() and time.monotonic() < deadline:
            await asyncio.sleep(0.01)
        if self._task.done() and self._task.exception() is not None:
            raise ConsoleError(f"--console {self.host}:{self.port}: the server did not start: {self._task.exception()}")
        if self.token is not None:
            self._store_token()
        everywhere = " (every address of this machine)" if self.host in ("0.0.0.0", "::") else ""
        self.echo(f"{session.name}: console on {self.url}" + (f"?token={self.token}" if self.token else "")
                  + everywhere + ("" if self.tap is not None else " (no preview)"))
        if self.token is not None:
            self.echo(f"{session.name}: console token shown once; it is also in {self.token_path} (owner-only); "
                      f"every request needs it")

    def _count_troubles(self, loop: asyncio.AbstractEventLoop, sock: socket.socket) -> None:
        """uvicorn's log and the loop's failed accepts on this socket become counted notices (no traceback each)."""
        self._log = LogCounter(self.limits)
        uv = logging.getLogger("uvicorn")
        uv.addHandler(self._log)
        self._propagated = uv.propagate  # given back at close()
        uv.propagate = False
        self._loop_before = loop.get_exception_handler()
        self._loop_handler = accept_trouble(self.limits, sock.fileno(), self._loop_before)
        loop.set_exception_handler(self._loop_handler)

    def _say(self, text: str) -> None:
        """A notice of the console's (a refusal, a failure, counted): terminal, log and page, through the records."""
        session = self.session
        if session is None:
            self.echo(f"console: {text}")
            return
        notice = R.Notice(source="console", message=text)
        try:
            on_loop = asyncio.get_running_loop() is session.loop
        except RuntimeError:
            on_loop = False
        if on_loop:
            session.bus.publish(notice)
        elif not session.orchestrator.hand_in(notice):
            self.echo(f"console: {text}")

    def _store_token(self) -> None:
        """Write the token to an owner-only file in the control folder (gone when the console closes)."""
        from ..session.control import ControlError, runtime_dir
        try:
            self.token_path = runtime_dir() / f"console-{self.port}.token"
            write_token(self.token_path, self.token)
        except (ControlError, OSError) as exc:
            self.token_path = None
            self.echo(f"console: token not stored: {exc}")

    async def _read_board(self, link: Any) -> None:
        """The state before the first record: STATUS flags, gate, distance, and d_min/d_max."""
        from .. import _protocol as P
        from ..board.link import LinkError
        try:
            st = await link.status()
            self.state.set_flags(int(st.flags))
            self.state.gate = P.GateState(st.gate_state).name.lower()
            self.state.link = {"state": "up" if link.up else "down", "reason": "", "fw_version": None}
            self.state.set_gate_limits(await link.config_get(P.ConfigKey.D_MIN_MM),
                                       await link.config_get(P.ConfigKey.D_MAX_MM))
        except (LinkError, ValueError):
            pass

    async def close(self, session: Any) -> None:
        """Jogged joints back to neutral, stop serving, drop the subscription, the preview and the token file."""
        self.closing = True
        if self.calibration is not None:
            await self.calibration.close()
        if self._server is not None:
            self._server.should_exit = True
        if self._task is not None:
            hurry = getattr(session, "hurry", None) or asyncio.Event()  # a second Ctrl-C: no waiting for the browsers
            hurried = asyncio.ensure_future(hurry.wait())
            await asyncio.wait((self._task, hurried), timeout=STOP_WAIT_S, return_when=asyncio.FIRST_COMPLETED)
            hurried.cancel()
            if not self._task.done():  # connections that do not close in time are closed now
                self._server.force_exit = True
                self._task.cancel()
            await asyncio.gather(self._task, hurried, return_exceptions=True)
            self._task = None
        self.limits.flush()
        if self._log is not None:
            uv = logging.getLogger("uvicorn")
            uv.removeHandler(self._log)
            uv.propagate = self._propagated
            self._log = None
        loop = asyncio.get_running_loop()
        if self._loop_handler is not None and loop.get_exception_handler() is self._loop_handler:
            loop.set_exception_handler(self._loop_before)
        self._loop_handler = None
        if self.tap is not None:
            await asyncio.to_thread(self.tap.close)  # its thread may be encoding: joined off the loop
        if self._sock is not None:
            self._sock.close()
        if self._sub is not None:
            session.bus.unsubscribe(self._sub)
            self._sub = None
        if self.token_path is not None:
            self.token_path.unlink(missing_ok=True)


class _LoopServer:
    """uvicorn's Server on the session's loop: the session owns SIGINT and SIGTERM, so uvicorn installs no handlers."""

    def __new__(cls, config: Any) -> Any:
        import uvicorn

        class Server(uvicorn.Server):
            """uvicorn.Server without its signal capture."""

            def capture_signals(self) -> contextlib.AbstractContextManager[None]:  # type: ignore[override]
                """The session's loop handles the signals."""
                return contextlib.nullcontext()
        return Server(config)
