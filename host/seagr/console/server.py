"""The console's server: a session hook that serves the console (Starlette on uvicorn, in a thread) while the session runs."""
from __future__ import annotations

import socket
import threading
import time
from typing import Any, Callable

from .app import Page, default_pages, make_app
from .calibration import Calibration
from .security import Guard, is_loopback, new_secret, write_token
from .state import ConsoleState

__all__ = ["Console", "ConsoleError", "Page"]
DEFAULT_HOST = "127.0.0.1"
START_WAIT_S = 5.0


class ConsoleError(Exception):
    """The console cannot start; the message says why."""


class Console:
    """One console for one session: open(session) binds and serves, close(session) stops; see the module docstring."""

    def __init__(self, host: str = DEFAULT_HOST, port: int = 0, *, preview: bool = True,
                 echo: Callable[[str], None] = print, token: bool | None = None) -> None:
        self.host, self.port, self.echo = host, port, echo
        self.preview_mode = "blur" if preview else "off"
        self.need_token = (not is_loopback(host)) if token is None else token
        self.token = new_secret() if self.need_token else None
        self.csrf = new_secret()
        self.pages: list[Page] = default_pages()
        self.state = ConsoleState()
        self.closing = False
        self.viewers = 0  # preview streams open now
        self.frames_sent = 0  # preview pictures sent, all streams together
        self.events_sent = 0  # state events sent, all event streams together
        self.session: Any = None
        self.tap: Any = None
        self.calibration: Calibration | None = None
        self.token_path: Any = None
        self._sub: Any = None
        self._server: Any = None
        self._thread: threading.Thread | None = None
        self._sock: socket.socket | None = None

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
            sock.listen(16)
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

    def open(self, session: Any) -> None:
        """Subscribe to the session's records, read the board's state, bind and start serving; print the address."""
        import uvicorn
        self.session = session
        self.state.fold = session.orchestrator.summary.fold  # the session's one fold: today's counters
        self._sub = session.bus.subscribe("console", self.state.add, queue_size=2000)
        self._read_board(session.link)
        self.calibration = Calibration(session.link)
        if self.preview_mode == "blur" and session.frames is not None:
            from .preview import FrameTap
            self.tap = FrameTap(session.frames, lambda: getattr(session.orchestrator, "tracker", None),
                                on_fps=self.state.set_preview_fps)
        try:
            self.bind()
        except ValueError as exc:
            self.close(session)
            raise ConsoleError(str(exc)) from None
        sock = self._sock
        guard = Guard(make_app(self), port=self.port, bind_host=self.host, token=self.token, csrf=self.csrf)
        config = uvicorn.Config(guard, log_level="warning", access_log=False, lifespan="off", http="h11", ws="none",
                                timeout_graceful_shutdown=1)
        self._server = uvicorn.Server(config)
        self._thread = threading.Thread(target=self._server.run, kwargs={"sockets": [sock]}, name="seagr-console",
                                        daemon=True)
        self._thread.start()
        deadline = time.monotonic() + START_WAIT_S
        while not self._server.started and self._thread.is_alive() and time.monotonic() < deadline:
            time.sleep(0.01)
        if self.token is not None:
            self._store_token()
        everywhere = " (every address of this machine)" if self.host in ("0.0.0.0", "::") else ""
        self.echo(f"{session.name}: console on {self.url}" + (f"?token={self.token}" if self.token else "")
                  + everywhere + ("" if self.tap is not None else " (no preview)"))
        if self.token is not None:
            self.echo(f"{session.name}: console token shown once; it is also in {self.token_path} (owner-only); "
                      f"every request needs it")

    def _store_token(self) -> None:
        """Write the token to an owner-only file in the control folder (gone when the console closes)."""
        from ..session.control import ControlError, runtime_dir
        try:
            self.token_path = runtime_dir() / f"console-{self.port}.token"
            write_token(self.token_path, self.token)
        except (ControlError, OSError) as exc:
            self.token_path = None
            self.echo(f"console: token not stored: {exc}")

    def _read_board(self, link: Any) -> None:
        """The state before the first record: STATUS flags, gate, distance, and d_min/d_max."""
        from .. import _protocol as P
        from ..board.link import LinkError
        try:
            st = link.status()
            self.state.set_flags(int(st.flags))
            self.state.gate = P.GateState(st.gate_state).name.lower()
            self.state.link = {"state": "up" if link.up else "down", "reason": "", "fw_version": None}
            self.state.set_gate_limits(link.config_get(P.ConfigKey.D_MIN_MM), link.config_get(P.ConfigKey.D_MAX_MM))
        except (LinkError, ValueError):
            pass

    def close(self, session: Any) -> None:
        """Jogged joints back to neutral, stop serving, drop the subscription, the preview and the token file."""
        self.closing = True
        if self.calibration is not None:
            self.calibration.close()
        if self._server is not None:
            self._server.should_exit = True
        if self._thread is not None:
            self._thread.join(5.0)
        if self.tap is not None:
            self.tap.close()
        if self._sock is not None:
            self._sock.close()
        if self._sub is not None:
            session.bus.unsubscribe(self._sub)
            self._sub = None
        if self.token_path is not None:
            self.token_path.unlink(missing_ok=True)
