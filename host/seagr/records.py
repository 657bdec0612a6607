"""The record stream: one typed record per thing that happens, stamped once and delivered to isolated subscribers.

The orchestrator publishes; the terminal lines, the JSON-lines log, the summary fold (and later the
operator console and the MQTT bridge) subscribe. Subscribing:

    bus = RecordBus()
    sub = bus.subscribe("console", callback)          # callback(record) on the subscriber's own thread
    sub = bus.subscribe("fold", fold.add_record, inline=True)  # cheap, never-blocking folds only

A threaded subscriber has a bounded queue (queue_size records); when it is full the record is dropped
for that subscriber only and counted. An exception in a callback is counted and remembered, never
raised into the publisher. bus.health() lists every subscriber's delivered/dropped/failed counts;
bus.flush() waits until the queues are empty, bus.close() stops the threads.
"""
from __future__ import annotations

import dataclasses
import queue
import threading
import time
from dataclasses import dataclass, field
from datetime import datetime, timezone
from typing import Any, Callable, ClassVar

QUEUE_SIZE = 10_000  # records a threaded subscriber may fall behind before its records are dropped


@dataclass
class Record:
    """The base of every record: its kind and the stamps the bus gives it (wall clock, monotonic, since start)."""

    kind: ClassVar[str] = "record"
    wall: str = field(default="", init=False)  # ISO 8601 with UTC offset
    mono_ms: float = field(default=0.0, init=False)  # the host's monotonic clock
    t_ms: float = field(default=0.0, init=False)  # since the bus was created

    def fields(self) -> dict[str, Any]:
        """The record's own fields (not the stamps)."""
        return {f.name: getattr(self, f.name) for f in dataclasses.fields(self) if f.init}

    def as_dict(self) -> dict[str, Any]:
        """The record as one log line's object: t_ms, wall, mono_ms, kind, then its fields."""
        return {"t_ms": round(self.t_ms, 1), "wall": self.wall, "mono_ms": round(self.mono_ms, 1), "kind": self.kind,
                **self.fields()}


@dataclass
class Session(Record):
    """A run or demo started (what it runs against)."""

    kind: ClassVar[str] = "session"
    mode: str = "run"
    hello: str | None = None
    face_policy: str | None = None
    registry_rows: int = 0
    registry_problems: int = 0
    cultures: list[str] = field(default_factory=list)


@dataclass
class LinkChange(Record):
    """The link came up, went down, or the board reset."""

    kind: ClassVar[str] = "link"
    state: str = "up"
    reason: str = ""
    fw_version: str | None = None


@dataclass
class Deadline(Record):
    """The GREET deadline fitted to the board's host timeout."""

    kind: ClassVar[str] = "deadline"
    greet_deadline_ms: float = 0.0
    host_timeout_ms: int = 0


@dataclass
class BoardEvent(Record):
    """An EVENT from the firmware (zone entered, gesture started, fallback used, ...)."""

    kind: ClassVar[str] = "event"
    event: str = ""
    detail: Any = None
    gate: str = ""
    distance_mm: int = 0
    fw_ms: int = 0


@dataclass
class VisitStarted(Record):
    """The host took up a zone entered: visit number and how late the event arrived."""

    kind: ClassVar[str] = "visit"
    visit: int = 0
    distance_mm: int = 0
    late_ms: float = 0.0


@dataclass
class BadgeRead(Record):
    """The badge on the visitor's body the frames agreed on (hashed), its votes, whether it is registered, and badges ignored."""

    kind: ClassVar[str] = "badge"
    badge: str | None = None
    votes: int = 0
    registered: bool = False
    read_ms: float = 0.0
    face_tracked_ms: float | None = None  # how long the visitor's face had been followed at zone entry
    not_on_visitor: list[str] = field(default_factory=list)  # hashed badges in view but not on the visitor's body


@dataclass
class ConsentDecided(Record):
    """Whether this visitor's face may be analysed, and why."""

    kind: ClassVar[str] = "consent"
    policy: str = "consent"
    consent: bool = False
    source: str = ""


