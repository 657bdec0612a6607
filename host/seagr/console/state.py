"""The console's live state: what the page shows of the record stream (sonar history, gate, link, sensor, e-stop, greeting
feed, notices) beside today's counters read from the session's one fold (records.summary), read as JSON by the page."""
from __future__ import annotations

import json
import threading
import time
from collections import deque
from typing import Any

from .. import _protocol as P
from .. import records as R
from ..records.summary import SummaryFold

HISTORY_S = 30.0  # the sonar plot's width
FEED_KEPT = 50  # greetings kept for the feed (the log has them all)
HISTORY_KEPT = 600  # sonar points kept at most (30 s at 20 Hz); memory stays flat

# The status LED on D13 (the README's table), strongest first: what the operator sees on the robot.
LED_LEGEND = [
    ("10 Hz flicker", "the e-stop loop on D7 is open: stopped"),
    ("a double blink every second", "e-stop wiring: the loop opens now and then; check it (nothing stopped by itself)"),
    ("5 Hz", "sonar fault (no echo, or echo stuck high): nobody is seen"),
    ("2 Hz", "stopped: STOP latched by the host, or after an e-stop until RESUME"),
    ("1 Hz", "no host: the board greets on its own (offline fallback)"),
    ("steady on", "someone in the zone: entering, engaged, greeting or too close"),
    ("a blip every 2 s", "idle, host online"),
]

ESTOP_WIRING_TEXT = "e-stop wiring: the loop opens now and then; check it"


def stop_tiles(estop_open: bool, resume_needed: bool, latched: bool, estop_wiring: bool) -> dict[str, dict[str, str]]:
    """What the e-stop loop and STOP tiles say (CONTRACT.md), strongest first, and how bad it is (bad, warn, good)."""
    if estop_open:
        stop = ("e-stop open: stopped; close the loop, then RESUME", "bad")
    elif resume_needed:
        stop = ("stopped: press RESUME to restart", "bad")
    elif latched:
        stop = ("stopped: nothing moves until RESUME", "bad")
    elif estop_wiring:
        stop = (f"running; {ESTOP_WIRING_TEXT}", "warn")
    else:
        stop = ("running", "good")
    if estop_open:
        loop = ("OPEN: stopped", "bad")
    elif estop_wiring:
        loop = (ESTOP_WIRING_TEXT, "warn")
    else:
        loop = ("closed", "good")
    return {"stop": {"text": stop[0], "level": stop[1]}, "estop": {"text": loop[0], "level": loop[1]}}


