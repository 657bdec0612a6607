"""The orchestrator, on the session's loop: on zone entered, badge -> attendee -> consent -> emotion -> decide -> GREET before the host timeout; speech on gesture started; every step published once as a record."""
from __future__ import annotations

import asyncio
import threading
import time
from collections import deque
from typing import Any, Callable

from .. import _protocol as P
from .. import records as R
from ..board.link import Link, LinkError, LinkEvent, NackError
from ..greeting.culture import Catalogue
from ..greeting.decide import Decision, consent_for, decide
from ..greeting.registry import Registry
from ..records import RecordBus
from ..records.log import InteractionLog
from ..records.summary import SummaryFold
from ..records.terminal import TerminalLines
from .camera import LatestImage
from .perceiver import Perception
from .second_turn import SecondTurns
from .settings import HOST_TIMEOUT_MARGIN_MS, MIN_DEADLINE_MS, Settings

MAX_DECISIONS = 100  # the last decisions kept for the end-of-run summary (the log has them all)
HEALTH_EVERY_S = 10.0  # how often the subscribers' counters are checked for drops and failures
NO_IMAGES_WAIT_MS = 250  # at zone entry without a recent camera image, wait this long for one, then greet without
CAMERA_CHECK_S = 0.2  # how often the loop looks whether the camera has ended
SPEECH_WAIT_S = 10.0  # at the end, speech already started may finish this long
GREET_LAST_MS = 1000.0  # at the end, the greeting being decided may take its deadline and this (the GREET's retries)


class Summary:
    """What a run did: the summary fold of the record stream, plus the last decisions (bounded)."""

    def __init__(self) -> None:
        self.fold = SummaryFold(keep_visits=False)  # the log has every visit; memory stays flat over a day
        self.decisions: deque[Decision] = deque(maxlen=MAX_DECISIONS)

    @property
    def visits(self) -> int:
        """Visits (zone entered)."""
        return self.fold.visits

    @property
    def greeted(self) -> int:
        """GREETs the board acknowledged."""
        return self.fold.greets_sent

    @property
    def fallbacks(self) -> int:
        """Fallback greetings the board performed."""
        return self.fold.fallbacks

    @property
    def spoken(self) -> int:
        """Phrases spoken."""
        return self.fold.spoken

    @property
    def greet_ms(self) -> list[float]:
        """Zone entered -> GREET sent, per greeting."""
        return self.fold.greet_ms

    def latency_text(self) -> str:
        """Zone entered -> GREET sent: median and worst."""
        return self.fold.latency_text()