@dataclass
class EmotionEstimated(Record):
    """The coarse emotion over the analysed frames (unknown without consent or face)."""

    kind: ClassVar[str] = "emotion"
    category: str = "unknown"
    faces: int = 0
    analysed: bool = False
    probs: list[float] | None = None


@dataclass
class DecisionMade(Record):
    """Culture, gesture, phrase language and alpha/beta/tone for one visitor."""

    kind: ClassVar[str] = "decision"
    badge: str | None = None
    culture: str = ""
    culture_id: int = 0
    gesture: str = ""
    gesture_override: bool = False
    phrase_language: str = ""
    phrase: str = ""
    emotion: str = "unknown"
    alpha: float = 0.0
    beta: float = 0.0
    tone: str = "normal"
    reason: str = ""
    decide_ms: float = 0.0


@dataclass
class GreetSent(Record):
    """GREET acknowledged by the board."""

    kind: ClassVar[str] = "greet"
    sent: bool = True
    greet_ms: float = 0.0
    rtt_ms: float = 0.0
    culture_id: int = 0
    gesture: str = ""
    alpha_q15: int = 0
    beta_q15: int = 0
    tone: str = "normal"


@dataclass
class GreetRefused(Record):
    """GREET not sent or refused: too late, NACKed, or the link is down."""

    kind: ClassVar[str] = "greet"
    sent: bool = False
    error: str = ""


@dataclass
class Speech(Record):
    """A phrase said (or why not) when the gesture started."""

    kind: ClassVar[str] = "speech"
    phrase_language: str = ""
    phrase: str = ""
    tone: str = "normal"
    spoken: bool = False
    reason: str | None = None
    voice: str | None = None
    audio_s: float | None = None
    synth_ms: float | None = None
    wav: str | None = None


@dataclass
class StatusSample(Record):
    """A STATUS poll: distance, gate state and the board's counters."""

    kind: ClassVar[str] = "status"
    gate: str = ""
    distance_mm: int = 0
    fw_ms: int = 0
    greetings: int = 0
    fallbacks: int = 0
    sonar_timeouts: int = 0
    sonar_stuck: int = 0
    step_backs: int = 0
    rx_crc_errors: int = 0
    duplicates: int = 0
    flags: int = 0  # the STATUS flags (StatusFlag: latched, sensor fault, e-stop loop open, ...)


@dataclass
class Camera(Record):
    """The frame source ended or failed."""

    kind: ClassVar[str] = "camera"
    state: str = "ended"
    reason: str = ""


@dataclass
class Notice(Record):
    """Something the operator should know that is no event of the robot (log trouble, a slow subscriber)."""

    kind: ClassVar[str] = "notice"
    source: str = ""
    message: str = ""


def wall_now() -> str:
    """The wall clock now as ISO 8601 with the local UTC offset, to the millisecond."""
    return datetime.now(timezone.utc).astimezone().isoformat(timespec="milliseconds")


