"""The control socket of a running session (seagr-host stop / resume reach it), its folder (a private fallback when the usual one is not this user's), its client side and discovery, the loop's quiet error handler, and stop/resume by opening the port when no session runs."""
from __future__ import annotations

import asyncio
import errno
import hashlib
import os
import re
import socket
import stat
import tempfile
import time
from pathlib import Path
from typing import Any, Callable

from .. import _protocol as P
from ..board.blocking import BlockingLink
from ..board.link import LinkError, NackError
from .operator import Operator

SOCKET_TIMEOUT_S = 3.0  # a client waits this long for the session's answer; the session waits this long for a command
FIND_TIMEOUT_S = 1.0  # discovery waits this long for each session's answer
STALE_WAIT_S = 0.5  # a socket whose session does not answer this fast was left by a killed one
MAX_CLIENTS = 16  # connections served at once; one more is answered "busy" and closed at once
COMMAND_LIMIT = 64  # bytes of one command line
RESOURCE_ERRNOS = (errno.EMFILE, errno.ENFILE, errno.ENOBUFS, errno.ENOMEM)  # accept() pauses, tries again (asyncio: 1 s)
SETTLED_S = 2.0  # a resource shortage with no repeat for this long is said to be over (with its count)
REPEAT_SAY_S = 60.0  # an error that keeps repeating is said again (with its count) at most this often


class ControlError(Exception):
    """The control socket cannot be used; the message says why."""


class ControlBusy(ControlError):
    """A session's socket accepted the connection but did not answer in time: the session lives, held up."""


def _primary_dir() -> Path:
    """The usual folder: $XDG_RUNTIME_DIR/seagr, else /tmp/seagr-UID."""
    base = os.environ.get("XDG_RUNTIME_DIR")
    return Path(base) / "seagr" if base and os.path.isdir(base) else Path(f"/tmp/seagr-{os.getuid()}")


def _problem(folder: Path) -> str | None:
    """Why folder may not hold control sockets (None: it may): a real folder (not a link) of this user, owner-only."""
    try:
        st = folder.lstat()
    except OSError as exc:
        return exc.strerror or str(exc)
    if stat.S_ISLNK(st.st_mode):
        return "is a symbolic link"
    if not stat.S_ISDIR(st.st_mode):
        return "is not a folder"
    if st.st_uid != os.getuid():
        return f"belongs to another user (uid {st.st_uid})"
    if st.st_mode & 0o077:
        return f"is open to other users (mode {st.st_mode & 0o777:o})"
    return None


def _fallbacks(primary: Path) -> list[Path]:
    """Private folders made when the usual one could not be used (PRIMARY-xxxxxxxx beside it), those still fit."""
    try:
        found = sorted(primary.parent.glob(glob_escape(primary.name) + "-*"))
    except OSError:
        return []
    return [f for f in found if _problem(f) is None]


def glob_escape(name: str) -> str:
    """A file name as a literal glob pattern."""
    return re.sub(r"([*?\[])", r"[\1]", name)


def choose_dir() -> tuple[Path, str | None]:
    """The folder this session's control socket (and console token) go in, and a line saying why it is not the usual one.

    The usual folder is made owner-only if absent; when it is not usable (another user's, a symbolic link, open to
    others) a private fallback beside it is used (an earlier one of this user's, else a new one made by mkdtemp):
    discovery (sockets()) finds it there."""
    primary = _primary_dir()
    try:
        primary.mkdir(mode=0o700)
    except FileExistsError:
        pass
    except OSError:
        pass  # said below, as the folder's problem
    problem = _problem(primary)
    if problem is None:
        return primary, None
    earlier = _fallbacks(primary)
    try:
        folder = earlier[0] if earlier else Path(tempfile.mkdtemp(prefix=primary.name + "-", dir=primary.parent))
    except OSError as exc:
        raise ControlError(f"{primary} {problem}, and no private folder could be made beside it: {exc.strerror}") from None
    return folder, f"{primary} {problem}: control socket in {folder} instead (seagr-host stop and resume look there)"


def runtime_dir() -> Path:
    """The per-user folder for control sockets and the console's token (owner-only; see choose_dir)."""
    return choose_dir()[0]


