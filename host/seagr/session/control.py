"""Operator control of a running session: STOP and RESUME from keys on the terminal and from a local control socket (seagr-host stop / resume)."""
from __future__ import annotations

import hashlib
import os
import re
import socket
import stat
import threading
from pathlib import Path
from typing import Callable

from .. import _protocol as P
from ..board.link import Link, LinkError
from .operator import Operator

SOCKET_TIMEOUT_S = 3.0  # a client waits this long for the session's answer


class ControlError(Exception):
    """The control socket cannot be used; the message says why."""


def runtime_dir() -> Path:
    """The per-user folder for control sockets ($XDG_RUNTIME_DIR/seagr, else /tmp/seagr-UID), owner-only."""
    base = os.environ.get("XDG_RUNTIME_DIR")
    folder = Path(base) / "seagr" if base and os.path.isdir(base) else Path(f"/tmp/seagr-{os.getuid()}")
    try:
        folder.mkdir(mode=0o700, exist_ok=True)
        st = folder.lstat()
    except OSError as exc:
        raise ControlError(f"{folder}: {exc.strerror}") from None
    if not stat.S_ISDIR(st.st_mode) or st.st_uid != os.getuid():
        raise ControlError(f"{folder} is not a folder of yours: control sockets refused")
    if st.st_mode & 0o077:
        raise ControlError(f"{folder} is open to other users (mode {st.st_mode & 0o777:o}): control sockets refused")
    return folder


def socket_path(port: str) -> Path:
    """The control socket of the session that holds port (named after the port's real path)."""
    real = os.path.realpath(port)
    slug = re.sub(r"[^A-Za-z0-9]+", "_", real).strip("_")
    if len(slug) > 60:
        slug = slug[:40] + "_" + hashlib.sha256(real.encode()).hexdigest()[:12]
    return runtime_dir() / f"run-{slug}.sock"


class ControlServer:
    """A local socket (AF_UNIX, owner-only) on which seagr-host stop / resume reach this session."""

    def __init__(self, port: str, operator: Operator) -> None:
        self.operator = operator
        self.path = socket_path(port)
        if self.path.exists():
            try:
                _ask(self.path, "port", 0.5)
            except ControlError:
                self.path.unlink(missing_ok=True)  # left by a session that was killed
            else:
                raise ControlError(f"{self.path}: another session already listens for {port}")
        self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        old = os.umask(0o177)
        try:
            self._sock.bind(str(self.path))
            self._sock.listen(4)
        finally:
            os.umask(old)
        os.chmod(self.path, 0o600)
        self._sock.settimeout(0.2)
        self._closing = False
        self._thread = threading.Thread(target=self._serve, name="seagr-control", daemon=True)
        self._thread.start()

    def _serve(self) -> None:
        """Answer one command per connection until closed."""
        while not self._closing:
            try:
                conn, _ = self._sock.accept()
            except socket.timeout:
                continue
            except OSError:
                return
            with conn:
                conn.settimeout(SOCKET_TIMEOUT_S)
                try:
                    if _peer_uid(conn) != os.getuid():
                        conn.sendall(b"error: not your session\n")
                        continue
                    command = conn.recv(64).decode("ascii", "replace").strip().lower()
                    conn.sendall((self.operator.do(command, "seagr-host " + command) + "\n").encode())
                except OSError:
                    continue
                except Exception as exc:  # keep serving: the next seagr-host stop must still work
                    self.operator.echo(f"control socket: {type(exc).__name__}: {exc}")

    def close(self) -> None:
        """Stop listening and remove the socket."""
        self._closing = True
        try:
            self._sock.close()
        except OSError:
            pass
        self._thread.join(1.0)
        self.path.unlink(missing_ok=True)


def _peer_uid(conn: socket.socket) -> int:
    """The user id of the process at the other end (SO_PEERCRED)."""
    import struct
    creds = conn.getsockopt(socket.SOL_SOCKET, socket.SO_PEERCRED, struct.calcsize("3i"))
    return struct.unpack("3i", creds)[1]