class Subscription:
    """One subscriber: its callback, and how many records it was given, missed or failed on."""

    def __init__(self, name: str, callback: Callable[[Record], None], inline: bool, queue_size: int) -> None:
        self.name, self.callback, self.inline = name, callback, inline
        self.delivered = 0
        self.dropped = 0  # its queue was full: the record was not given to it
        self.failed = 0  # its callback raised
        self.last_error: str | None = None
        self._queue: queue.Queue[Record | None] | None = None if inline else queue.Queue(maxsize=queue_size)
        self._thread: threading.Thread | None = None
        if not inline:
            self._thread = threading.Thread(target=self._run, name=f"seagr-sub-{name}", daemon=True)
            self._thread.start()

    def offer(self, record: Record) -> None:
        """Give it a record without ever blocking the publisher."""
        if self._queue is None:
            self._call(record)
            return
        try:
            self._queue.put_nowait(record)
        except queue.Full:
            self.dropped += 1

    def _call(self, record: Record) -> None:
        """Run the callback, counting an exception instead of raising it."""
        try:
            self.callback(record)
            self.delivered += 1
        except Exception as exc:  # a failing subscriber is isolated from the publisher and the others
            self.failed += 1
            self.last_error = f"{type(exc).__name__}: {exc}"

    def _run(self) -> None:
        """The subscriber's thread: deliver queued records until told to stop (None)."""
        assert self._queue is not None
        while True:
            record = self._queue.get()
            try:
                if record is None:
                    return
                self._call(record)
            finally:
                self._queue.task_done()

    def flush(self, timeout_s: float) -> bool:
        """Wait until its queue is empty (True) or timeout_s passed (False)."""
        if self._queue is None:
            return True
        deadline = time.monotonic() + timeout_s
        while self._queue.unfinished_tasks:
            if time.monotonic() >= deadline:
                return False
            time.sleep(0.002)
        return True

    def close(self, timeout_s: float) -> None:
        """Stop its thread after the records already queued."""
        if self._queue is None or self._thread is None:
            return
        try:
            self._queue.put(None, timeout=timeout_s)
        except queue.Full:
            return
        self._thread.join(timeout_s)

    def health(self) -> dict[str, Any]:
        """Its counters as plain values."""
        return {"name": self.name, "delivered": self.delivered, "dropped": self.dropped, "failed": self.failed,
                "last_error": self.last_error}


class RecordBus:
    """Stamps each published record once (wall clock, monotonic, since start) and offers it to every subscriber."""

    def __init__(self, clock: Callable[[], float] = time.monotonic, wall: Callable[[], str] = wall_now) -> None:
        self._clock, self._wall = clock, wall
        self.t0 = clock()
        self._subs: list[Subscription] = []
        self._lock = threading.Lock()
        self.published = 0

    def t_ms(self) -> float:
        """Milliseconds since the bus was created (the t_ms of every record)."""
        return (self._clock() - self.t0) * 1000.0

    def subscribe(self, name: str, callback: Callable[[Record], None], inline: bool = False,
                  queue_size: int = QUEUE_SIZE) -> Subscription:
        """Add a subscriber: on its own thread with a bounded queue, or inline for cheap non-blocking folds."""
        sub = Subscription(name, callback, inline, queue_size)
        with self._lock:
            self._subs.append(sub)
        return sub

    def unsubscribe(self, sub: Subscription) -> None:
        """Remove a subscriber and stop its thread."""
        with self._lock:
            if sub in self._subs:
                self._subs.remove(sub)
        sub.close(1.0)

    def publish(self, record: Record) -> Record:
        """Stamp the record and offer it to every subscriber; never raises from a subscriber, never blocks."""
        now = self._clock()
        record.mono_ms = now * 1000.0
        record.t_ms = (now - self.t0) * 1000.0
        record.wall = self._wall()
        with self._lock:
            subs = list(self._subs)
            self.published += 1
        for sub in subs:
            sub.offer(record)
        return record

    def flush(self, timeout_s: float = 5.0) -> bool:
        """Wait until every threaded subscriber has taken what was published (False when one is still behind)."""
        deadline = time.monotonic() + timeout_s
        with self._lock:
            subs = list(self._subs)
        return all([s.flush(max(0.0, deadline - time.monotonic())) for s in subs])

    def health(self) -> list[dict[str, Any]]:
        """Every subscriber's delivered, dropped and failed counts."""
        with self._lock:
            return [s.health() for s in self._subs]

    def trouble(self) -> list[str]:
        """One sentence per subscriber that dropped or failed records."""
        out = []
        for h in self.health():
            if h["dropped"] or h["failed"]:
                out.append(f"subscriber {h['name']}: {h['dropped']} record(s) dropped (queue full), "
                           f"{h['failed']} failed" + (f" (last: {h['last_error']})" if h["last_error"] else ""))
        return out

    def close(self, timeout_s: float = 5.0) -> None:
        """Deliver what is queued and stop every subscriber's thread."""
        self.flush(timeout_s)
        with self._lock:
            subs, self._subs = list(self._subs), []
        for s in subs:
            s.close(timeout_s)
