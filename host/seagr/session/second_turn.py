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

# board event -> outcome: each closes the board's follow-up window (PROTOCOL.md, the follow-up GREET)
STOPPING_EVENTS = {"stopped": "stopped", "estop_open": "stopped", "zone_left": "left", "too_close": "too_close",
                   "sensor_fault": "fault"}
LATE_MARGIN_MS = 100  # a follow-up this close to the end of the board's window is not sent (it would be NACKed)
RECOGNISE_MARGIN_MS = 2000  # the reply's recognition and the first phrase's length, beyond the window (a warning only)
NOT_UNDERSTOOD = "not understood"  # how the listener's why begins for utterances without words (a cough): unsure
WATCH_EVERY_S = 0.05  # how often the gesture watch reads the tracker's newest keypoints


def wants_second_turn(decision: Decision, attendee: Any | None) -> bool:
    """A visitor with no usable badge: none read, unregistered, or a nationality the catalogue has no culture for
    (decide() and Catalogue.select gave the neutral culture). An attendee's own greeting preference is kept as it is."""
    return decision.selection.culture.id == NEUTRAL_ID and getattr(attendee, "greeting_preference", None) is None


@dataclasses.dataclass
class Turn:
    """One visit's second turn: the first turn's decision and what has been seen of it since its ACK."""

    decision: Decision
    phrase_end: asyncio.Future[float]  # monotonic s when the first phrase ended (its Speech, or gesture_done voiceless)
    first_done: asyncio.Future[float]  # monotonic s of the first greeting's gesture_done: the board takes a follow-up
    # only after it, and only for its followup_ms
    language: str | None = None  # the attendee's preferred language (a registered visitor with no culture), else None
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
        self.followup_ms: int | None = None  # the board's, read at link up (None: not known; the board decides)

    @property
    def possible(self) -> bool:
        """Whether a reply can be heard or seen at all (a listener, or a camera's tracker)."""
        return self.listener is not None or self.orch.tracker is not None

    def window_problem(self, followup_ms: int) -> str | None:
        """Why the board's followup_ms is too short for this host's reply window, said once at link up; None if it fits."""
        self.followup_ms = followup_ms
        window_ms = self.orch.settings.reply_window_ms
        if followup_ms == 0:
            return ("the board takes no follow-up GREET (followup_ms 0): visitors without a badge get the first "
                    "greeting only; set it with seagr-host calibrate --set followup_ms=8000")
        if followup_ms < window_ms + RECOGNISE_MARGIN_MS:
            return (f"the board takes a follow-up GREET only {followup_ms} ms after its first greeting (followup_ms), "
                    f"less than the reply window {window_ms} ms plus {RECOGNISE_MARGIN_MS} ms to hear it: late replies "
                    "will be refused; raise it with seagr-host calibrate --set followup_ms=N or shorten --reply-window-ms")
        return None

    def begin(self, decision: Decision, attendee: Any | None) -> None:
        """The first GREET of a visit was ACKed (on the loop): a second turn when the visitor had no usable badge and
        there is a way to hear the reply."""
        if not self.possible or not wants_second_turn(decision, attendee):
            return
        if self.turn is not None:  # a visit that never said it ended (no zone_left)
            self._end("left")
        loop = asyncio.get_running_loop()
        turn = Turn(decision, loop.create_future(), loop.create_future(), language=getattr(attendee, "preferred_language", None))
        self.turn = turn
        turn.task = self.orch.spawn(self._run(turn), "second-turn")

    def new_visit(self) -> None:
        """A zone entered (on the loop, before its VisitStarted): a turn still pending belongs to the visit before."""
        if self.turn is not None:
            self._end("left")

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
                _resolve(t.first_done, time.monotonic())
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
        """The turn, whose failure (a bug) still ends it with its one SecondTurn record (and spawn's notice)."""
        try:
            await self._turn(t)
        except asyncio.CancelledError:
            raise
        except Exception as exc:
            if self.turn is t:
                self._finish(t, f"failed: {type(exc).__name__}")
            raise

    async def _turn(self, t: Turn) -> None:
        """Phrase end -> listening window -> the reply -> the answer -> after the first gesture, the follow-up GREET."""
        from ..greeting.replies import ReplyMatch, answer
        st = self.orch.settings
        phrase_end_s = await t.phrase_end
        match, why, end_s = await self._reply(phrase_end_s, st.reply_window_ms / 1000.0)
        heard_s = time.monotonic()
        if match is None and why.startswith(NOT_UNDERSTOOD):  # an utterance, but no words in it: unsure
            match = ReplyMatch("none", None, None, None, 0.0, why)
        if match is None:
            self.orch.publish(R.ReplyHeard(source="none", rule=why))
            self._finish(t, "silence" if why == "silence" else "off")
            return
        self.orch.publish(R.ReplyHeard(source=match.kind, language=match.language, phrase_id=match.phrase_id,
                                       culture=match.culture.key if match.culture is not None else None,
                                       confidence=round(float(match.confidence), 3), rule=match.rule,
                                       latency_ms=round((heard_s - end_s) * 1000.0, 1) if end_s is not None else None))
        outcome = "matched" if match.culture is not None else "unsure"
        sel = answer(self.orch.catalogue, match, t.language or st.venue_language)
        done_s = await t.first_done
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
        if self.followup_ms is not None and (time.monotonic() - done_s) * 1000.0 >= self.followup_ms - LATE_MARGIN_MS:
            self._finish(t, "late", record)  # the board's follow-up window has closed: a GREET would be NACKed
            return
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

    async def _reply(self, phrase_end_s: float, window_s: float) -> tuple[Any, str, float | None]:
        """The reply window, heard and watched at once: (its match or None, why, when the reply ended). A recognised
        reply wins at once; else, once both have ended, a spoken reply not understood, a gesture below the threshold,
        or none (the listener's why)."""
        ways = []
        if self.listener is not None:
            ways.append(asyncio.ensure_future(self._listen(phrase_end_s, window_s)))
        if self.orch.tracker is not None:
            ways.append(asyncio.ensure_future(self._watch(phrase_end_s, window_s)))
        results = []
        try:
            pending = set(ways)
            while pending:
                done, pending = await asyncio.wait(pending, return_when=asyncio.FIRST_COMPLETED)
                for way in done:
                    match = way.result()[0]
                    if match is not None and match.culture is not None:
                        return way.result()
                results = [w.result() for w in ways if w.done()]
        finally:
            for way in ways:
                way.cancel()
        return next((r for r in results if r[0] is not None), next((r for r in results if r[1] == "silence"), results[0]))

    async def _watch(self, window_start_s: float, window_s: float) -> tuple[Any, str, float | None]:
        """The visitor's face in the tracker's keypoints, for a bow in the window: (its match or None, why, when seen)."""
        from ..greeting.replies import match_gesture
        from ..perception.replies import BASELINE_S, BowWatcher
        tracker, st = self.orch.tracker, self.orch.settings
        track = tracker.visitor(self.orch.zone_distance_mm).track_id
        watcher = BowWatcher(window_start_s)
        fed_s = window_start_s - BASELINE_S  # the images before the window give the visitor's own baseline
        while True:
            for t_s, keypoints in tracker.keypoints_since(track, fed_s):
                if t_s > fed_s:
                    watcher.add(t_s, keypoints)
                    fed_s = t_s
            seen = watcher.result()
            if seen is not None:
                return match_gesture(self.orch.catalogue, seen[0], seen[1], st.reply_threshold), "seen", time.monotonic()
            if time.monotonic() >= window_start_s + window_s:
                return None, "silence", None
            await asyncio.sleep(WATCH_EVERY_S)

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