def _ask(path: Path, command: str, timeout_s: float = SOCKET_TIMEOUT_S) -> str:
    """Send one command to a session's socket; its answer (ControlError when nobody listens)."""
    try:
        with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as s:
            s.settimeout(timeout_s)
            s.connect(str(path))
            s.sendall(command.encode() + b"\n")
            data = b""
            while not data.endswith(b"\n"):
                chunk = s.recv(512)
                if not chunk:
                    break
                data += chunk
    except (FileNotFoundError, ConnectionRefusedError):
        raise ControlError(f"{path}: no session listens") from None
    except OSError as exc:
        raise ControlError(f"{path}: {exc}") from None
    return data.decode("utf-8", "replace").strip()


def _remove_stale(path: Path) -> None:
    """Remove a socket nobody listens on (left by a session that was killed; not one just bound)."""
    import time
    try:
        if time.time() - path.stat().st_mtime < 5.0:
            return
        with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as s:
            s.settimeout(0.5)
            s.connect(str(path))
    except ConnectionRefusedError:
        path.unlink(missing_ok=True)
    except OSError:
        pass


def sessions() -> dict[str, Path]:
    """The running sessions of this user: port -> control socket (stale sockets skipped)."""
    found = {}
    for path in sorted(runtime_dir().glob("run-*.sock")):
        try:
            answer = _ask(path, "port", 1.0)
        except ControlError:
            _remove_stale(path)
            continue
        if answer.startswith("ok: "):
            found[answer[4:]] = path
    return found


def ask_session(port: str | None, command: str) -> tuple[str, str] | None:
    """Send command to the running session on port (or the only running one): (its port, its answer); None when none runs."""
    if port is not None:
        path = socket_path(port)
        try:
            return port, _ask(path, command)
        except ControlError:
            return None
    running = sessions()
    if not running:
        return None
    if len(running) > 1:
        raise ControlError(f"{len(running)} sessions run ({', '.join(running)}): give --port")
    (only, path), = running.items()
    return only, _ask(path, command)


def operator_command(name: str, command: str, port_spec: str | None, echo: Callable[[str], None] = print) -> int:
    """stop / resume: through a running session's socket, or else by opening the port (which resets an Uno); exit status."""
    from ..board import ports

    port = None
    try:
        port = ports.resolve(port_spec) if port_spec else None
        asked = ask_session(port, command)
    except (ports.PortError, ControlError) as exc:
        raise ControlError(str(exc)) from None
    if asked is not None:
        where, answer = asked
        echo(f"{name}: the seagr-host session on {where} answered: {answer}")
        return 0 if answer.startswith("ok") else 1
    if port is None:
        try:
            port = ports.resolve("auto")
        except ports.PortError as exc:
            raise ControlError(f"no seagr-host run is running, and {exc}") from None
    problem = ports.check(port)
    if problem:
        raise ControlError(problem)
    echo(f"{name}: no seagr-host run holds {port}: opening it. Opening an Uno's port resets the board "
         f"(a gesture in progress ends; it boots in about 2 s{', which clears STOP by itself' if command == 'resume' else ''})")
    link = Link(port, reconnect=False)
    try:
        link.open()
        link.command(P.Stop() if command == "stop" else P.Resume())
        flags = link.status().flags
        latched = bool(flags & P.StatusFlag.LATCHED)
    except LinkError as exc:
        raise ControlError(f"link: {exc}") from None
    finally:
        link.close()
    if command == "stop" and latched:
        echo(f"{name}: STOP latched on {port}: the robot stays still (step-back still works) until seagr-host resume "
             "or the next port open, which resets an Uno and clears STOP")
        return 0
    if command == "resume" and not latched and flags & P.StatusFlag.ESTOP_OPEN:
        echo(f"{name}: STOP cleared on {port}, but the e-stop loop on D7 is open: the robot stays stopped until it is closed")
        return 0
    if command == "resume" and not latched:
        echo(f"{name}: {port} resumed: the board greets on its own (offline fallback) until a seagr-host run connects")
        return 0
    echo(f"{name}: the board did not confirm: STOP is {'latched' if latched else 'not latched'}")
    return 1
