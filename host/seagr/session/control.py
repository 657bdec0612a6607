"""The control socket of a running session (seagr-host stop / resume reach it), its client side, and stop/resume by opening the port when no session runs."""
from __future__ import annotations

import asyncio
import hashlib
import os
import re
import socket
import stat
from pathlib import Path
from typing import Callable

from .. import _protocol as P
from ..board.blocking import BlockingLink
from ..board.link import LinkError, NackError
from .operator import Operator

SOCKET_TIMEOUT_S = 3.0  # a client waits this long for the session's answer
STALE_WAIT_S = 0.5  # a socket whose session does not answer this fast was left by a killed one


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
    """A local socket (AF_UNIX, owner-only) on which seagr-host stop / resume reach this session, served by its loop."""

    def __init__(self, port: str, operator: Operator) -> None:
        self.operator = operator
        self.path = socket_path(port)
        self._server: asyncio.AbstractServer | None = None
        self._tasks: set[asyncio.Task[None]] = set()

    async def open(self) -> None:
        """Listen (a socket left by a killed session is replaced; a live one is refused: ControlError)."""
        if self.path.exists():
            if await _answers(self.path, STALE_WAIT_S):
                raise ControlError(f"{self.path}: another session already listens for {self.operator.link.port}")
            self.path.unlink(missing_ok=True)  # left by a session that was killed
        old = os.umask(0o177)
        try:
            self._server = await asyncio.start_unix_server(self._serve, path=str(self.path))
        finally:
            os.umask(old)
        os.chmod(self.path, 0o600)

    async def _serve(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        """Answer one command per connection (from this user only)."""
        try:
            sock = writer.get_extra_info("socket")
            if _peer_uid(sock) != os.getuid():
                writer.write(b"error: not your session\n")
                return
            raw = await asyncio.wait_for(reader.read(64), SOCKET_TIMEOUT_S)
            command = raw.decode("ascii", "replace").strip().lower()
            answer = await self.operator.do(command, "seagr-host " + command)
            writer.write((answer + "\n").encode())
            await writer.drain()
        except (OSError, asyncio.TimeoutError):
            pass
        except Exception as exc:  # keep serving: the next seagr-host stop must still work
            self.operator.echo(f"control socket: {type(exc).__name__}: {exc}")
        finally:
            writer.close()

    async def close(self) -> None:
        """Stop listening and remove the socket."""
        if self._server is not None:
            self._server.close()
            await self._server.wait_closed()
            self._server = None
        self.path.unlink(missing_ok=True)


async def _answers(path: Path, timeout_s: float) -> bool:
    """Whether a session listens on path (asked on the loop: connect and ask its port)."""
    try:
        reader, writer = await asyncio.wait_for(asyncio.open_unix_connection(str(path)), timeout_s)
    except (OSError, asyncio.TimeoutError):
        return False
    try:
        writer.write(b"port\n")
        await writer.drain()
        return (await asyncio.wait_for(reader.readline(), timeout_s)).startswith(b"ok")
    except (OSError, asyncio.TimeoutError):
        return False
    finally:
        writer.close()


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
    link = BlockingLink(port, reconnect=False)
    try:
        link.open()
        try:
            link.command(P.Stop() if command == "stop" else P.Resume())
        except NackError as exc:
            if command == "stop" or exc.reason != P.NackReason.STOPPED:
                raise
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
    if command == "resume" and flags & P.StatusFlag.ESTOP_OPEN:
        echo(f"{name}: RESUME refused on {port}: the e-stop loop on D7 is open, and the robot stays stopped; close the "
             "loop, then resume")
        return 1
    if command == "resume" and not latched:
        echo(f"{name}: {port} resumed: the board greets on its own (offline fallback) until a seagr-host run connects")
        return 0
    echo(f"{name}: the board did not confirm: STOP is {'latched' if latched else 'not latched'}")
    return 1
