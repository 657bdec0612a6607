"""The terminal lines: a subscriber of the record stream that prints what happens, one or more lines per record."""
from __future__ import annotations

from typing import Callable

from .. import _protocol as P
from .. import records as R

_SAID_EVENTS = {"too_close", "clear", "gesture_aborted", "sensor_fault", "sensor_ok", "host_lost"}
RESUME_HOW = "press r or run `seagr-host resume`"
ESTOP_OPEN_TEXT = ("e-stop: the emergency stop loop is open: every joint holds. Close the loop (twist the button out); "
                   f"then {RESUME_HOW}")
STOP_TEXT = f"STOP: the robot is stopped: nothing moves, every joint holds. To greet again, {RESUME_HOW}"
ESTOP_RELEASED_TEXT = (f"e-stop released: the loop is closed again, but the robot stays stopped until a resume: {RESUME_HOW} "
                       f"(with no host online it resumes on its own once the zone has been empty for "
                       f"{P.ESTOP_AUTO_RESUME_MS / 1000:.0f} s)")
RESUME_NEEDED_TEXT = f"stopped after an e-stop: the loop is closed, but the robot stays stopped until a resume: {RESUME_HOW}"
RESUMED_TEXT = "resumed: the robot greets again"
RESUMED_AUTO_TEXT = (f"resumed on its own: the zone stayed empty for {P.ESTOP_AUTO_RESUME_MS / 1000:.0f} s after the "
                     "e-stop release with no host online; the robot greets again")
ESTOP_WIRING_TEXT = (f"e-stop wiring fault: the e-stop loop on D7 opened briefly {P.ESTOP_WIRING_GLITCHES} times within "
                     f"{P.ESTOP_WIRING_WINDOW_MS / 1000:.0f} s without tripping: a loose wire or a worn contact. Check the "
                     "button's wires and connectors to D7 and GND; greeting goes on (a real opening still stops the robot)")


class TerminalLines:
    """Turns records into the operator's terminal lines and hands each to echo."""

    def __init__(self, echo: Callable[[str], None] = print) -> None:
        self.echo = echo
        self._policy = "consent"
        self._said = 0  # the STATUS flags (WATCHED) already said, by their event or by a STATUS that showed them first

    def __call__(self, rec: R.Record) -> None:
        """Print the lines of one record (most records print nothing)."""
        for line in self.lines(rec):
            self.echo(line)

    def lines(self, rec: R.Record) -> list[str]:
        """The lines for one record."""
        at = f"[{rec.t_ms / 1000:7.2f} s]"
        pad = " " * len(at)
        if isinstance(rec, R.StatusSample):
            return [f"{at} {line}" for line in self._flag_lines(rec.flags)]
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
            said = self._stop_lines(rec)
            if said is not None:
                return [f"{at} {line}" for line in said]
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
        if isinstance(rec, R.Microphone):
            return [f"microphone {rec.state}: {rec.device or '-'}" + (f" ({rec.reason})" if rec.reason else "")
                    + ("; greeting goes on (first turn only)"
                       if rec.state in ("lost", "failed") and "greeting goes on" not in rec.reason else "")]
        if isinstance(rec, R.ReplyHeard):
            return [f"{at} {reply_text(rec)}"]
        if isinstance(rec, R.SecondTurn):
            return [f"{pad} {second_turn_text(rec)}"]
        if isinstance(rec, R.Speech):
            if rec.spoken:
                return [f"{at} said {rec.phrase!r} ({rec.phrase_language}, {rec.tone}, voice {rec.voice}, {rec.audio_s or 0:.1f} s)"]
            if rec.reason == "voice off":
                return []
            return [f"{at} speech: {rec.reason}"]
        return []

    def _once(self, flag: int, text: str) -> list[str]:
        """text, unless what flag stands for was said already (by its event, or by a STATUS that came first)."""
        if self._said & flag:
            return []
        self._said |= int(flag)
        return [text]

    def _stop_lines(self, rec: R.BoardEvent) -> list[str] | None:
        """The words for the STOP and e-stop events (what happened, what to do); None for any other event."""
        if rec.event == "estop_open" or (rec.event == "stopped" and rec.detail == P.StopReason.ESTOP):
            return self._once(P.StatusFlag.ESTOP_OPEN, ESTOP_OPEN_TEXT)  # the stopped event behind it: said once
        if rec.event == "stopped":
            return [STOP_TEXT]
        if rec.event == "estop_released":
            self._said &= ~int(P.StatusFlag.ESTOP_OPEN)
            return self._once(P.StatusFlag.RESUME_NEEDED, ESTOP_RELEASED_TEXT)
        if rec.event == "resumed":
            self._said &= ~int(P.StatusFlag.ESTOP_OPEN | P.StatusFlag.RESUME_NEEDED)
            return [RESUMED_AUTO_TEXT if rec.detail == P.ResumeReason.AUTO else RESUMED_TEXT]
        if rec.event == "estop_wiring":
            return self._once(P.StatusFlag.ESTOP_WIRING, ESTOP_WIRING_TEXT)
        return None

    def _flag_lines(self, flags: int) -> list[str]:
        """A STATUS showing the e-stop open, a resume needed or loose wiring that no event has said (the board was
        already so when this run connected): said once; a flag that clears may be said again when it comes back."""
        self._said &= int(flags) | ~WATCHED
        lines = []
        for flag, text in FLAG_TEXT:
            if flags & flag:
                lines += self._once(flag, text)
        return lines