def socket_dirs() -> list[Path]:
    """Every folder of this user where a session's control socket may be (the usual one and private fallbacks)."""
    primary = _primary_dir()
    return ([primary] if _problem(primary) is None else []) + _fallbacks(primary)


def socket_name(port: str) -> str:
    """The control socket's file name for the session that holds port (named after the port's real path)."""
    real = os.path.realpath(port)
    slug = re.sub(r"[^A-Za-z0-9]+", "_", real).strip("_")
    if len(slug) > 60:
        slug = slug[:40] + "_" + hashlib.sha256(real.encode()).hexdigest()[:12]
    return f"run-{slug}.sock"


def socket_path(port: str) -> Path:
    """Where the control socket of the session on port is: the existing one in any of this user's folders, else
    its name in the usual folder (nothing is made: clients such as seagr-host stop never create folders)."""
    name = socket_name(port)
    for folder in socket_dirs():
        if (folder / name).exists():
            return folder / name
    return _primary_dir() / name


class ControlServer:
    """A local socket (AF_UNIX, owner-only) on which seagr-host stop / resume reach this session, served by its loop:
    each connection in a task of its own (an idle client holds up nobody), at most MAX_CLIENTS at once, each bounded
    in size (one line of COMMAND_LIMIT bytes) and time (SOCKET_TIMEOUT_S to send it)."""

    def __init__(self, port: str, operator: Operator) -> None:
        self.port, self.operator = port, operator
        self.path = Path(socket_name(port))  # in its folder once open
        self._server: asyncio.AbstractServer | None = None
        self._clients = 0

    async def open(self) -> None:
        """Listen (a socket left by a killed session is replaced; a live one is refused: ControlError). A folder
        that is not this user's is said, and a private one used instead."""
        existing = socket_path(self.port)
        if existing.exists():
            if await _answers(existing, STALE_WAIT_S):
                raise ControlError(f"{existing}: another session already listens for {self.port}")
            existing.unlink(missing_ok=True)  # left by a session that was killed
        folder, note = choose_dir()
        if note:
            self.operator.echo(f"control: {note}")
        self.path = folder / socket_name(self.port)
        self.path.unlink(missing_ok=True)
        old = os.umask(0o177)
        try:
            self._server = await asyncio.start_unix_server(self._serve, path=str(self.path), limit=COMMAND_LIMIT)
        finally:
            os.umask(old)
        os.chmod(self.path, 0o600)

    async def _serve(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        """Answer one command per connection (from this user only)."""
        self._clients += 1
        try:
            sock = writer.get_extra_info("socket")
            if _peer_uid(sock) != os.getuid():
                writer.write(b"error: not your session\n")
                return
            if self._clients > MAX_CLIENTS:
                writer.write(f"error: busy ({MAX_CLIENTS} connections open): try again\n".encode())
                return
            try:
                raw = await asyncio.wait_for(reader.readline(), SOCKET_TIMEOUT_S)
            except ValueError:  # longer than a command
                writer.write(b"error: not a command\n")
                return
            if not raw:  # closed without a command
                return
            command = raw.decode("ascii", "replace").strip().lower()
            answer = await self.operator.do(command, "seagr-host " + command)
            writer.write((answer + "\n").encode())
            await asyncio.wait_for(writer.drain(), SOCKET_TIMEOUT_S)
        except (OSError, asyncio.TimeoutError):
            pass
        except Exception as exc:  # keep serving: the next seagr-host stop must still work
            self.operator.echo(f"control socket: {type(exc).__name__}: {exc}")
        finally:
            self._clients -= 1
            writer.close()

    async def close(self) -> None:
        """Stop listening and remove the socket."""
        if self._server is not None:
            self._server.close()
            await self._server.wait_closed()
            self._server = None
            self.path.unlink(missing_ok=True)


class LoopErrors:
    """The session loop's exception handler: each kind of error said once, its repeats counted (said again with the
    count at most every REPEAT_SAY_S), never a traceback per failure. Out of file handles (EMFILE and the like),
    asyncio's servers stop accepting for a second and try again: for the control socket that is said once and its
    end with its count (the console's own handler, installed over this one, takes its socket's failures first).
    close() says the counts not yet said."""

    KINDS_KEPT = 32  # distinct kinds of error counted apart; more share one count ("other")

    def __init__(self, echo: Callable[[str], None], name: str) -> None:
        self.echo, self.name = echo, name
        self._counts: dict[tuple[Any, ...], int] = {}  # kind -> failures not yet said
        self._said_at: dict[tuple[Any, ...], float] = {}
        self._messages: dict[tuple[Any, ...], str] = {}  # kind -> the message it was first seen with
        self._last_shortage = 0.0
        self._shortage: int = 0  # accept() failures for want of resources since the shortage began
        self._watching = False

    def __call__(self, loop: asyncio.AbstractEventLoop, context: dict[str, Any]) -> None:
        """One error the loop could not hand to anybody."""
        exc = context.get("exception")
        message = str(context.get("message", ""))
        if message.startswith("socket.accept()") and isinstance(exc, OSError) and exc.errno in RESOURCE_ERRNOS:
            self._shortage += 1
            self._last_shortage = time.monotonic()
            if self._shortage == 1:
                self.echo(f"{self.name}: out of system resources ({exc.strerror}): the control socket stops accepting "
                          "connections and tries again every second (repeats are counted, not printed)")
            if not self._watching:
                self._watching = True
                loop.call_later(SETTLED_S, self._settled, loop)
            return
        if "._start_serving" in message and isinstance(exc, (OSError, ValueError)):
            self._late_retry()  # an accept() retry asyncio left pending when a server closed
            return
        key: tuple[Any, ...] = (type(exc).__name__, getattr(exc, "errno", None), message[:40])
        if key not in self._said_at and len(self._said_at) >= self.KINDS_KEPT:
            key = ("other",)
        now = time.monotonic()
        if key not in self._said_at:
            self._said_at[key], self._counts[key] = now, 0
            self._messages[key] = "other errors" if key == ("other",) else f"error {message[:80]!r} ({type(exc).__name__})"
            loop.default_exception_handler(context)
            return
        self._counts[key] += 1
        if now - self._said_at[key] >= REPEAT_SAY_S:
            self._say_count(key, now)

    def _late_retry(self) -> None:
        """After a shortage asyncio retries accept() a second later; a retry whose server has closed meanwhile fails
        (its socket is gone): nothing is wrong, so it is only counted (said at close), never a traceback."""
        key = ("late accept retry",)
        if key not in self._said_at:
            self._said_at[key], self._counts[key] = time.monotonic(), 0
            self._messages[key] = "accept() retry after its server had closed"
        self._counts[key] += 1

    def _say_count(self, key: tuple[Any, ...], now: float) -> None:
        """The repeats of one kind since it was last said."""
        self.echo(f"{self.name}: the loop's {self._messages[key]} came again "
                  f"{self._counts[key]} time(s) in {now - self._said_at[key]:.0f} s")
        self._said_at[key], self._counts[key] = now, 0

    def _settled(self, loop: asyncio.AbstractEventLoop) -> None:
        """A while after the last shortage: over (said, with its count), or look again later."""
        left = SETTLED_S - (time.monotonic() - self._last_shortage)
        if left > 0:
            loop.call_later(left, self._settled, loop)
            return
        self.echo(f"{self.name}: system resources are back: accepting connections again "
                  f"({self._shortage} accept() failure(s) while they lacked)")
        self._shortage, self._watching = 0, False

    def close(self) -> None:
        """At the loop's end: the repeats not yet said, and a shortage that had not ended, with their counts."""
        now = time.monotonic()
        for key, count in self._counts.items():
            if count:
                self._say_count(key, now)
        if self._shortage:
            self.echo(f"{self.name}: at close the control socket still lacked system resources "
                      f"({self._shortage} accept() failure(s) since the shortage began)")
            self._shortage, self._watching = 0, False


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
    """Send one command to a session's socket; its answer (ControlError when nobody listens, ControlBusy when the
    socket accepts but no answer comes in timeout_s)."""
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
    except TimeoutError:
        raise ControlBusy(f"a seagr-host run listens on {path} but did not answer in {timeout_s:.0f} s (its loop is "
                          "held up)") from None
    except BlockingIOError:  # AF_UNIX: the listening queue is full (the session cannot accept: out of file handles?)
        raise ControlBusy(f"a seagr-host run listens on {path} but accepts no connection now (its queue is full)") from None
    except OSError as exc:
        raise ControlError(f"{path}: {exc}") from None
    if not data:
        raise ControlBusy(f"a seagr-host run listens on {path} but closed the connection without an answer")
    return data.decode("utf-8", "replace").strip()


def _remove_stale(path: Path) -> None:
    """Remove a socket nobody listens on (left by a session that was killed; not one just bound)."""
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


def discover() -> tuple[dict[str, Path], list[ControlBusy]]:
    """The running sessions of this user: (port -> control socket of those that answered, the problems of those that
    accept but do not answer); stale sockets are skipped (and removed when old)."""
    found: dict[str, Path] = {}
    busy: list[ControlBusy] = []
    for folder in socket_dirs():
        for path in sorted(folder.glob("run-*.sock")):
            try:
                answer = _ask(path, "port", FIND_TIMEOUT_S)
            except ControlBusy as exc:
                busy.append(exc)
                continue
            except ControlError:
                _remove_stale(path)
                continue
            if answer.startswith("ok: "):
                found[answer[4:]] = path
    return found, busy


def sessions() -> dict[str, Path]:
    """The running sessions of this user that answer: port -> control socket."""
    return discover()[0]


def ask_session(port: str | None, command: str) -> tuple[str, str] | None:
    """Send command to the running session on port (or the only running one): (its port, its answer); None when none
    runs. A session that lives but does not answer is never taken for none: ControlError says so."""
    busy_hint = ": try again (the s key at its terminal also stops it)"
    if port is not None:
        path = socket_path(port)
        try:
            return port, _ask(path, command)
        except ControlBusy as exc:
            raise ControlError(f"{exc}{busy_hint}") from None
        except ControlError:
            return None
    running, busy = discover()
    if busy and not running:
        raise ControlError(f"{busy[0]}{busy_hint}")
    if busy:
        raise ControlError(f"{len(running) + len(busy)} sessions run, {len(busy)} of them not answering "
                           f"({busy[0]}): give --port")
    if not running:
        return None
    if len(running) > 1:
        raise ControlError(f"{len(running)} sessions run ({', '.join(running)}): give --port")
    (only, path), = running.items()
    try:
        return only, _ask(path, command)
    except ControlBusy as exc:
        raise ControlError(f"{exc}{busy_hint}") from None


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
    refused = False  # the board NACKed the RESUME (its e-stop loop was open): said whatever STATUS says after it
    try:
        link.open()
        try:
            link.command(P.Stop() if command == "stop" else P.Resume())
        except NackError as exc:
            if command == "stop" or exc.reason != P.NackReason.STOPPED:
                raise
            refused = True
        flags = link.status().flags
        latched = bool(flags & P.StatusFlag.LATCHED)
    except LinkError as exc:
        raise ControlError(f"link: {exc}") from None
    finally:
        link.close()
    if command == "stop" and latched:
        echo(f"{name}: STOP latched on {port}: nothing moves (every joint holds, no gesture, no step-back) until seagr-host resume "
             "or the next port open, which resets an Uno and clears STOP")
        return 0
    if command == "resume" and refused:
        now = ("is open, and the robot stays stopped; close the loop, then resume" if flags & P.StatusFlag.ESTOP_OPEN
               else "was open (closed since: the robot stays stopped until a resume; run it again)")
        echo(f"{name}: RESUME refused on {port}: the e-stop loop on D7 {now}")
        return 1
    if command == "resume" and flags & P.StatusFlag.ESTOP_OPEN:
        echo(f"{name}: {port} resumed, but the e-stop loop on D7 opened since: the robot stays stopped; close the "
             "loop, then resume")
        return 1
    if command == "resume" and not latched:
        echo(f"{name}: {port} resumed: the board greets on its own (offline fallback) until a seagr-host run connects")
        return 0
    echo(f"{name}: the board did not confirm: STOP is {'latched' if latched else 'not latched'}")
    return 1