class Orchestrator:
    """Runs greetings on the session's loop: the link's events in, a GREET for each zone entered, every step a record.

    Everything here runs on the loop's thread except _feed_tracker (the tracker's own thread, which only feeds
    camera images to the tracker and wakes the loop) and the speech worker's done callback (handed to the loop).
    """

    def __init__(self, link: Link, images: LatestImage | None, registry: Registry | None, catalogue: Catalogue,
                 perception: Perception | None, log: InteractionLog | None, settings: Settings | None = None,
                 speaker: Any = None, echo: Callable[[str], None] | None = print, bus: RecordBus | None = None,
                 venue: Any = None, listener: Any = None) -> None:
        self.link, self.images, self.registry, self.catalogue = link, images, registry, catalogue
        self.venue = venue  # a VenueBridge: greeted_by(badge_id) says who greeted this visitor today
        self.perception, self.log = perception, log
        self.settings = settings or Settings()
        self.speaker = speaker
        self.bus = bus or RecordBus()
        self.summary = Summary()
        self.bus.subscribe("summary", self.summary.fold.add_record, inline=True)
        if log is not None:
            log.attach(self.bus)
        if echo is not None:
            self.bus.subscribe("terminal", TerminalLines(echo))
        self.turns = SecondTurns(self, listener)  # a badge-less visitor's reply and the follow-up GREET
        self.bus.subscribe("second-turn", self.turns.see, inline=True)
        self._loop: asyncio.AbstractEventLoop | None = None
        self._early: list[R.Record] = []  # records handed in before the loop started
        self._pending: Decision | None = None  # the GREET whose gesture_started starts speech
        self._greeting: asyncio.Task[Decision] | None = None
        self._next_entry: LinkEvent | None = None  # a zone entered that came while a greeting was being decided
        self._tasks: list[asyncio.Task[Any]] = []
        self._reported_trouble: dict[str, tuple[int, int]] = {}
        self.visits_left = 0  # visitors who left the zone (zone_left events)
        self.left_changed: asyncio.Event | None = None
        self.deadline_ms = float(self.settings.greet_deadline_ms)  # lowered to fit the board's host timeout
        self.host_timeout_ms: float | None = None  # the board's, read at link up: past it the board greets on its own
        self._fallback_ms = float("-inf")  # when the last fallback_used arrived (host clock)
        self.tracker: Any = None  # perception's VisitorTracker, fed every camera image by _feed_tracker
        self._tracked: asyncio.Event | None = None  # set (from the tracker's thread) after each analysed image
        self._tracker_stop = threading.Event()
        self._tracker_thread: threading.Thread | None = None
        self.zone_distance_mm: float | None = None  # the last zone entered's distance
        if images is not None and perception is not None:
            self.tracker = self._make_tracker()

    def _make_tracker(self) -> Any:
        """The tracker that follows the faces in view: badges, consent and emotion are known before zone entry."""
        p = self.perception
        return p.per.VisitorTracker(self._consent_for_badge, detector=p.track_detector(), reader=p.badges,
                                    face_probs=p.face_probs, fov_deg=self.settings.camera_fov_deg,
                                    framing="none" if p.detector_kind == "haar" else "fer",
                                    follow=p.detector_kind != "haar", threshold=self.settings.emotion_threshold,
                                    min_votes=self.settings.badge_min_votes,
                                    emotion_window=self.settings.emotion_images)

    # --- on the loop ----------------------------------------------------------------------------

    def start(self) -> None:
        """Take the loop (call on it): the tracker's thread, the STATUS poll, the camera and subscriber checks."""
        self._loop = asyncio.get_running_loop()
        self._tracked = asyncio.Event()
        self.left_changed = asyncio.Event()
        for rec in self._early:
            self.publish(rec)
        self._early.clear()
        if self.tracker is not None:
            self._tracker_thread = threading.Thread(target=self._feed_tracker, name="seagr-tracker", daemon=True)
            self._tracker_thread.start()
        for job, name in ((self._poll_status, "status-poll"), (self._watch_camera, "camera-check"),
                          (self._watch_subscribers, "subscriber-check")):
            self._tasks.append(self.spawn(job(), name))

    async def stop(self, hurry: asyncio.Event | None = None) -> None:
        """End the periodic work; let the greeting being decided finish (its GREET is told, sent or not) and speech
        already started finish, unless hurry is set (a second Ctrl-C) meanwhile; stop feeding the tracker."""
        hurry = hurry or asyncio.Event()
        for task in self._tasks:
            task.cancel()
        await asyncio.gather(*self._tasks, return_exceptions=True)  # failures were said as notices by spawn()
        self._tasks.clear()
        greeting = self._greeting
        if greeting is not None and not greeting.done():
            await _until(greeting, hurry, (self.deadline_ms + GREET_LAST_MS) / 1000.0)
            if not greeting.done():
                greeting.cancel()
                await asyncio.gather(greeting, return_exceptions=True)
                self.publish(R.GreetRefused(error="the session ended while the GREET was being decided"))
        self.turns.close()
        if self.speaker is not None and not hurry.is_set():
            speaking = asyncio.ensure_future(self._wait_speech())
            await _until(speaking, hurry, SPEECH_WAIT_S)
            speaking.cancel()
            await asyncio.gather(speaking, return_exceptions=True)
        self._check_subscribers(force=True)
        await asyncio.to_thread(self.close)  # the tracker's thread may be inside an analysis: joined off the loop

    async def _wait_speech(self) -> None:
        """Speech already started may finish (its records come back to the loop meanwhile)."""
        while self.speaker.busy():
            await asyncio.sleep(0.02)

    def close(self) -> None:
        """Stop feeding the tracker (from any thread but the tracker's)."""
        if self._tracker_thread is not None:
            self._tracker_stop.set()
            self._tracker_thread.join(2.0)
            if not self._tracker_thread.is_alive():
                self.tracker = None  # its models go now (not at interpreter exit, held by a speech callback)
            self._tracker_thread = None

    @property
    def greeting(self) -> asyncio.Task[Decision] | None:
        """The greeting being decided (or the last one), a task on the loop."""
        return self._greeting

    def publish(self, record: R.Record) -> R.Record:
        """Put one record on the stream (the only way anything the orchestrator does is told); on the loop."""
        return self.bus.publish(record)

    def hand_in(self, record: R.Record) -> bool:
        """A record made on another thread (speech, the log's trouble): the loop publishes it in order.
        False when the loop has ended (the caller says it some other way)."""
        if self._loop is None:
            self._early.append(record)
            return True
        try:
            self._loop.call_soon_threadsafe(self.publish, record)
        except RuntimeError:  # the loop is closed
            return False
        return True

    def _consent_for_badge(self, badge_id: str | None) -> bool:
        """Whether the wearer of this badge (None: a face without one) may have their face analysed (tracker's thread)."""
        attendee = self.registry.lookup(badge_id) if (self.registry is not None and badge_id) else None
        return consent_for(attendee, self.settings.face_policy)[0]

    def _feed_tracker(self) -> None:
        """The tracker's thread: the newest camera image into the tracker, then wake the loop; until the source ends."""
        seen = 0
        loop = self._loop
        assert loop is not None and self._tracked is not None
        while not self._tracker_stop.is_set() and not self.images.ended:
            seen, image = self.images.next(seen, 0.5)
            if image is not None:
                self.tracker.update(image)
                try:
                    loop.call_soon_threadsafe(self._tracked.set)
                except RuntimeError:  # the loop ended before this thread was told to stop
                    return

    async def _tracker_update(self, timeout_s: float) -> None:
        """Until the tracker has analysed another camera image, or timeout_s."""
        assert self._tracked is not None
        self._tracked.clear()
        try:
            await asyncio.wait_for(self._tracked.wait(), max(0.0, timeout_s))
        except asyncio.TimeoutError:
            pass

    async def _poll_status(self) -> None:
        """STATUS now and then for the timeline (distance and gate state)."""
        every_s = self.settings.status_poll_ms / 1000.0
        if not every_s:
            return
        while True:
            await asyncio.sleep(every_s)
            if not self.link.up:
                continue
            try:
                st = await self.link.status()
            except LinkError:
                continue
            gate = (P.GateState(st.gate_state).name.lower() if st.gate_state in P.GateState._value2member_map_
                    else f"unknown_{st.gate_state}")
            self.publish(R.StatusSample(gate=gate, distance_mm=st.distance_mm, fw_ms=st.uptime_ms,
                                        greetings=st.greetings, fallbacks=st.fallbacks,
                                        sonar_timeouts=st.sonar_timeouts, sonar_stuck=st.sonar_stuck,
                                        step_backs=st.step_backs, rx_crc_errors=st.rx_crc_errors,
                                        duplicates=st.duplicates, flags=int(st.flags)))

    async def _watch_camera(self) -> None:
        """Say once when the camera's source has ended or failed: greetings go on without badges or faces."""
        if self.images is None:
            return
        while not self.images.ended:
            await asyncio.sleep(CAMERA_CHECK_S)
        self.publish(R.Camera(state="ended", reason=self.images.error or "the source ended"))

    async def _watch_subscribers(self) -> None:
        """Every HEALTH_EVERY_S, a notice for each subscriber that dropped or failed records since the last one."""
        while True:
            await asyncio.sleep(HEALTH_EVERY_S)
            self._check_subscribers()

    def _check_subscribers(self, force: bool = False) -> None:
        """A notice for each subscriber that dropped or failed records since the last look."""
        for h in self.bus.health():
            seen = (h["dropped"], h["failed"])
            if (h["dropped"] or h["failed"]) and self._reported_trouble.get(h["name"]) != seen:
                self._reported_trouble[h["name"]] = seen
                self.publish(R.Notice(source="records", message=(
                    f"subscriber {h['name']} is behind or failing: {h['dropped']} record(s) dropped, {h['failed']} failed"
                    + (f" (last: {h['last_error']})" if h["last_error"] else "") + "; greeting goes on")))

    async def fit_deadline(self) -> None:
        """Keep the GREET deadline at least HOST_TIMEOUT_MARGIN_MS inside the board's configured host timeout."""
        try:
            host_timeout_ms = await self.link.config_get(P.ConfigKey.HOST_TIMEOUT_MS)
        except LinkError:
            return
        fitted = min(float(self.settings.greet_deadline_ms), float(host_timeout_ms - HOST_TIMEOUT_MARGIN_MS))
        self.deadline_ms = max(fitted, float(MIN_DEADLINE_MS))
        self.host_timeout_ms = float(host_timeout_ms)
        self.publish(R.Deadline(greet_deadline_ms=self.deadline_ms, host_timeout_ms=host_timeout_ms))
        if self.turns.possible:
            try:
                followup_ms = await self.link.config_get(P.ConfigKey.FOLLOWUP_MS)
            except LinkError:
                return
            problem = self.turns.window_problem(followup_ms)
            if problem is not None:
                self.publish(R.Notice(source="second turn", message=problem))

    def handle(self, ev: LinkEvent) -> None:
        """One item of the link's event stream (the link's callback, on the loop)."""
        if ev.kind != "event":
            if ev.kind in ("down", "reset"):
                self._pending = None  # a board that rebooted or vanished will not start that gesture
            self.publish(R.LinkChange(state=ev.kind, reason=ev.reason,
                                      fw_version=(f"{ev.hello.fw_version >> 8}.{ev.hello.fw_version & 0xFF}"
                                                  if ev.hello else None)))
            if ev.kind in ("up", "reset"):
                self.spawn(self.fit_deadline(), "fit-deadline")
            return
        be = ev.board_event
        assert be is not None
        try:
            kind: P.EventKind | None = P.EventKind(be.event)
            kind_name = kind.name.lower()
        except ValueError:
            kind, kind_name = None, f"unknown_{be.event}"
        try:
            gate = P.GateState(be.gate_state).name.lower()
        except ValueError:
            gate = f"unknown_{be.gate_state}"
        detail: Any = be.detail
        if kind in (P.EventKind.GESTURE_STARTED, P.EventKind.GESTURE_DONE, P.EventKind.GESTURE_ABORTED):
            try:
                detail = P.Gesture(be.detail).name.lower()
            except ValueError:
                pass
        self.publish(R.BoardEvent(event=kind_name, detail=detail, gate=gate, distance_mm=be.distance_mm, fw_ms=be.time_ms))
        if kind == P.EventKind.ZONE_ENTERED:
            self.turns.new_visit()
            late_ms = _now_ms() - ev.host_ms
            self.publish(R.VisitStarted(visit=self.summary.visits, distance_mm=be.distance_mm, late_ms=round(late_ms, 1)))
            if self._greeting is not None and not self._greeting.done():
                self._next_entry = ev  # taken up when the GREET being decided is sent (if still in time then)
            else:
                self._take_entry(ev)
        elif kind == P.EventKind.FALLBACK_USED:
            self._fallback_ms = ev.host_ms
        elif kind == P.EventKind.GESTURE_STARTED and be.detail in P.GREET_GESTURES:
            self._speak_for(detail)
        elif kind == P.EventKind.ZONE_LEFT:
            self.visits_left += 1
            self._pending = None
            if self.left_changed is not None:
                self.left_changed.set()

    def _take_next_entry(self, done: asyncio.Task[Any]) -> None:
        """A greeting ended: a zone entered that came meanwhile is taken up now (handle() says if it is too late)."""
        ev, self._next_entry = self._next_entry, None
        if ev is not None and not done.cancelled():
            self._take_entry(ev)

    def _take_entry(self, ev: LinkEvent) -> None:
        """A zone entered event taken up: its greeting, or why not (too late: the board greets on its own)."""
        be = ev.board_event
        assert be is not None
        late_ms = _now_ms() - ev.host_ms
        if late_ms > self.deadline_ms:
            self.publish(R.GreetRefused(error=f"zone entered {late_ms:.0f} ms ago: too late, the board greets on its own"))
            return
        self.zone_distance_mm = be.distance_mm  # the sonar's distance: which face is the visitor's
        self._greeting = self.spawn(self.greet_visitor(ev.host_ms), "greeting")
        self._greeting.add_done_callback(self._take_next_entry)

    def spawn(self, coro: Any, name: str) -> asyncio.Task[Any]:
        """A task on the loop whose failure is said as a notice, never lost."""
        assert self._loop is not None
        task = self._loop.create_task(coro, name=f"seagr-{name}")

        def done(t: asyncio.Task[Any]) -> None:
            """Say a task's unexpected failure."""
            if not t.cancelled() and t.exception() is not None:
                exc = t.exception()
                self.publish(R.Notice(source="session", message=f"{name} failed: {type(exc).__name__}: {exc}"))
        task.add_done_callback(done)
        return task

    # --- one visitor --------------------------------------------------------------------------

    async def greet_visitor(self, entered_ms: float, distance_mm: float | None = None) -> Decision:
        """Take the tracker's visitor (badge, then emotion with consent), decide, GREET, then publish, all before the deadline.

        distance_mm: the sonar's distance at zone entry (default: the last zone entered event's).
        """
        st = self.settings
        distance_mm = self.zone_distance_mm if distance_mm is None else distance_mm
        deadline = entered_ms + self.deadline_ms
        state = await self._visitor_state(entered_ms, distance_mm, deadline - 60.0)
        badge_id, votes = (state.badge_id, state.votes) if state is not None else (None, 0)
        badge_ms = _now_ms() - entered_ms
        attendee = self.registry.lookup(badge_id) if (self.registry is not None and badge_id) else None
        bh = self.log.hash_badge(badge_id) if self.log is not None else None
        why_not = {self.log.hash_badge(b) if self.log is not None else "?": state.why_not.get(b, "")
                   for b in ([*state.off_body, *state.others] if state else []) if b != badge_id}
        elsewhere = sorted(why_not)
        self.publish(R.BadgeRead(badge=bh, votes=votes, registered=attendee is not None, read_ms=round(badge_ms, 1),
                                 face_tracked_ms=round(state.age_s * 1000.0) if state is not None and state.box else None,
                                 not_on_visitor=elsewhere, not_on_visitor_why={h: why_not[h] for h in elsewhere}))
        consent, source = consent_for(attendee, st.face_policy)
        self.publish(R.ConsentDecided(policy=st.face_policy, consent=consent, source=source))
        faces, probs = 0, None
        if consent and state is not None and state.consent and state.emotion_images:
            # the smoothed mean of the last emotion_images analyses of this face
            faces, probs = min(state.emotion_images, st.emotion_images), state.probs
        d = decide(attendee, st.face_policy, probs, self.catalogue, st.venue_language, st.emotion_threshold, faces, bh)
        if self.venue is not None and badge_id:
            greeted_by = self.venue.returning(badge_id, bh)
            if greeted_by is not None:
                d.selection = self.catalogue.welcome_back(d.selection, greeted_by)
        d.badge_ms, d.decide_ms = badge_ms, _now_ms() - entered_ms
        sel, aff = d.selection, d.affect
        self.publish(R.EmotionEstimated(category=d.emotion, faces=faces, analysed=consent,
                                        probs=None if probs is None else [round(float(p), 4) for p in probs]))
        self.publish(R.DecisionMade(badge=bh, culture=sel.culture.key, culture_id=sel.culture.id,
                                    gesture=sel.gesture_name, gesture_override=sel.gesture != P.Gesture.DEFAULT,
                                    phrase_language=sel.language, phrase=sel.phrase, emotion=d.emotion, alpha=aff.alpha,
                                    beta=aff.beta, tone=aff.tone.name.lower(), reason=sel.reason,
                                    decide_ms=round(d.decide_ms, 1)))
        def answered(answer: P.Message, rtt_ms: float) -> None:
            """The board's ACK, the moment it is read: the gesture's own events come after it, and its speech with it."""
            if isinstance(answer, P.Ack):
                d.greet_ms, d.rtt_ms, d.outcome = _now_ms() - entered_ms - rtt_ms, rtt_ms, "greeted"
                self._pending = d
                self.publish(R.GreetSent(badge=bh, greet_ms=round(d.greet_ms, 1), rtt_ms=round(d.rtt_ms, 2),
                                         culture_id=sel.culture.id, gesture=sel.gesture_name, alpha_q15=aff.alpha_q15,
                                         beta_q15=aff.beta_q15, tone=aff.tone.name.lower()))
                self.turns.begin(d, attendee)
        late = self._board_greeted_on_its_own(entered_ms)
        if late is not None:  # a GREET now would be taken as the visit's follow-up: the board's fallback stands
            d.outcome = "late"
            self.publish(R.GreetRefused(error=late))
            self.summary.decisions.append(d)
            return d
        try:
            await self.link.greet(sel.culture.id, sel.gesture, aff.alpha_q15, aff.beta_q15, aff.tone, on_answer=answered)
        except NackError as exc:
            d.outcome = f"nacked: {exc.reason.name.lower() if hasattr(exc.reason, 'name') else exc.reason}"
            self.publish(R.GreetRefused(error=str(exc)))
        except LinkError as exc:
            d.outcome = "link_down"
            self.publish(R.GreetRefused(error=str(exc)))
        self.summary.decisions.append(d)
        return d

    def _board_greeted_on_its_own(self, entered_ms: float) -> str | None:
        """Why the first GREET of the visit entered at entered_ms must not be sent (the board's fallback came first,
        or its host timeout has passed), or None."""
        now = _now_ms()
        if self._fallback_ms >= entered_ms:
            return f"zone entered {now - entered_ms:.0f} ms ago: the board greeted on its own (fallback); GREET not sent"
        if self.host_timeout_ms is not None and now - entered_ms >= self.host_timeout_ms:
            return (f"zone entered {now - entered_ms:.0f} ms ago, past the board's host_timeout_ms "
                    f"({self.host_timeout_ms:.0f} ms): the board greets on its own; GREET not sent")
        return None

    async def _visitor_state(self, entered_ms: float, distance_mm: float | None, deadline_ms: float) -> Any:
        """The tracker's visitor (the face fitting the sonar's distance) once its decision is ready.

        Ready at once when the face has been followed long enough: its badge is decided, or it has
        been in view track_settle_ms without any badge read on it (a badge read once and not yet
        confirmed is waited for), and (with consent) emotion_images are smoothed.
        Otherwise (a face only just seen) this waits for more camera images, for the badge until the badge
        window closes and for the emotion until deadline_ms. No recent image (a camera that went
        away): the stale state, with no face, after at most NO_IMAGES_WAIT_MS; no camera at all: None.
        """
        if self.tracker is None:
            return None
        st = self.settings
        badge_deadline = entered_ms + min(st.badge_window_ms, self.deadline_ms * 0.6)
        while True:
            s = self.tracker.visitor(distance_mm)
            now = _now_ms()
            if not s.fresh and (self.images.ended or now >= entered_ms + NO_IMAGES_WAIT_MS):
                return s  # no camera images: decide without badge or face
            followed_ms = (s.age_s if s.box is not None else s.images_s) * 1000.0
            badge_known = s.fresh and (s.badge_id is not None or
                                       (followed_ms >= st.track_settle_ms and not s.pending_votes))
            emotion_known = not s.consent or s.emotion_images >= st.emotion_images
            if (badge_known or now >= badge_deadline) and (emotion_known or now >= deadline_ms):
                return s
            if now >= deadline_ms:
                return s
            await self._tracker_update(min(0.1, max(0.0, (deadline_ms - now) / 1000.0)))

    def speak_on_start(self, d: Decision) -> None:
        """This GREET was ACKed: its gesture_started speaks its phrase (the second turn's follow-up)."""
        self._pending = d

    def _speak_for(self, gesture: Any) -> None:
        """Speech starts with the gesture: the pending GREET's phrase, or the neutral one for a fallback."""
        d, self._pending = self._pending, None
        if d is not None:
            phrase, language, tone = d.selection.phrase, d.selection.language, d.affect.tone
        else:
            neutral = self.catalogue.select(None, self.settings.venue_language)
            phrase, language, tone = neutral.phrase, neutral.language, P.Tone.NORMAL
        tone_name = P.Tone(tone).name.lower()
        if self.speaker is None:
            self.publish(R.Speech(phrase_language=language, phrase=phrase, tone=tone_name, spoken=False, reason="voice off"))
            return

        def done(result: Any) -> None:
            """On the speech worker: hand the utterance (or why there was none) to the loop, which publishes it."""
            if isinstance(result, BaseException) or not hasattr(result, "voice"):
                rec = R.Speech(phrase_language=language, phrase=phrase, tone=tone_name, spoken=False, reason=str(result))
            else:
                rec = R.Speech(phrase_language=language, phrase=phrase, voice=result.voice, tone=tone_name, spoken=True,
                               audio_s=round(result.audio_s, 3), synth_ms=round(result.synth_ms, 1),
                               wav=str(result.wav_path) if result.wav_path else None)
            self.hand_in(rec)
        self.speaker.say_async(phrase, language, tone, done)


async def _until(work: asyncio.Future[Any], hurry: asyncio.Event, timeout_s: float) -> None:
    """Wait for work to finish, at most timeout_s, and not past hurry being set (work is not cancelled here)."""
    hurried = asyncio.ensure_future(hurry.wait())
    try:
        await asyncio.wait((work, hurried), timeout=timeout_s, return_when=asyncio.FIRST_COMPLETED)
    finally:
        hurried.cancel()
        await asyncio.gather(hurried, return_exceptions=True)


def _now_ms() -> float:
    """The host's monotonic clock in ms (the link's clock)."""
    return time.monotonic() * 1000.0
