"""The one summary fold: counts, timings, visitors per hour and per-visit rows, built record by record by the live run and by report over a log read back."""
from __future__ import annotations

import statistics
from collections import Counter, deque
from dataclasses import dataclass, field
from datetime import datetime
from typing import Any

MAX_VISIT_ROWS = 100_000  # per-visit rows kept (a day at a busy booth is a few thousand)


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


@dataclass
class HourBin:
    """What one hour of the day held."""

    visits: int = 0
    greeted: int = 0
    fallbacks: int = 0
    too_close: int = 0
    emotions: Counter = field(default_factory=Counter)
    distance_min_mm: float | None = None


class SummaryFold:
    """Folds records (log-line dicts) one at a time into a day's summary; memory bounded by visits, not records."""

    def __init__(self, keep_visits: bool = True) -> None:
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
        self.badges_registered = 0
        self.face_analysis = 0
        self.cultures: Counter = Counter()
        self.gestures: Counter = Counter()
        self.emotions: Counter = Counter()
        self.tones: Counter = Counter()
        self.spoken = 0
        self.speech_failed = 0
        self.notices = 0
        self.visit_rows: deque[VisitRow] = deque(maxlen=MAX_VISIT_ROWS if keep_visits else 1)  # the live run keeps one
        self.hours: dict[str, HourBin] = {}

    def add_record(self, record: Any) -> None:
        """Fold a live record (records.Record)."""
        self.add(record.as_dict())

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
        self.records += 1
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
        if kind == "event":
            ev = rec.get("event")
            if isinstance(ev, str):
                self.events[ev] += 1
            b = self._hour(rec) if ev in ("zone_entered", "fallback_used", "too_close") else None
            if b is not None:
                if ev == "zone_entered":
                    b.visits += 1
                elif ev == "fallback_used":
                    b.fallbacks += 1
                else:
                    b.too_close += 1
        elif kind == "status":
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
                b = self._hour(rec)
                if b is not None:
                    b.greeted += 1
            else:
                self.greets_failed += 1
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
            if b is not None:
                b.emotions[str(rec.get("emotion"))] += 1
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
        elif kind == "speech":
            if rec.get("spoken") is True:
                self.spoken += 1
            elif rec.get("reason") != "voice off":
                self.speech_failed += 1
        elif kind == "link":
            self.links[str(rec.get("state"))] += 1
        elif kind == "notice":
            self.notices += 1

    # --- what the fold says -------------------------------------------------------------------

    @property
    def visits(self) -> int:
        """Visits: zone entered events from the board."""
        return self.events.get("zone_entered", 0)

    @property
    def fallbacks(self) -> int:
        """Fallback greetings the board performed on its own."""
        return self.events.get("fallback_used", 0)

    def visitors_per_hour(self) -> dict[str, int]:
        """Visits in each hour of the wall clock (YYYY-MM-DD HH -> count)."""
        return {h: b.visits for h, b in sorted(self.hours.items())}

    def latency_text(self) -> str:
        """Zone entered -> GREET sent: median and worst."""
        if not self.greet_ms:
            return "no GREET sent"
        return (f"median {statistics.median(self.greet_ms):.0f} ms, worst {max(self.greet_ms):.0f} ms "
                f"over {len(self.greet_ms)}")

    def summary(self) -> dict[str, Any]:
        """The summary as plain JSON values (the keys report prints)."""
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
            "greet_ms_median": round(statistics.median(gm), 1) if gm else None,
            "greet_ms_worst": round(max(gm), 1) if gm else None,
            "rtt_ms_median": round(statistics.median(rm), 2) if rm else None,
            "visitors_per_hour": self.visitors_per_hour(),
        }
