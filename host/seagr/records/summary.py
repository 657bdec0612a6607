"""The one fold of the record stream: counts, timings, visits and distinct badges per hour, STOPs and e-stops with
how long each stopped the robot, per-visit rows, today's counters, greetings
in the last hour and the robot's state, built record by record by the live run (terminal, console, venue status) and
by report over a log read back."""
from __future__ import annotations

import statistics
import threading
import time
from collections import Counter, deque
from dataclasses import dataclass, field
from datetime import datetime
from typing import Any, Iterable

from .. import _protocol as P

MAX_VISIT_ROWS = 100_000  # per-visit rows kept (a day at a busy booth is a few thousand)
HOUR_S = 3600.0  # "greetings in the last hour"
CLOCK_BACK_S = 1.0  # a record stamped this much before the newest one comes from another process (a log of several runs)
STATES = {"stopped": "stopped", "estop_open": "e-stop open", "resumed": "running",
          "estop_released": "stopped"}  # released, the board stays stopped until a RESUME (status flag resume_needed)
MAX_STOP_SPANS = 10_000  # the stopped spans kept for the timeline (each STOP or e-stop, from its start to its resume)


def _num(value: Any) -> float | None:
    """A JSON number as float, None for anything else (booleans included)."""
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        return float(value)
    return None


def clock_of(rec: dict[str, Any]) -> str | None:
    """HH:MM:SS of a record's wall clock, None for a record without one (an older log)."""
    wall = rec.get("wall")
    if isinstance(wall, str) and len(wall) >= 19 and wall[10] == "T":
        return wall[11:19]
    return None


def hour_of(rec: dict[str, Any]) -> str | None:
    """YYYY-MM-DD HH of a record's wall clock (local to where it was written)."""
    wall = rec.get("wall")
    if isinstance(wall, str) and len(wall) >= 13 and wall[10] == "T":
        return f"{wall[:10]} {wall[11:13]}"
    return None


def seconds_of(rec: dict[str, Any]) -> float | None:
    """A record's time in seconds: its wall clock (comparable across runs), else its t_ms."""
    wall = rec.get("wall")
    if isinstance(wall, str) and len(wall) >= 19:
        try:
            return datetime.fromisoformat(wall).timestamp()
        except ValueError:
            pass
    t = _num(rec.get("t_ms"))
    return None if t is None else t / 1000.0


@dataclass
class VisitRow:
    """One decided visitor: when, badge hash, culture, gesture, emotion, alpha/beta, tone, GREET latency."""

    t_ms: float
    clock: str | None
    badge: str | None
    culture: str
    gesture: str
    emotion: str
    alpha: float
    beta: float
    tone: str
    greet_ms: float | None = None
    outcome: str = "pending"
    second_turn: str | None = None  # a badge-less visit's second turn: "matched: japan bow", "silence", ...


@dataclass
class HourBin:
    """What one hour of the day held."""

    visits: int = 0
    greeted: int = 0
    fallbacks: int = 0
    too_close: int = 0
    refused: int = 0  # GREETs not sent or refused
    spoken: int = 0
    consented: int = 0  # visitors whose face could be analysed
    emotions: Counter = field(default_factory=Counter)
    distance_min_mm: float | None = None
    stops: int = 0  # STOPs latched (the host's latch)
    estops: int = 0  # e-stop loop openings that stopped the robot
    badges: set = field(default_factory=set)  # the distinct badge hashes of the hour's decided visits


@dataclass
class StopSpan:
    """How long the robot was stopped by one STOP or one e-stop: from its stopped event to the resumed that cleared it
    (end None: still stopped at the log's end). Seconds on the wall clock (t_ms/1000 in a log without one)."""

    kind: str  # "stop" (the host's STOP) or "estop"
    start_s: float
    end_s: float | None = None


