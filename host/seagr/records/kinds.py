"""The typed records: one per thing that happens (session, link, board event, visit, badge, consent, emotion,
decision, greet, speech, status, camera, microphone, reply, second turn, notice), each stamped once by the bus (records.bus)."""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from datetime import datetime, timezone
from typing import Any, ClassVar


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
    port: str = ""  # the board's serial port (a simulator's pty in the demo)
    simulator: str | None = None  # "native" or "avr" when the board is a firmware simulator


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
    """The badge on the visitor's body the images agreed on (hashed), its votes, whether it is registered, and badges ignored."""

    kind: ClassVar[str] = "badge"
    badge: str | None = None
    votes: int = 0
    registered: bool = False
    read_ms: float = 0.0
    face_tracked_ms: float | None = None  # how long the visitor's face had been followed at zone entry
    not_on_visitor: list[str] = field(default_factory=list)  # hashed badges in view but not on the visitor's body
    not_on_visitor_why: dict[str, str] = field(default_factory=dict)  # each of them -> why, with the numbers


@dataclass
class ConsentDecided(Record):
    """Whether this visitor's face may be analysed, and why."""

    kind: ClassVar[str] = "consent"
    policy: str = "consent"
    consent: bool = False
    source: str = ""


@dataclass
class EmotionEstimated(Record):
    """The coarse emotion over the analysed images (unknown without consent or face)."""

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
    """GREET acknowledged by the board (badge: the visitor's hashed badge, as in the decision; None without one)."""

    kind: ClassVar[str] = "greet"
    sent: bool = True
    badge: str | None = None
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
    """The image source ended or failed."""

    kind: ClassVar[str] = "camera"
    state: str = "ended"
    reason: str = ""


@dataclass
class Microphone(Record):
    """The audio input opened, went away, was reopened, or is off (never any audio itself)."""

    kind: ClassVar[str] = "microphone"
    state: str = "open"  # open, lost, reopened, off, failed; silent, clipping (its level)
    device: str = ""  # what it is: "default", a PortAudio index and name, or the replayed file or folder
    reason: str = ""


@dataclass
class ReplyHeard(Record):
    """What the visitor answered the first greeting with, as an outcome only: never audio, never the transcript."""

    kind: ClassVar[str] = "reply"
    source: str = "none"  # speech, gesture, none (silence or nothing recognised in the window)
    language: str | None = None  # the spoken reply's language (restricted to the catalogue's)
    phrase_id: str | None = None  # the catalogue reply matched ("ja/konnichiwa"), or the gesture ("bow")
    culture: str | None = None  # the culture it chooses; None: unsure or not understood
    confidence: float = 0.0  # 0..1, compared with the reply threshold
    latency_ms: float | None = None  # the end of the reply -> its outcome known
    rule: str = ""  # why this culture or none (the catalogue's rule for a shared language or gesture, the threshold)


@dataclass
class SecondTurn(Record):
    """The follow-up greeting of a visit without a usable badge: what it answered, and whether the board took it."""

    kind: ClassVar[str] = "second_turn"
    badge: str | None = None
    outcome: str = "matched"  # matched, unsure, silence, off (no listening), nacked: <reason>, link_down, left;
    # stopped (STOP or e-stop), aborted (the first gesture cut short: no follow-up), ended (the session ended first),
    # too_close or fault after the first gesture (either closes the board's follow-up window), late (the reply came
    # after the board's followup_ms), failed: <error>
    culture: str = ""
    culture_id: int = 0
    gesture: str = ""
    phrase_language: str = ""
    phrase: str = ""
    reply_end_to_greet_ms: float | None = None  # the reply's end -> follow-up GREET sent
    greet_sent: bool = False


@dataclass
class Notice(Record):
    """Something the operator should know that is no event of the robot (log trouble, a slow subscriber)."""

    kind: ClassVar[str] = "notice"
    source: str = ""
    message: str = ""


def wall_now() -> str:
    """The wall clock now as ISO 8601 with the local UTC offset, to the millisecond."""
    return datetime.now(timezone.utc).astimezone().isoformat(timespec="milliseconds")


