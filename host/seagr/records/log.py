"""The interaction log: one JSON object per line, whole lines only, no names, badge ids hashed with a per-directory salt; survives a full disk or a removed file; read back line by line."""
from __future__ import annotations

import errno
import hashlib
import hmac
import json
import os
import stat
import threading
import time
from collections import deque
from pathlib import Path
from typing import Any, Callable, Iterator

from . import Record, RecordBus, Subscription, wall_now

# Keys that would carry personal data or images; write() refuses them.
FORBIDDEN_KEYS = {"name", "badge_id", "badge_text", "frame", "image", "face", "pixels", "transcript", "samples"}
SALT_BYTES = 16
SALT_NAME = "seagr.salt"  # the salt file of a log directory
BUFFER_LINES = 20_000  # lines that wait in memory while the log cannot be written; older ones are dropped
WARN_EVERY_S = 60.0  # at most one warning a minute about a log that cannot be written
RETRY_EVERY_S = 1.0  # how often a failing log is tried again
RECENT = 1000  # records kept in memory for tests and the console (bounded: memory stays flat)
MAX_LINE_CHARS = 1_000_000  # report skips longer lines (a log line is a few hundred characters)


class LogError(ValueError):
    """A record that must not be logged, a salt that must not be used, or a log that cannot be read."""


def badge_hash(badge_id: str, salt: bytes) -> str:
    """A badge id as a salted, keyed hash (HMAC-SHA256, 16 hex digits): stable within one log, not reversible."""
    return hmac.new(salt, badge_id.encode("utf-8"), hashlib.sha256).hexdigest()[:16]


