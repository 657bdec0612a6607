"""The terminal lines: a subscriber of the record stream that prints what happens, one or more lines per record."""
from __future__ import annotations

from typing import Callable

from .. import records as R

_SAID_EVENTS = {"too_close", "clear", "gesture_aborted", "sensor_fault", "sensor_ok", "host_lost", "stopped", "resumed",
                "estop_open", "estop_released"}


class TerminalLines:
    """Turns records into the operator's terminal lines and hands each to echo."""

    def __init__(self, echo: Callable[[str], None] = print) -> None:
        self.echo = echo
        self._policy = "consent"

    def __call__(self, rec: R.Record) -> None:
        """Print the lines of one record (most records print nothing)."""
        for line in self.lines(rec):
            self.echo(line)

    def lines(self, rec: R.Record) -> list[str]:
        """The lines for one record."""
        at = f"[{rec.t_ms / 1000:7.2f} s]"
        pad = " " * len(at)
        if isinstance(rec, R.LinkChange):
            return [f"link {rec.state}: {rec.reason}"]
        if isinstance(rec, R.Deadline):
            return [f"GREET deadline {rec.greet_deadline_ms:.0f} ms (the board waits {rec.host_timeout_ms} ms)"]
        if isinstance(rec, R.Camera):
            return [f"camera: {rec.reason}; greeting on without badges or faces (neutral greeting)"]
        if isinstance(rec, R.Notice):
            return [f"{rec.source}: {rec.message}"]
        if isinstance(rec, R.BoardEvent):
            if rec.event == "zone_entered":
                return [f"{at} zone entered at {rec.distance_mm} mm"]
            if rec.event == "fallback_used":
                return [f"{at} firmware used its fallback greeting (no GREET in time)"]
            if rec.event == "zone_left":
                return [f"{at} visitor left"]
            if rec.event == "gesture_started":
                return [f"{at} gesture {rec.detail} started"]
            if rec.event in _SAID_EVENTS or rec.event.startswith("unknown_"):
                return [f"{at} {rec.event} (gate {rec.gate}, {rec.distance_mm} mm)"]
            return []
        if isinstance(rec, R.GreetRefused):
            return [f"{pad} GREET not sent: {rec.error}"]
        if isinstance(rec, R.BadgeRead):
            reg = (" (registered)" if rec.registered else " (not registered)") if rec.badge else ""
            lines = [f"{pad} {'badge ' + rec.badge if rec.badge else 'no badge read'}{reg}, "
                     f"{rec.votes} vote(s) in {rec.read_ms:.0f} ms"]
            if rec.not_on_visitor:
                lines.append(f"{pad} ignored {len(rec.not_on_visitor)} badge(s) not on the visitor "
                             f"({', '.join(rec.not_on_visitor)})")
                lines += [f"{pad}   {h}: {why}" for h, why in rec.not_on_visitor_why.items()]
            return lines
        if isinstance(rec, R.ConsentDecided):
            self._policy = rec.policy
            return []
        if isinstance(rec, R.EmotionEstimated):
            return [f"{pad} face analysis {'on' if rec.analysed else 'off'} ({self._policy} policy): emotion {rec.category}"
                    f"{f' over {rec.faces} image(s)' if rec.analysed else ''}"]
        if isinstance(rec, R.DecisionMade):
            return [f"{pad} culture {rec.culture} ({rec.reason})",
                    f"{pad} alpha {rec.alpha:.2f} beta {rec.beta:.2f} tone {rec.tone} -> gesture {rec.gesture}, "
                    f"phrase {rec.phrase!r} ({rec.phrase_language})"]
        if isinstance(rec, R.GreetSent):
            return [f"{pad} GREET sent {rec.greet_ms:.0f} ms after zone entered, ACK in {rec.rtt_ms:.1f} ms"]
        if isinstance(rec, R.Speech):
            if rec.spoken:
                return [f"{at} said {rec.phrase!r} ({rec.phrase_language}, {rec.tone}, voice {rec.voice}, {rec.audio_s or 0:.1f} s)"]
            if rec.reason == "voice off":
                return []
            return [f"{at} speech: {rec.reason}"]
        return []
