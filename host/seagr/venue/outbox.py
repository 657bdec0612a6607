"""The robot's durable queue (SQLite in WAL mode): records waiting for the broker's PUBACK, the last ones acknowledged (for replays)."""
from __future__ import annotations

import sqlite3
import threading
from pathlib import Path
from typing import Callable

from ..paths import special_file
from .options import VenueError

MAX_QUEUED = 1_000_000  # records the durable queue holds before new ones are dropped (counted and said)
KEEP_SENT = 100_000  # records kept after the broker acknowledged them, for consumers asking for a replay
MAX_REPLAY = 5_000  # records one replay request gets at most


# The tables (and their columns) of a queue file: outbox and sent here, seen by greeted.MarkerTable.
_TABLES = {"outbox": ["seq", "payload"], "sent": ["seq", "payload"]}
_OTHER_TABLES = {"seen", "sqlite_sequence"}


def _check_schema(db: sqlite3.Connection, path: Path) -> None:
    """VenueError unless the file is new (no tables) or holds a SEAGR venue queue: another program's database is
    never written into."""
    tables = {name for (name,) in db.execute("SELECT name FROM sqlite_master WHERE type = 'table'")}
    if not tables:
        return
    columns = {t: [row[1] for row in db.execute(f"PRAGMA table_info({t})")] for t in _TABLES if t in tables}
    if tables - set(_TABLES) - _OTHER_TABLES or columns != _TABLES:
        raise VenueError(f"--venue-queue {path}: is not a SEAGR venue queue (it holds the tables "
                         f"{', '.join(sorted(tables))}); give a new file")


def queue_problem(path: Path) -> str | None:
    """Why an existing file cannot be the venue queue (opened read-only, nothing written), None when it can."""
    if (special := special_file(path)) is not None:
        return f"--venue-queue {special}"
    if not path.is_file():
        return None
    try:
        db = sqlite3.connect(f"{path.resolve().as_uri()}?mode=ro", uri=True)
        try:
            _check_schema(db, path)
        finally:
            db.close()
    except VenueError as exc:
        return str(exc)
    except sqlite3.Error as exc:
        return f"--venue-queue {path}: {exc}"
    return None


class Outbox:
    """The durable local queue: records in order with no gaps in their seq, across restarts of the host.

    db and lock are the queue's database and its lock; the greeted-today markers keep their table in the same
    file (greeted.MarkerTable).
    """

    def __init__(self, path: Path) -> None:
        if (special := special_file(path)) is not None:
            raise VenueError(f"--venue-queue {special}")
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            self.db = sqlite3.connect(str(path), check_same_thread=False, isolation_level=None)
            _check_schema(self.db, path)
            self.db.execute("PRAGMA journal_mode=WAL")
            self.db.execute("PRAGMA synchronous=NORMAL")
            self.db.execute("CREATE TABLE IF NOT EXISTS outbox (seq INTEGER PRIMARY KEY AUTOINCREMENT, payload TEXT NOT NULL)")
            self.db.execute("CREATE TABLE IF NOT EXISTS sent (seq INTEGER PRIMARY KEY, payload TEXT NOT NULL)")
            self._waiting = int(self.db.execute("SELECT COUNT(*) FROM outbox").fetchone()[0])
            row = self.db.execute("SELECT MAX(seq) FROM sent").fetchone()
            self.last_sent = int(row[0] or 0)
        except sqlite3.Error as exc:
            raise VenueError(f"--venue-queue {path}: {exc}") from None
        except OSError as exc:
            raise VenueError(f"--venue-queue {path}: {exc.strerror}") from None
        self.path = path
        self.lock = threading.Lock()
        self.dropped = 0
        self._acks = 0

    def put(self, make_payload: Callable[[int], str]) -> int | None:
        """Add one record (its payload made from its sequence number); None when the queue is full."""
        with self.lock:
            if self._waiting >= MAX_QUEUED:
                self.dropped += 1
                return None
            self.db.execute("BEGIN IMMEDIATE")
            try:
                cur = self.db.execute("INSERT INTO outbox (payload) VALUES ('')")
                seq = int(cur.lastrowid)
                self.db.execute("UPDATE outbox SET payload = ? WHERE seq = ?", (make_payload(seq), seq))
                self.db.execute("COMMIT")
            except BaseException:
                self.db.execute("ROLLBACK")
                raise
            self._waiting += 1
            return seq

    def count(self) -> int:
        """Records waiting for the broker."""
        return self._waiting

    def after(self, seq: int, limit: int) -> list[tuple[int, str]]:
        """The oldest waiting records after seq, in order."""
        with self.lock:
            return list(self.db.execute("SELECT seq, payload FROM outbox WHERE seq > ? ORDER BY seq LIMIT ?", (seq, limit)))

    def ack(self, seq: int) -> None:
        """The broker has a record: it leaves the queue and is kept a while among the sent ones (for replays)."""
        with self.lock:
            self.db.execute("BEGIN IMMEDIATE")
            moved = self.db.execute("INSERT OR IGNORE INTO sent SELECT seq, payload FROM outbox WHERE seq = ?", (seq,)).rowcount
            self.db.execute("DELETE FROM outbox WHERE seq = ?", (seq,))
            self._acks += 1
            if self._acks % 1000 == 0:
                self.db.execute("DELETE FROM sent WHERE seq <= (SELECT MAX(seq) FROM sent) - ?", (KEEP_SENT,))
            self.db.execute("COMMIT")
            if moved:
                self._waiting -= 1
                self.last_sent = max(self.last_sent, seq)

    def sent_between(self, first: int, last: int, limit: int = MAX_REPLAY) -> list[tuple[int, str]]:
        """Records the broker acknowledged, first..last (those still kept, at most limit), for a consumer that missed them."""
        with self.lock:
            return list(self.db.execute("SELECT seq, payload FROM sent WHERE seq BETWEEN ? AND ? ORDER BY seq LIMIT ?",
                                        (first, last, limit)))

    def greetings_since(self, wall: str) -> list[str]:
        """The wall stamps of greetings (GREET sent, or the board's fallback) at or after wall, from what this robot sent or queued."""
        query = ("SELECT json_extract(payload, '$.wall') AS w FROM {t} WHERE w >= ? AND "
                 "((json_extract(payload, '$.kind') = 'greet' AND json_extract(payload, '$.sent')) OR "
                 "json_extract(payload, '$.event') = 'fallback_used')")
        with self.lock:
            out = []
            for table in ("sent", "outbox"):
                out += [w for (w,) in self.db.execute(query.format(t=table), (wall,))]
            return sorted(out)

    def close(self) -> None:
        """Close the database (what waits stays for the next start)."""
        with self.lock:
            self.db.close()