SECOND_TURN_WHY = {"silence": "no reply heard", "off": "nothing was listening", "left": "the visitor left first",
                   "stopped": "the robot was stopped", "aborted": "the first greeting was cut short (step back or fault)",
                   "link_down": "the board's link went down or it reset", "ended": "the session ended first",
                   "too_close": "the visitor came too close (the board stepped back)",
                   "fault": "the sonar failed meanwhile",
                   "late": "the reply came after the board's follow-up window (followup_ms)"}


def reply_text(rec: R.ReplyHeard) -> str:
    """What the visitor answered, as an outcome (never what was said)."""
    if rec.source == "none":
        return f"reply: none ({rec.rule})"
    what = f"{rec.phrase_id or rec.source}" + (f" ({rec.language})" if rec.language else "")
    after = f", known {rec.latency_ms:.0f} ms after it ended" if rec.latency_ms is not None else ""
    return (f"reply {rec.source}: {what}, confidence {rec.confidence:.2f}{after} -> "
            f"{'culture ' + rec.culture if rec.culture else 'not understood'} ({rec.rule})")


def second_turn_text(rec: R.SecondTurn) -> str:
    """What the second turn did: the follow-up greeting and its GREET, or why there was none."""
    if rec.greet_sent:
        return (f"second turn {rec.outcome}: culture {rec.culture} -> gesture {rec.gesture}, phrase {rec.phrase!r} "
                f"({rec.phrase_language}); follow-up GREET sent {rec.reply_end_to_greet_ms or 0:.0f} ms after the reply")
    if rec.culture:  # decided, but the board did not take it
        return f"second turn {rec.outcome}: the follow-up GREET ({rec.culture}, {rec.gesture}) was not taken"
    return f"second turn {rec.outcome}: none ({SECOND_TURN_WHY.get(rec.outcome, rec.outcome)})"


FLAG_TEXT = ((P.StatusFlag.ESTOP_OPEN, ESTOP_OPEN_TEXT), (P.StatusFlag.RESUME_NEEDED, RESUME_NEEDED_TEXT),
             (P.StatusFlag.ESTOP_WIRING, ESTOP_WIRING_TEXT))
WATCHED = int(P.StatusFlag.ESTOP_OPEN | P.StatusFlag.RESUME_NEEDED | P.StatusFlag.ESTOP_WIRING)
