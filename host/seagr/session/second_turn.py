"""The second turn of a visit without a usable badge, on the session's loop: after the neutral greeting's phrase, listen (and watch) for the visitor's reply, answer it with one follow-up GREET carrying the first turn's alpha/beta/tone, and tell each step as a record (ReplyHeard, SecondTurn); the visitor leaving, a STOP, a reset or the link's loss ends it."""
from __future__ import annotations

import asyncio
import dataclasses
import time
from typing import TYPE_CHECKING, Any

from .. import _protocol as P
from .. import records as R
from ..board.link import LinkError, NackError
from ..greeting.culture import NEUTRAL_ID
from ..greeting.decide import Decision

if TYPE_CHECKING:
    from .orchestrator import Orchestrator

STOPPING_EVENTS = {"stopped": "stopped", "estop_open": "stopped", "zone_left": "left"}  # board event -> outcome
SILENT_WHYS = ("silence",)  # the listener's why for a window that heard no utterance; any other why: no listening


def wants_second_turn(decision: Decision, attendee: Any | None) -> bool:
    """A visitor with no usable badge: none read, unregistered, or a nationality the catalogue has no culture for
    (decide() and Catalogue.select gave the neutral culture). An attendee's own greeting preference is kept as it is."""
    return decision.selection.culture.id == NEUTRAL_ID and getattr(attendee, "greeting_preference", None) is None


@dataclasses.dataclass
class Turn:
    """One visit's second turn: the first turn's decision and what has been seen of it since its ACK."""

    decision: Decision
    phrase_end: asyncio.Future[float]  # monotonic s when the first phrase ended (its Speech, or gesture_done voiceless)
    first_done: asyncio.Future[None]  # the first greeting's gesture_done: the board takes a follow-up only after it
    speech_seen: bool = False  # the first phrase's Speech record has come
    spoken: bool = False  # ... and it was spoken (else its end is the gesture's)
    sending: bool = False  # the follow-up GREET is on the link: its answer decides the outcome, nothing cancels it
    task: asyncio.Task[Any] | None = None