class ConsoleState:
    """Keeps what the page shows of the records; add() runs on the console's bus thread, snapshot() on the server's.

    The counters are the fold's (fold.today()): the session's summary fold, given at open (Console.open); until then
    a fold of its own that nothing feeds (zeros).
    """

    def __init__(self, fold: SummaryFold | None = None, clock=time.monotonic, wall=time.time) -> None:
        self.fold = fold if fold is not None else SummaryFold(keep_visits=False)
        self._clock, self._wall = clock, wall
        self._lock = threading.Lock()
        self.version = 0  # bumped on every change; the event stream sends a snapshot when it moved
        self._json_version = -1
        self._json = ""
        self.sonar: deque[tuple[float, int]] = deque(maxlen=HISTORY_KEPT)  # (monotonic s, distance mm)
        self.gate = "unknown"
        self.link = {"state": "unknown", "reason": "", "fw_version": None}
        self.sensor = "ok"
        self.estop_open = False
        self.latched = False
        self.resume_needed = False  # the e-stop released: stopped until RESUME
        self.estop_wiring = False  # the e-stop loop opens briefly now and then
        self.host_online = True
        self.board_wall_ms: int | None = None  # wall clock (ms since the epoch) of the board's last STATUS or EVENT
        self.d_min_mm: int | None = None
        self.d_max_mm: int | None = None
        self.feed: deque[dict[str, Any]] = deque(maxlen=FEED_KEPT)
        self.board: dict[str, int] = {}
        self.notices: deque[str] = deque(maxlen=5)
        self._decision: dict[str, Any] | None = None  # the decision whose GREET outcome comes next
        self._first: dict[str, Any] = {}  # the last first turn's alpha/beta/tone: its second turn's too
        self._reply = ""  # the last reply heard, for its second turn's line
        self.preview_fps = 0.0

    def set_gate_limits(self, d_min_mm: int, d_max_mm: int) -> None:
        """The gate's distances as the board holds them (read at start and after calibration)."""
        with self._lock:
            self.d_min_mm, self.d_max_mm = d_min_mm, d_max_mm
            self.version += 1

    def set_preview_fps(self, fps: float) -> None:
        """The preview's encoded image rate over the last second."""
        with self._lock:
            self.preview_fps = round(fps, 1)
            self.version += 1

    def set_flags(self, flags: int) -> None:
        """Latched, resume needed, sensor fault, e-stop, its wiring and host-online from a STATUS's flags."""
        self.latched = bool(flags & P.StatusFlag.LATCHED)
        self.estop_open = bool(flags & P.StatusFlag.ESTOP_OPEN)
        self.resume_needed = bool(flags & P.StatusFlag.RESUME_NEEDED)
        self.estop_wiring = bool(flags & P.StatusFlag.ESTOP_WIRING)
        self.board_wall_ms = self._wall_ms()
        self.sensor = "fault" if flags & P.StatusFlag.SENSOR_FAULT else "ok"
        self.host_online = bool(flags & P.StatusFlag.HOST_ONLINE)

    def add(self, rec: R.Record) -> None:
        """Fold one record (the bus subscriber's callback)."""
        with self._lock:
            if self._take(rec):
                self.version += 1

    def _wall_ms(self) -> int:
        """The wall clock now, in ms since the epoch (the page shows it in the browser's local time)."""
        return int(self._wall() * 1000)

    def _sonar(self, distance_mm: int) -> None:
        """One distance sample now."""
        self.sonar.append((self._clock(), int(distance_mm)))

    def _take(self, rec: R.Record) -> bool:
        """Update what is shown from one record; whether anything shown changed (today's counters included)."""
        if isinstance(rec, R.StatusSample):
            self._sonar(rec.distance_mm)
            self.gate = rec.gate
            self.set_flags(rec.flags)
            self.board = {"greetings": rec.greetings, "fallbacks": rec.fallbacks, "sonar_timeouts": rec.sonar_timeouts,
                          "sonar_stuck": rec.sonar_stuck, "step_backs": rec.step_backs,
                          "rx_crc_errors": rec.rx_crc_errors, "duplicates": rec.duplicates}
        elif isinstance(rec, R.LinkChange):
            self.link = {"state": rec.state, "reason": rec.reason, "fw_version": rec.fw_version or self.link["fw_version"]}
        elif isinstance(rec, R.BoardEvent):
            self.board_wall_ms = self._wall_ms()
            self._sonar(rec.distance_mm)
            self.gate = rec.gate or self.gate
            self._event(rec)
        elif isinstance(rec, (R.VisitStarted, R.ConsentDecided, R.Speech)):
            pass  # only today's counters changed (the fold has them)
        elif isinstance(rec, R.DecisionMade):
            self._decision = {"time": rec.wall[11:19], "culture": rec.culture, "gesture": rec.gesture,
                              "alpha": rec.alpha, "beta": rec.beta, "tone": rec.tone, "emotion": rec.emotion}
        elif isinstance(rec, R.GreetSent):
            self._feed_entry(latency_ms=rec.greet_ms, outcome="greeted")
        elif isinstance(rec, R.GreetRefused):
            self._feed_entry(latency_ms=None, outcome=f"not sent: {rec.error}")
        elif isinstance(rec, R.ReplyHeard):
            self._reply = (f"{rec.phrase_id or rec.source} ({rec.source}, {rec.confidence:.2f})" if rec.source != "none"
                           else f"none: {rec.rule}")
            return False  # shown with its second turn
        elif isinstance(rec, R.SecondTurn):
            self._second_turn(rec)
        elif isinstance(rec, R.Microphone):
            self.notices.append(f"{rec.wall[11:19]} microphone {rec.state}: {rec.reason or rec.device}")
        elif isinstance(rec, (R.Notice, R.Camera)):
            self.notices.append(f"{rec.wall[11:19]} " + (rec.message if isinstance(rec, R.Notice) else f"camera: {rec.reason}"))
        else:
            return False
        return True

    def _event(self, rec: R.BoardEvent) -> None:
        """The board's events that change what is shown besides the gate."""
        ev = rec.event
        if ev == "fallback_used":
            why = str(rec.detail).lower() if not isinstance(rec.detail, int) else (
                P.FallbackReason(rec.detail).name.lower() if rec.detail in P.FallbackReason._value2member_map_ else str(rec.detail))
            self.feed.appendleft({"time": rec.wall[11:19], "turn": 1, "culture": "neutral", "gesture": "nod",
                                  "alpha": 0.85, "beta": 0.85, "tone": "normal", "emotion": "-", "latency_ms": None,
                                  "fallback": True, "reply": "", "outcome": f"board's fallback ({why})"})
        elif ev in ("sensor_fault", "sensor_ok"):
            self.sensor = "fault" if ev == "sensor_fault" else "ok"
        elif ev == "estop_open":
            self.estop_open = True
        elif ev == "estop_released":  # the board stays stopped until RESUME (CONTRACT.md 3) when its gate says so
            self.estop_open = False
            self.resume_needed = rec.gate == "stopped"
        elif ev == "estop_wiring":
            self.estop_wiring = True
            self.notices.append(f"{rec.wall[11:19]} {ESTOP_WIRING_TEXT}")
        elif ev == "stopped" and rec.detail != P.StopReason.ESTOP:  # the e-stop's own stop is estop_open
            self.latched = True
        elif ev == "resumed":
            self.latched = self.resume_needed = False
        elif ev in ("host_lost", "host_found"):
            self.host_online = ev == "host_found"

    def _feed_entry(self, latency_ms: float | None, outcome: str) -> None:
        """The greeting feed's line for the decision just answered."""
        d, self._decision = self._decision, None
        if d is None:
            d = {"time": "", "culture": "-", "gesture": "-", "alpha": None, "beta": None, "tone": "-", "emotion": "-"}
        self._first = {k: d[k] for k in ("alpha", "beta", "tone")}
        self.feed.appendleft({**d, "turn": 1, "latency_ms": latency_ms, "fallback": False, "reply": "", "outcome": outcome})

    def _second_turn(self, rec: R.SecondTurn) -> None:
        """The feed's line for a visit's second turn: the reply, the follow-up greeting, reply end -> GREET sent."""
        reply, self._reply = self._reply, ""
        outcome = rec.outcome if rec.greet_sent or not rec.culture else f"{rec.outcome}: follow-up not taken"
        self.feed.appendleft({"time": rec.wall[11:19], "turn": 2, "culture": rec.culture or "-",
                              "gesture": rec.gesture or "-", "alpha": self._first.get("alpha"),
                              "beta": self._first.get("beta"), "tone": self._first.get("tone", "-"), "emotion": "-",
                              "latency_ms": rec.reply_end_to_greet_ms if rec.greet_sent else None, "fallback": False,
                              "reply": reply or "-", "outcome": f"second turn: {outcome}"})

    def snapshot(self) -> dict[str, Any]:
        """What the page shows, as plain values (sonar times as seconds before now); the counters are today's, from the fold."""
        live = self.fold.snapshot()
        with self._lock:
            now = self._clock()
            while self.sonar and now - self.sonar[0][0] > HISTORY_S:
                self.sonar.popleft()
            return {"version": self.version, "gate": self.gate, "link": dict(self.link), "sensor": self.sensor,
                    "estop_open": self.estop_open, "latched": self.latched, "resume_needed": self.resume_needed,
                    "estop_wiring": self.estop_wiring, "host_online": self.host_online, "board_wall_ms": self.board_wall_ms,
                    **stop_tiles(self.estop_open, self.resume_needed, self.latched, self.estop_wiring),
                    "d_min_mm": self.d_min_mm, "d_max_mm": self.d_max_mm,
                    "sonar": [[round(t - now, 2), d] for t, d in self.sonar], "feed": list(self.feed),
                    "counters": live["today"], "board": dict(self.board), "day": live["day"],
                    "notices": list(self.notices), "preview_fps": self.preview_fps}

    def json(self) -> str:
        """The snapshot as JSON, made once per version (every browser shares it)."""
        if self._json_version != self.version:
            version = self.version
            self._json = json.dumps(self.snapshot(), separators=(",", ":"))
            self._json_version = version
        return self._json
