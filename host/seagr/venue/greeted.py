"""Who was greeted today anywhere in the venue: the day, the markers (in memory for the greeting path, in the queue's
database for restarts) and their roll-over at local midnight."""
from __future__ import annotations

import sqlite3
import threading
from collections import OrderedDict
from datetime import datetime

from .options import VenueError
from .outbox import Outbox
from .wire import venue_hash

MAP_SIZE = 1000  # log hash -> venue hash of the last visitors (records carry the log's hash)
MAX_MARKERS = 100_000  # markers of one day kept; past them the oldest one another robot sent is dropped for a new one


def today() -> str:
    """The venue's day (local date), YYYY-MM-DD: 'greeted today' starts again at local midnight."""
    return datetime.now().astimezone().strftime("%Y-%m-%d")


class MarkerTable:
    """The markers in the robot's SQLite file (beside its durable queue): day, venue hash, the robot that greeted, when."""

    def __init__(self, outbox: Outbox) -> None:
        self.db, self.lock = outbox.db, outbox.lock
        try:
            with self.lock:
                self.db.execute("CREATE TABLE IF NOT EXISTS seen (day TEXT, hash TEXT, robot TEXT, wall TEXT, "
                                "PRIMARY KEY (day, hash))")
        except sqlite3.Error as exc:
            raise VenueError(f"--venue-queue {outbox.path}: {exc}") from None

    def add(self, day: str, vhash: str, robot: str, wall: str) -> None:
        """Remember that a visitor was greeted on day (the first robot's marker wins)."""
        with self.lock:
            self.db.execute("INSERT OR IGNORE INTO seen VALUES (?, ?, ?, ?)", (day, vhash, robot, wall))

    def on(self, day: str) -> dict[str, str]:
        """Visitors greeted on day: venue hash -> robot."""
        with self.lock:
            return {h: r for h, r in self.db.execute("SELECT hash, robot FROM seen WHERE day = ?", (day,))}

    def own(self, day: str, robot: str) -> list[tuple[str, str]]:
        """This robot's markers of day: (venue hash, wall)."""
        with self.lock:
            return list(self.db.execute("SELECT hash, wall FROM seen WHERE day = ? AND robot = ?", (day, robot)))

    def drop(self, day: str, vhash: str) -> None:
        """Forget one marker (made room for a newer one)."""
        with self.lock:
            self.db.execute("DELETE FROM seen WHERE day = ? AND hash = ?", (day, vhash))

    def forget_before(self, day: str, robot: str) -> list[tuple[str, str]]:
        """Drop earlier days; this robot's markers of them as (day, hash), to be cleared on the broker."""
        with self.lock:
            own = list(self.db.execute("SELECT day, hash FROM seen WHERE day < ? AND robot = ?", (day, robot)))
            self.db.execute("DELETE FROM seen WHERE day < ?", (day,))
            return own


class GreetedToday:
    """Today's set of greeted visitors (venue hash -> the robot that greeted first), and who the last visitors were.

    The greeting path only reads it (returning, greeted_by: memory, never the database); a visitor joins the set
    when the board acknowledged their GREET (mark_here, from the record stream), or when another robot's marker
    arrives (learn). At local midnight the set starts empty; the day's markers kept in the database (stored before
    the day rolled over here) join it on the bridge's thread (load_day).
    """

    def __init__(self, table: MarkerTable, robot: str, salt: bytes) -> None:
        self.table, self.robot, self._salt = table, robot, salt
        self._lock = threading.Lock()
        self.day = today()
        self._seen = table.on(self.day)
        self._loaded_day = self.day  # the day whose markers in the database have joined _seen
        self._map: OrderedDict[str, str] = OrderedDict()  # log hash -> venue hash

    def _roll(self) -> str:
        """At local midnight today's set starts empty (the lock held); today's date."""
        day = today()
        if day != self.day:
            self.day = day
            self._seen = {}
        return day

    def current_day(self) -> str:
        """Today's date, the set rolled over when it changed."""
        with self._lock:
            return self._roll()

    # --- the greeting path: memory only -------------------------------------------------------

    def returning(self, badge_id: str, log_hash: str | None = None) -> str | None:
        """The robot that greeted this visitor today, else None; log_hash (the log's hash of the badge) is remembered
        so that the visitor's records can be told to the venue by the venue's hash. Nothing is marked."""
        with self._lock:
            vh = venue_hash(self._salt, self._roll(), badge_id)
            if log_hash is not None:
                self._map[log_hash] = vh
                self._map.move_to_end(log_hash)
                while len(self._map) > MAP_SIZE:
                    self._map.popitem(last=False)
            return self._seen.get(vh)

    def greeted_by(self, badge_id: str) -> str | None:
        """The robot that greeted this visitor today, as known now."""
        with self._lock:
            return self._seen.get(venue_hash(self._salt, self._roll(), badge_id))

    # --- the record stream and the bridge's thread ---------------------------------------------

    def venue_hash_of(self, log_hash: str | None) -> str | None:
        """The venue's hash of a visitor the greeting path asked about (by the log's hash); None for any other."""
        if log_hash is None:
            return None
        with self._lock:
            return self._map.get(log_hash)

    def mark_here(self, vh: str, wall: str) -> str | None:
        """The board acknowledged this visitor's GREET: today's day when this robot greeted them first (remembered in
        memory and in the database: its marker goes out), None when a robot (this one or another) did before."""
        with self._lock:
            day = self._roll()
            if vh in self._seen:
                return None
            self._seen[vh] = self.robot
        self.table.add(day, vh, self.robot, wall)
        return day

    def learn(self, day: str, vh: str, robot: str, wall: str) -> bool:
        """Another robot's marker of today (from the broker): kept in today's set and in the database, at most
        MAX_MARKERS of them (the oldest one another robot sent makes room); False when it is not today's."""
        evicted = None
        with self._lock:
            if day != self._roll():
                return False
            if vh in self._seen:
                return True
            if len(self._seen) >= MAX_MARKERS:
                evicted = next((h for h, r in self._seen.items() if r != self.robot), None)
                if evicted is None:
                    return True  # every one is this robot's own (real greetings): nothing of theirs to drop
                del self._seen[evicted]
            self._seen[vh] = robot
        if evicted is not None:
            self.table.drop(day, evicted)
        self.table.add(day, vh, robot, wall)
        return True

    def load_day(self) -> None:
        """Once a day, on the bridge's thread: the day's markers in the database join today's set (sqlite3.Error when
        the read fails: it is tried again on the next call; until then such a visitor counts as new here)."""
        with self._lock:
            day = self._roll()
        if day == self._loaded_day:
            return
        stored = self.table.on(day)
        with self._lock:
            if day == self.day:
                for vh, robot in stored.items():
                    self._seen.setdefault(vh, robot)
        self._loaded_day = day