class SecondTurns:
    """Starts a second turn at a badge-less visitor's first GREET ACK and follows it on the record stream.

    Everything here runs on the loop (see() hands each record to it). The listener's done() comes on its thread and is
    handed to the loop; a done() for a turn that has ended is ignored, so nothing ever waits on the listener.
    """

    def __init__(self, orch: Orchestrator, listener: Any = None) -> None:
        self.orch, self.listener = orch, listener
        self.turn: Turn | None = None

    def begin(self, decision: Decision, attendee: Any | None) -> None:
        """The first GREET of a visit was ACKed (on the loop): a second turn when the visitor had no usable badge and
        there is a way to hear the reply."""
        if self.listener is None or not wants_second_turn(decision, attendee):
            return
        if self.turn is not None:  # a visit that never said it ended (no zone_left)
            self._end("left")
        loop = asyncio.get_running_loop()
        turn = Turn(decision, loop.create_future(), loop.create_future())
        self.turn = turn
        turn.task = self.orch.spawn(self._run(turn), "second-turn")

    def see(self, rec: R.Record) -> None:
        """Each record (an inline subscriber of the bus): looked at on the loop once every subscriber has it."""
        if self.turn is not None and self.orch._loop is not None:
            self.orch._loop.call_soon_threadsafe(self._seen, rec)

    def close(self) -> None:
        """The session ends: a pending second turn ends with it."""
        if self.turn is not None:
            self._end("ended")

    # --- on the loop ----------------------------------------------------------------------------

    def _seen(self, rec: R.Record) -> None:
        """What a record changes for the pending turn: the first phrase's end, its gesture done, the visit's end."""
        t = self.turn
        if t is None:
            return
        if isinstance(rec, R.Speech) and not t.speech_seen and rec.phrase == t.decision.selection.phrase:
            t.speech_seen, t.spoken = True, rec.spoken
            if rec.spoken:
                _resolve(t.phrase_end, rec.mono_ms / 1000.0)
            elif t.first_done.done():
                _resolve(t.phrase_end, time.monotonic())
        elif isinstance(rec, R.BoardEvent):
            if rec.event == "gesture_done" and not t.first_done.done():
                _resolve(t.first_done, None)
                if not t.spoken and (t.speech_seen or self.orch.speaker is None):
                    _resolve(t.phrase_end, time.monotonic())
            elif rec.event == "gesture_aborted" and not t.first_done.done():
                self._end("aborted")  # the board takes no follow-up after an aborted greeting
            elif rec.event in STOPPING_EVENTS:
                self._end(STOPPING_EVENTS[rec.event])
        elif isinstance(rec, R.LinkChange) and rec.state in ("down", "reset"):
            self._end("link_down")

    def _end(self, outcome: str) -> None:
        """The pending turn ends before its follow-up GREET (a GREET already on the link ends by its answer)."""
        t, self.turn = self.turn, None
        if t is None or t.sending:
            return
        if t.task is not None:
            t.task.cancel()
        self.orch.publish(R.SecondTurn(badge=t.decision.badge_hash, outcome=outcome))

    async def _run(self, t: Turn) -> None:
        """Phrase end -> listening window -> the reply -> the answer -> after the first gesture, the follow-up GREET."""
        from ..greeting.replies import answer
        st = self.orch.settings
        phrase_end_s = await t.phrase_end
        match, why, end_s = await self._listen(phrase_end_s, st.reply_window_ms / 1000.0)
        heard_s = time.monotonic()
        if match is None:
            self.orch.publish(R.ReplyHeard(source="none", rule=why))
            self._finish(t, "silence" if why in SILENT_WHYS else "off")
            return
        self.orch.publish(R.ReplyHeard(source=match.kind, language=match.language, phrase_id=match.phrase_id,
                                       culture=match.culture.key if match.culture is not None else None,
                                       confidence=round(float(match.confidence), 3), rule=match.rule,
                                       latency_ms=round((heard_s - end_s) * 1000.0, 1) if end_s is not None else None))
        outcome = "matched" if match.culture is not None else "unsure"
        sel = answer(self.orch.catalogue, match, st.venue_language)
        await t.first_done
        second = dataclasses.replace(t.decision, selection=sel)
        aff = second.affect
        record = R.SecondTurn(badge=second.badge_hash, outcome=outcome, culture=sel.culture.key, culture_id=sel.culture.id,
                              gesture=sel.gesture_name, phrase_language=sel.language, phrase=sel.phrase)

        def answered(reply: P.Message, rtt_ms: float) -> None:
            """The follow-up's ACK, the moment it is read: told before its gesture starts, whose phrase is this one."""
            if isinstance(reply, P.Ack):
                sent_s = time.monotonic() - rtt_ms / 1000.0
                record.greet_sent = True
                record.reply_end_to_greet_ms = round((sent_s - (end_s if end_s is not None else heard_s)) * 1000.0, 1)
                self.orch.speak_on_start(second)
                self._finish(t, outcome, record)
        t.sending = True
        try:
            await self.orch.link.greet(sel.culture.id, sel.gesture, aff.alpha_q15, aff.beta_q15, aff.tone,
                                       on_answer=answered)
        except NackError as exc:
            reason = exc.reason.name.lower() if hasattr(exc.reason, "name") else exc.reason
            self._finish(t, f"nacked: {reason}", record)
        except LinkError:
            self._finish(t, "link_down", record)

    def _finish(self, t: Turn, outcome: str, record: R.SecondTurn | None = None) -> None:
        """The turn's one SecondTurn record (the follow-up's answer, or why there is none)."""
        if self.turn is t:
            self.turn = None
        rec = record or R.SecondTurn(badge=t.decision.badge_hash)
        rec.outcome = outcome
        self.orch.publish(rec)

    async def _listen(self, phrase_end_s: float, window_s: float) -> tuple[Any, str, float | None]:
        """The listening window: (the reply's match or None, why, when it ended)."""
        from ..greeting.replies import match_speech
        loop = asyncio.get_running_loop()
        heard: asyncio.Future[tuple[Any, str, float | None]] = loop.create_future()

        def done(result: Any, why: str, end_s: float | None) -> None:
            """On the listener's thread: the window's result to the loop (ignored there once the turn has ended)."""
            try:
                loop.call_soon_threadsafe(_resolve, heard, (result, why, end_s))
            except RuntimeError:  # the loop has ended: the session is gone
                pass
        self.listener.listen(window_s, phrase_end_s, done)
        result, why, end_s = await heard
        if result is None:
            return None, why, None
        st = self.orch.settings
        return match_speech(self.orch.catalogue, result.text, result.language, result.confidence,
                            st.reply_threshold), why, end_s


def _resolve(fut: asyncio.Future[Any], value: Any) -> None:
    """Set a future's result unless it is done (or cancelled) already."""
    if not fut.done():
        fut.set_result(value)