class SummaryFold:
    """Folds records (log-line dicts) one at a time into a day's summary; memory bounded by visits, not records.

    add() runs on the publisher's thread (an inline subscriber of the bus); snapshot() and summary() may be read
    from any other thread: all three hold the fold's lock. "Today" is the local date of the newest record's wall
    clock (the hour bins of that date), so the counters start again at local midnight without a roll-over of their own.
    """

    def __init__(self, keep_visits: bool = True) -> None:
        self._lock = threading.RLock()
        self.records = 0
        self.first_t_ms: float | None = None
        self.last_t_ms: float | None = None
        self.first_wall: str | None = None
        self.last_wall: str | None = None
        self.events: Counter = Counter()
        self.links: Counter = Counter()
        self.greets_sent = 0
        self.greets_failed = 0
        self.greet_ms: list[float] = []
        self.rtt_ms: list[float] = []
        self.badges_read = 0
        self.badges_seen: set[str] = set()  # distinct badge hashes of the decided visits (visitors, where badged)
        self.badges_registered = 0
        self.face_analysis = 0
        self.cultures: Counter = Counter()
        self.gestures: Counter = Counter()
        self.emotions: Counter = Counter()
        self.tones: Counter = Counter()
        self.spoken = 0
        self.speech_failed = 0
        self.notices = 0
        self.second_turns: Counter = Counter()  # by outcome (nacked: its reason counted as nacked)
        self.second_greets = 0  # follow-up GREETs the board took
        self.replies: Counter = Counter()  # ReplyHeard by source: speech, gesture, none
        self.visit_rows: deque[VisitRow] = deque(maxlen=MAX_VISIT_ROWS if keep_visits else 1)  # the live run keeps one
        self.hours: dict[str, HourBin] = {}
        self.day: str | None = None  # YYYY-MM-DD of the newest record's wall clock
        self.state = "starting"  # running, stopped (STOP latched), e-stop open, link down
        self.gate = ""
        self.board: dict[str, int] = {"sonar_timeouts": 0, "sonar_stuck": 0, "rx_crc_errors": 0}  # the last STATUS's
        self.camera: str | None = None  # why the image source ended, once it did
        self.stops = 0  # STOPs latched (the host's), each counted once however often the board says it
        self.estops = 0
        self.stopped_s: Counter = Counter()  # "stop"/"estop" -> seconds stopped, of the spans that ended
        self.stop_spans: deque[StopSpan] = deque(maxlen=MAX_STOP_SPANS)
        self._stopping: dict[str, StopSpan] = {}  # the spans still open, by kind
        self._last_stamp: dict[str, Any] = {}  # the newest record's wall and t_ms (an open span ends there)
        self._greetings_mono: deque[float] = deque()  # monotonic s of the greetings (GREET or fallback) in the last hour
        self._last_mono: float | None = None

    def add_record(self, record: Any) -> None:
        """Fold a live record (records.Record)."""
        self.add(record.as_dict())

    def add_earlier_greetings(self, stamps: Iterable[tuple[str, float]]) -> None:
        """Greetings of an earlier run of this robot, as (wall, monotonic s now), for the last hour's count: those
        before this fold's first record (a later one is a record this fold has, or will have, folded)."""
        with self._lock:
            kept = [mono for wall, mono in stamps if self.first_wall is None or wall < self.first_wall]
            self._greetings_mono = deque(sorted([*kept, *self._greetings_mono]))

    def _hour(self, rec: dict[str, Any]) -> HourBin | None:
        """The hour bin of a record with a wall clock."""
        h = hour_of(rec)
        if h is None:
            return None
        b = self.hours.get(h)
        if b is None:
            b = self.hours[h] = HourBin()
        return b

    def add(self, rec: dict[str, Any]) -> None:
        """Fold one record (a dict with at least a numeric t_ms and a kind)."""
        with self._lock:
            self._add(rec)

    def _greeting(self, rec: dict[str, Any]) -> None:
        """A greeting (GREET sent or the board's fallback) for the last hour's count, on the record's monotonic clock."""
        mono = _num(rec.get("mono_ms"))
        if mono is not None:
            self._greetings_mono.append(mono / 1000.0)

    def _clock(self, rec: dict[str, Any]) -> None:
        """The newest record's day, and the last hour's greetings as of its monotonic stamp (a log read back may hold
        several runs: a clock that went back is another process's, and forgets the earlier run's last hour)."""
        wall = rec.get("wall")
        if isinstance(wall, str) and len(wall) >= 10:
            self.day = wall[:10]
        mono = _num(rec.get("mono_ms"))
        if mono is None:
            return
        now = mono / 1000.0
        if self._last_mono is not None and now < self._last_mono - CLOCK_BACK_S:
            self._greetings_mono.clear()
        elif self._last_mono is not None and now < self._last_mono:
            return  # stamped just before a record another thread published first
        self._last_mono = now
        self._forget_before(now - HOUR_S)

    def _forget_before(self, since: float) -> None:
        """Greetings older than the last hour leave the count."""
        q = self._greetings_mono
        while q and q[0] < since:
            q.popleft()

    def _add(self, rec: dict[str, Any]) -> None:
        """Fold one record, the lock held."""
        self.records += 1
        self._clock(rec)
        t = _num(rec.get("t_ms"))
        if t is not None:
            if self.first_t_ms is None:
                self.first_t_ms = t
            self.last_t_ms = t
        wall = rec.get("wall")
        if isinstance(wall, str) and wall:
            if self.first_wall is None:
                self.first_wall = wall
            self.last_wall = wall
        kind = rec.get("kind")
        if kind == "session" and self._stopping:
            self._end_stops(seconds_of(self._last_stamp))  # another run in the log: the last one's spans end with its records
        self._last_stamp = {"wall": wall, "t_ms": t}
        if kind == "event":
            ev = rec.get("event")
            if isinstance(ev, str):
                self.events[ev] += 1
            if ev in ("stopped", "estop_open", "resumed"):
                self._stop_event(str(ev), rec, seconds_of(rec))
            if ev in STATES:
                self.state = STATES[str(ev)]
            if ev == "fallback_used":
                self._greeting(rec)
            b = self._hour(rec) if ev in ("zone_entered", "fallback_used", "too_close") else None
            if b is not None:
                if ev == "zone_entered":
                    b.visits += 1
                elif ev == "fallback_used":
                    b.fallbacks += 1
                else:
                    b.too_close += 1
        elif kind == "status":
            if self.state in ("starting", "link down"):
                self.state = "running"
            self.gate = str(rec.get("gate", ""))
            for key in self.board:
                self.board[key] = int(_num(rec.get(key)) or 0)
            d = _num(rec.get("distance_mm"))
            if d:
                b = self._hour(rec)
                if b is not None and (b.distance_min_mm is None or d < b.distance_min_mm):
                    b.distance_min_mm = d
        elif kind == "greet":
            if rec.get("sent") is True:
                self.greets_sent += 1
                g, r = _num(rec.get("greet_ms")), _num(rec.get("rtt_ms"))
                if g is not None:
                    self.greet_ms.append(g)
                if r is not None:
                    self.rtt_ms.append(r)
                self._greeting(rec)
                b = self._hour(rec)
                if b is not None:
                    b.greeted += 1
            else:
                self.greets_failed += 1
                b = self._hour(rec)
                if b is not None:
                    b.refused += 1
            if self.visit_rows and self.visit_rows[-1].outcome == "pending":
                row = self.visit_rows[-1]
                row.outcome = "greeted" if rec.get("sent") is True else "not sent"
                row.greet_ms = _num(rec.get("greet_ms")) if rec.get("sent") is True else None
        elif kind == "decision":
            self.cultures[str(rec.get("culture"))] += 1
            self.gestures[str(rec.get("gesture"))] += 1
            self.emotions[str(rec.get("emotion"))] += 1
            self.tones[str(rec.get("tone"))] += 1
            b = self._hour(rec)
            badge = rec.get("badge") if isinstance(rec.get("badge"), str) and rec.get("badge") else None
            if badge is not None:
                self.badges_seen.add(badge)
            if b is not None:
                b.emotions[str(rec.get("emotion"))] += 1
                if badge is not None:
                    b.badges.add(badge)
            self.visit_rows.append(VisitRow(t if t is not None else 0.0, clock_of(rec),
                                            rec.get("badge") if isinstance(rec.get("badge"), str) else None,
                                            str(rec.get("culture")), str(rec.get("gesture")), str(rec.get("emotion")),
                                            _num(rec.get("alpha")) or 0.0, _num(rec.get("beta")) or 0.0,
                                            str(rec.get("tone"))))
        elif kind == "badge":
            if rec.get("badge"):
                self.badges_read += 1
            if rec.get("registered") is True:
                self.badges_registered += 1
        elif kind == "consent":
            if rec.get("consent") is True:
                self.face_analysis += 1
                b = self._hour(rec)
                if b is not None:
                    b.consented += 1
        elif kind == "speech":
            if rec.get("spoken") is True:
                self.spoken += 1
                b = self._hour(rec)
                if b is not None:
                    b.spoken += 1
            elif rec.get("reason") != "voice off":
                self.speech_failed += 1
        elif kind == "link":
            self.links[str(rec.get("state"))] += 1
            self.state = "running" if rec.get("state") in ("up", "reset") else "link down"
        elif kind == "camera":
            self.camera = str(rec.get("reason") or rec.get("state") or "ended")
        elif kind == "notice":
            self.notices += 1
        elif kind == "reply":
            self.replies[str(rec.get("source"))] += 1
        elif kind == "second_turn":
            outcome = str(rec.get("outcome")).split(":", 1)[0]
            self.second_turns[outcome] += 1
            if rec.get("greet_sent") is True:
                self.second_greets += 1
            if self.visit_rows:
                self.visit_rows[-1].second_turn = (f"{outcome}: {rec.get('culture')} {rec.get('gesture')}"
                                                   if rec.get("greet_sent") is True else outcome)

    def _stop_event(self, ev: str, rec: dict[str, Any], now_s: float | None) -> None:
        """A STOP or an e-stop begins (counted once: the board says stopped again after a reset), or a resume ends them."""
        if now_s is None:
            return
        if ev == "resumed":
            self._end_stops(now_s)
            return
        kind = "estop" if ev == "estop_open" or rec.get("detail") == P.StopReason.ESTOP else "stop"
        if kind in self._stopping:
            return
        span = self._stopping[kind] = StopSpan(kind, now_s)
        self.stop_spans.append(span)
        b = self._hour(rec)
        if kind == "stop":
            self.stops += 1
            if b is not None:
                b.stops += 1
        else:
            self.estops += 1
            if b is not None:
                b.estops += 1

    def _end_stops(self, end_s: float | None) -> None:
        """The open spans end (a resume, or the end of a run's records)."""
        for kind, span in self._stopping.items():
            span.end_s = span.start_s if end_s is None else max(end_s, span.start_s)
            self.stopped_s[kind] += span.end_s - span.start_s
        self._stopping.clear()

    def stopped_for(self, kind: str) -> float:
        """Seconds stopped by STOP ("stop") or the e-stop ("estop"), a span still open counted up to the newest record."""
        with self._lock:
            total = self.stopped_s.get(kind, 0.0)
            span, last_s = self._stopping.get(kind), seconds_of(self._last_stamp)
            if span is not None and last_s is not None:
                total += max(0.0, last_s - span.start_s)
            return total

    # --- what the fold says -------------------------------------------------------------------

    @property
    def visits(self) -> int:
        """Visits: zone entered events from the board."""
        return self.events.get("zone_entered", 0)

    @property
    def fallbacks(self) -> int:
        """Fallback greetings the board performed on its own."""
        return self.events.get("fallback_used", 0)

    def visits_per_hour(self) -> dict[str, int]:
        """Visits (zone entered) in each hour of the wall clock (YYYY-MM-DD HH -> count): one visitor may visit often."""
        with self._lock:
            return {h: b.visits for h, b in sorted(self.hours.items())}

    def badges_per_hour(self) -> dict[str, int]:
        """Distinct badges among each hour's decided visits (YYYY-MM-DD HH -> count): visitors, where badged."""
        with self._lock:
            return {h: len(b.badges) for h, b in sorted(self.hours.items())}

    def latency_text(self) -> str:
        """Zone entered -> GREET sent: median and worst."""
        with self._lock:
            if not self.greet_ms:
                return "no GREET sent"
            return (f"median {statistics.median(self.greet_ms):.0f} ms, worst {max(self.greet_ms):.0f} ms "
                    f"over {len(self.greet_ms)}")

    def today(self) -> dict[str, int]:
        """Today's counters (the hour bins of the newest record's date): visits, greeted, fallbacks, refused, spoken,
        step_backs, consented."""
        with self._lock:
            out = dict.fromkeys(("visits", "greeted", "fallbacks", "refused", "spoken", "step_backs", "consented"), 0)
            if self.day is None:
                return out
            for hour, b in self.hours.items():
                if hour.startswith(self.day):
                    for key, value in (("visits", b.visits), ("greeted", b.greeted), ("fallbacks", b.fallbacks),
                                       ("refused", b.refused), ("spoken", b.spoken), ("step_backs", b.too_close),
                                       ("consented", b.consented)):
                        out[key] += value
            return out

    def snapshot(self, now_s: float | None = None) -> dict[str, Any]:
        """What the live run shows (the console, the venue's status) as plain values: the day and today's counters,
        the state, the gate, totals since the start, greetings in the last hour (as of now_s on the monotonic clock
        the bus stamps, default now) and the faults."""
        with self._lock:
            self._forget_before((time.monotonic() if now_s is None else now_s) - HOUR_S)
            return {"day": self.day or "", "today": self.today(), "state": self.state, "gate": self.gate,
                    "visits": self.visits, "greetings": self.greets_sent, "fallbacks": self.fallbacks,
                    "greetings_hour": len(self._greetings_mono),
                    "faults": {**self.board, "sensor_faults": self.events.get("sensor_fault", 0), "camera": self.camera}}

    def summary(self) -> dict[str, Any]:
        """The summary as plain JSON values (the keys report prints)."""
        with self._lock:
            return self._summary()

    def _summary(self) -> dict[str, Any]:
        """The summary, the lock held."""
        span_s = ((self.last_t_ms or 0.0) - (self.first_t_ms or 0.0)) / 1000.0
        if self.first_wall and self.last_wall:  # t_ms starts again at each restart; the wall clock does not
            try:
                span_s = (datetime.fromisoformat(self.last_wall) - datetime.fromisoformat(self.first_wall)).total_seconds()
            except (ValueError, TypeError):
                pass
        gm, rm = self.greet_ms, self.rtt_ms
        return {
            "records": self.records,
            "first": self.first_wall,
            "last": self.last_wall,
            "span_s": round(span_s, 1),
            "visits": self.visits,
            "greets_sent": self.greets_sent,
            "greets_failed": self.greets_failed,
            "fallbacks": self.fallbacks,
            "gestures_started": self.events.get("gesture_started", 0),
            "gestures_aborted": self.events.get("gesture_aborted", 0),
            "too_close": self.events.get("too_close", 0),
            "sensor_faults": self.events.get("sensor_fault", 0),
            "host_lost": self.events.get("host_lost", 0),
            "link_down": self.links.get("down", 0),
            "badges_read": self.badges_read,
            "badges_registered": self.badges_registered,
            "face_analysis": self.face_analysis,
            "cultures": dict(self.cultures),
            "gestures": dict(self.gestures),
            "emotions": dict(self.emotions),
            "tones": dict(self.tones),
            "spoken": self.spoken,
            "speech_failed": self.speech_failed,
            "notices": self.notices,
            "second_turns": dict(self.second_turns),
            "second_greets": self.second_greets,
            "replies": dict(self.replies),
            "greet_ms_median": round(statistics.median(gm), 1) if gm else None,
            "greet_ms_worst": round(max(gm), 1) if gm else None,
            "rtt_ms_median": round(statistics.median(rm), 2) if rm else None,
            "stops": self.stops,
            "stop_s": round(self.stopped_for("stop"), 1),
            "estops": self.estops,
            "estop_s": round(self.stopped_for("estop"), 1),
            "estop_wiring": self.events.get("estop_wiring", 0),
            "distinct_badges": len(self.badges_seen),
            "visits_per_hour": self.visits_per_hour(),
            "badges_per_hour": self.badges_per_hour(),
        }