def load_salt(path: str | Path) -> bytes:
    """The salt kept in a file (created with a random one when absent, mode 0600); refused when others may read it.

    Trailing whitespace (an editor's newline) is not part of the salt.
    """
    p = Path(path)
    try:
        st = p.stat()
    except FileNotFoundError:
        st = None
    except OSError as exc:
        raise LogError(f"{p}: cannot use as a salt file: {exc.strerror}") from None
    if st is not None:
        if not stat.S_ISREG(st.st_mode):
            raise LogError(f"{p}: the salt must be a regular file, not a {'directory' if stat.S_ISDIR(st.st_mode) else 'special file'}")
        if st.st_mode & 0o077:
            raise LogError(f"{p}: the salt file may be read by others (mode {stat.S_IMODE(st.st_mode):04o}); "
                           f"chmod 600 {p}")
        try:
            data = p.read_bytes().rstrip()
        except OSError as exc:
            raise LogError(f"{p}: cannot read the salt: {exc.strerror}") from None
        if len(data) < SALT_BYTES:
            raise LogError(f"{p}: a salt file holds at least {SALT_BYTES} bytes")
        return data
    salt = os.urandom(SALT_BYTES).hex().encode("ascii")  # text, so a person can copy it safely
    try:
        p.parent.mkdir(parents=True, exist_ok=True)
        fd = os.open(p, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    except FileExistsError:
        return load_salt(p)  # another process made it first
    except OSError as exc:
        raise LogError(f"{p}: cannot create the salt file: {exc.strerror}") from None
    with os.fdopen(fd, "wb") as f:
        f.write(salt)
    return salt


def default_salt_path(log_path: str | Path | None, log_dir: str | Path | None) -> Path | None:
    """The salt file shared by every log of a directory: DIR/seagr.salt beside the logs."""
    if log_dir is not None:
        return Path(log_dir) / SALT_NAME
    if log_path is not None:
        return Path(log_path).parent / SALT_NAME
    return None


def check_log_target(path: Path, is_dir: bool = False) -> str | None:
    """Why a log file (or log directory) cannot be written, None when it can (nothing is created)."""
    target = path if is_dir else path.parent
    probe = target
    while not probe.exists():
        if probe.parent == probe:
            break
        probe = probe.parent
    if probe.exists() and not probe.is_dir():
        return f"{probe} is not a directory"
    if not os.access(probe, os.W_OK | os.X_OK):
        return f"{probe}: no permission to write"
    if str(path.resolve()).startswith(("/proc/", "/sys/", "/dev/")) and not is_dir:
        return f"{path}: not a place for a log (a kernel file system)"
    if not is_dir and path.exists() and not path.is_file():
        return f"{path} is not a regular file"
    if not is_dir and path.exists() and not os.access(path, os.W_OK):
        return f"{path}: no permission to write"
    return None


class LogFile:
    """One append-only JSON-lines target: a fixed file, or a directory with one file per day (seagr-YYYY-MM-DD.jsonl).

    Each line is written with one os.write; a failed or short write is cut back, so the file only ever
    holds whole lines. A file that does not end in a newline (a killed process) gets one first. While
    the target cannot be written (disk full, removed, unwritable), lines wait in a bounded buffer and are
    retried every RETRY_EVERY_S; the oldest are dropped (and counted) when the buffer is full.
    """

    def __init__(self, path: Path | None = None, directory: Path | None = None, buffer_lines: int = BUFFER_LINES,
                 warn: Callable[[str], None] | None = None, clock: Callable[[], float] = time.monotonic,
                 t_ms: Callable[[], float] | None = None) -> None:
        assert (path is None) != (directory is None)
        self.path, self.directory = path, directory
        self._t_ms = t_ms or (lambda: 0.0)
        self.warn, self._clock = warn, clock
        self._fd: int | None = None
        self._open_path: Path | None = None
        self._ino: tuple[int, int] | None = None
        self.pending: deque[tuple[str, str]] = deque()  # (day, line) waiting to be written
        self.buffer_lines = buffer_lines
        self.written = 0
        self.dropped = 0
        self.failing: str | None = None  # why the last write failed, None when writing works
        self._last_try = -1e18
        self._last_warn = -1e18
        self._last_check = -1e18
        self._dropped_reported = 0
        self.notes_itself = True  # False while warn makes a record this log writes (the note would be said twice)

    def target(self, day: str) -> Path:
        """The file a line of this day goes to."""
        if self.directory is not None:
            return self.directory / f"seagr-{day}.jsonl"
        assert self.path is not None
        return self.path

    def add(self, line: str, day: str) -> None:
        """Queue one line (without its newline) and write what can be written now."""
        if len(self.pending) >= self.buffer_lines:
            self.pending.popleft()
            self.dropped += 1
        self.pending.append((day, line))
        now = self._clock()
        if self.failing is not None and now - self._last_try < RETRY_EVERY_S:
            return
        self._drain(now)

    def _drain(self, now: float) -> None:
        """Write queued lines until the queue is empty or a write fails."""
        self._last_try = now
        while self.pending:
            day, line = self.pending[0]
            try:
                self._write_line(self.target(day), line)
            except OSError as exc:
                self._fail(exc, now)
                return
            self.pending.popleft()
            self.written += 1
        if self.failing is not None:
            was, self.failing = self.failing, None
            lost = self.dropped - self._dropped_reported
            self._dropped_reported = self.dropped
            if self.notes_itself:
                note = {"t_ms": round(self._t_ms(), 1), "wall": wall_now(), "kind": "notice", "source": "log",
                        "message": f"log writable again after: {was}; {lost} record(s) dropped"}
                try:
                    self._write_line(self.target(note["wall"][:10]), json.dumps(note, ensure_ascii=False))
                except OSError as exc:
                    self._fail(exc, now)
                    return
            if self.warn is not None:
                self.warn(f"log: writing again ({lost} record(s) dropped while it could not be written)")

    def _fail(self, exc: OSError, now: float) -> None:
        """Remember why writing fails; warn at most once a minute."""
        self._close_fd()
        where = self._open_path or self.target(time.strftime("%Y-%m-%d"))
        self.failing = f"{where}: {exc.strerror or exc}"
        if self.warn is not None and now - self._last_warn >= WARN_EVERY_S:
            self._last_warn = now
            self.warn(f"log: cannot write {self.failing}; greeting goes on, {len(self.pending)} record(s) waiting "
                      f"(at most {self.buffer_lines}), {self.dropped} dropped")

    def _close_fd(self) -> None:
        """Close the open file, if any."""
        if self._fd is not None:
            try:
                os.close(self._fd)
            except OSError:
                pass
        self._fd, self._open_path, self._ino = None, None, None

    def _ensure_open(self, path: Path) -> int:
        """The descriptor for path, reopened when the day changed or the file was removed or replaced."""
        now = self._clock()
        if self._fd is not None and self._open_path == path:
            if now - self._last_check < RETRY_EVERY_S:
                return self._fd
            self._last_check = now
            try:
                st = os.stat(path)
                if (st.st_dev, st.st_ino) == self._ino:
                    return self._fd
            except OSError:
                pass
        self._close_fd()
        for folder in (path.parent, *path.parent.parents):
            if folder.exists():
                if not folder.is_dir():
                    raise OSError(errno.ENOTDIR, f"Not a directory: {folder}")
                break
        path.parent.mkdir(parents=True, exist_ok=True)
        fd = os.open(path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o640)
        try:
            st = os.fstat(fd)
            if not stat.S_ISREG(st.st_mode):
                raise OSError(errno.EINVAL, "not a regular file")
            if st.st_size > 0:
                with open(path, "rb") as f:
                    f.seek(st.st_size - 1)
                    if f.read(1) != b"\n":
                        self._write_all(fd, b"\n", st.st_size)  # a killed writer's fragment stays its own line
        except OSError:
            os.close(fd)
            raise
        self._fd, self._open_path, self._ino, self._last_check = fd, path, (st.st_dev, st.st_ino), now
        return fd

    @staticmethod
    def _write_all(fd: int, data: bytes, size_before: int) -> None:
        """Write data in one go; on a failure or short write, cut the file back to size_before and raise."""
        try:
            n = os.write(fd, data)
            if n != len(data):
                raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        except OSError:
            try:
                os.ftruncate(fd, size_before)
            except OSError:
                pass
            raise

    def _write_line(self, path: Path, line: str) -> None:
        """Append one whole line to path."""
        fd = self._ensure_open(path)
        size = os.fstat(fd).st_size
        self._write_all(fd, (line + "\n").encode("utf-8"), size)

    def retry(self) -> None:
        """Try the waiting lines again now (when the cause may have gone away)."""
        if self.pending:
            self._drain(self._clock())

    def close(self) -> None:
        """Write what can be written and close."""
        self.retry()
        self._close_fd()


class InteractionLog:
    """The log: records to a JSON-lines file and/or a daily-rotated directory, badge hashing, the last RECENT records in memory."""

    def __init__(self, path: str | Path | None, salt: bytes | None = None, log_dir: str | Path | None = None,
                 warn: Callable[[str], None] | None = print, buffer_lines: int = BUFFER_LINES,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.path = Path(path) if path is not None else None
        self.log_dir = Path(log_dir) if log_dir is not None else None
        self.salt = salt if salt is not None else os.urandom(SALT_BYTES)  # never written to the log
        self.t0 = clock()
        self._clock = clock
        self.records: deque[dict[str, Any]] = deque(maxlen=RECENT)
        self._lock = threading.Lock()
        self.files: list[LogFile] = []
        if self.path is not None:
            self.files.append(LogFile(path=self.path, buffer_lines=buffer_lines, warn=warn, clock=clock, t_ms=self.t_ms))
        if self.log_dir is not None:
            self.files.append(LogFile(directory=self.log_dir, buffer_lines=buffer_lines, warn=warn, clock=clock,
                                      t_ms=self.t_ms))
        self.refused = 0  # records that could not be serialised
        self._sub: Subscription | None = None
        self.warn = warn  # where trouble is said unless report_to names another

    def report_to(self, warn: Callable[[str], None] | None, as_records: bool = False) -> None:
        """Where a target that cannot be written (and writes again) is said from now on (warn until then);
        as_records: warn makes a record that this log writes too, so a target writing again adds no note of its own."""
        for f in self.files:
            f.warn, f.notes_itself = warn, not as_records

    def t_ms(self) -> float:
        """Milliseconds since the log was opened."""
        return (self._clock() - self.t0) * 1000.0

    def hash_badge(self, badge_id: str | None) -> str | None:
        """The logged form of a badge id."""
        return badge_hash(badge_id, self.salt) if badge_id else None

    def attach(self, bus: RecordBus, queue_size: int = BUFFER_LINES) -> Subscription:
        """Subscribe this log to a record bus (on its own thread, so a slow disk never holds up greeting)."""
        bus.subscribe("log-recent", self._remember, inline=True)
        self._sub = bus.subscribe("log", self.write_record, queue_size=queue_size)
        return self._sub

    def _remember(self, record: Record) -> None:
        """Keep a bus record among the recent ones (inline: cheap, so tests and the console see it at once)."""
        self.records.append(record.as_dict())

    def write_record(self, record: Record) -> None:
        """Write one record from the bus (on the log's own subscriber thread)."""
        self._append(record.as_dict(), remember=False)

    def write(self, kind: str, **fields: Any) -> dict[str, Any]:
        """Append one record {t_ms, wall, mono_ms, kind, ...fields}; LogError for a field that must never be logged."""
        now = self._clock()
        record = {"t_ms": round((now - self.t0) * 1000.0, 1), "wall": wall_now(), "mono_ms": round(now * 1000.0, 1),
                  "kind": kind, **fields}
        self._append(record)
        return record

    def _append(self, record: dict[str, Any], remember: bool = True) -> None:
        """Check, serialise and queue one record on every target."""
        bad = FORBIDDEN_KEYS.intersection(record)
        if bad:
            raise LogError(f"refusing to log {', '.join(sorted(bad))}: the log carries no names, raw badge ids or images")
        try:
            line = json.dumps(record, ensure_ascii=False, default=_jsonable, allow_nan=False)
        except (TypeError, ValueError) as exc:
            self.refused += 1
            line = json.dumps({"t_ms": record.get("t_ms"), "wall": record.get("wall"), "kind": "notice",
                               "source": "log", "message": f"a {record.get('kind')} record could not be written: {exc}"})
        wall = record.get("wall")
        day = wall[:10] if isinstance(wall, str) and len(wall) >= 10 else time.strftime("%Y-%m-%d")
        with self._lock:
            if remember:
                self.records.append(record)
            for f in self.files:
                f.add(line, day)

    @property
    def dropped(self) -> int:
        """Records dropped because a log target could not be written for longer than its buffer lasts."""
        return sum(f.dropped for f in self.files)

    def trouble(self) -> list[str]:
        """One sentence per target that is failing or dropped records."""
        out = []
        for f in self.files:
            if f.failing or f.dropped:
                out.append(f"log: {f.failing or 'writing again'}; {len(f.pending)} record(s) waiting, {f.dropped} dropped")
        if self.refused:
            out.append(f"log: {self.refused} record(s) could not be serialised")
        return out

    def close(self) -> None:
        """Write what can be written and close every target."""
        if self._sub is not None:
            self._sub.flush(5.0)
        with self._lock:
            for f in self.files:
                f.close()


def _jsonable(value: Any) -> Any:
    """JSON for enums, numpy scalars and paths."""
    if hasattr(value, "name") and hasattr(value, "value") and isinstance(value.value, int):
        return value.name.lower()
    if hasattr(value, "item"):
        return value.item()
    if isinstance(value, Path):
        return str(value)
    raise TypeError(f"cannot log a {type(value).__name__}")


class LogReader:
    """Reads a log line by line: records that are JSON objects with a kind and a numeric t_ms; every other line is skipped and counted."""

    NAMED = 5  # the first bad lines named as file:line: problem

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.lines = 0
        self.bad = 0
        self.problems: list[str] = []

    def _bad(self, n: int, why: str) -> None:
        """Count one skipped line, naming the first few."""
        self.bad += 1
        if len(self.problems) < self.NAMED:
            self.problems.append(f"{self.path}:{n}: {why}")

    def __iter__(self) -> Iterator[dict[str, Any]]:
        """The good records, in file order; LogError when the file cannot be opened at all."""
        try:
            f = open(self.path, "rb")
        except IsADirectoryError:
            raise LogError(f"{self.path}: is a directory, not a log") from None
        except OSError as exc:
            raise LogError(f"{self.path}: cannot read: {exc.strerror}") from None
        loads = json.loads
        with f:
            n = 0
            while raw := f.readline(MAX_LINE_CHARS + 1):  # never more than that in memory, however long the line
                n += 1
                if len(raw) > MAX_LINE_CHARS:
                    size = len(raw)
                    while not raw.endswith(b"\n"):
                        raw = f.readline(MAX_LINE_CHARS)
                        if not raw:
                            break
                        size += len(raw)
                    self._bad(n, f"line of {size} bytes skipped (not a log record)")
                    continue
                raw = raw.rstrip(b"\r\n")
                try:
                    rec = loads(raw)
                except UnicodeDecodeError:
                    self._bad(n, "not UTF-8 text")
                    continue
                except json.JSONDecodeError as exc:
                    if not raw.strip():
                        continue
                    self._bad(n, f"not JSON ({exc.msg}: column {exc.colno})")
                    continue
                except (ValueError, RecursionError) as exc:  # a huge integer, nesting too deep
                    self._bad(n, f"not a log record ({str(exc)[:80] or 'nested too deep'})")
                    continue
                if not isinstance(rec, dict) or not isinstance(rec.get("kind"), str):
                    self._bad(n, "not a SEAGR log record (needs t_ms and kind)")
                    continue
                t = rec.get("t_ms")
                if not isinstance(t, (int, float)) or isinstance(t, bool) or t != t or abs(t) > 1e15:
                    self._bad(n, f"t_ms {str(t)[:40]!r} is not a number of milliseconds")
                    continue
                yield rec
            self.lines = n

    def summary_line(self) -> str | None:
        """How many lines were skipped, with the first few named; None when none."""
        if not self.bad:
            return None
        more = f" (first {len(self.problems)} below)" if self.problems else ""
        return f"{self.path}: {self.bad} bad line(s) skipped{more}"


def read_log(path: str | Path) -> list[dict[str, Any]]:
    """Every good record of a (small) log as a list; bad lines are skipped (use LogReader to count them)."""
    return list(LogReader(path))
