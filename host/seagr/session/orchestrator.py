"""The orchestrator: on zone entered, badge -> attendee -> consent -> emotion -> decide -> GREET before the host timeout; speech on gesture started; every step published once as a record."""
from __future__ import annotations

import queue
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
from .camera import LatestFrame
from .perceiver import Perception
from .settings import Settings

HOST_TIMEOUT_MARGIN_MS = 400  # GREET goes out at least this long before the board gives up and falls back
MIN_DEADLINE_MS = 150  # below this there is no time to read a badge at all
MAX_DECISIONS = 100  # the last decisions kept for the end-of-run summary (the log has them all)
HEALTH_EVERY_S = 10.0  # how often the subscribers' counters are checked for drops and failures
NO_FRAMES_WAIT_MS = 250  # at zone entry without a recent frame, wait this long for one, then greet without


class Summary:
    """What a run did: the summary fold of the record stream, plus the last decisions (bounded)."""

    def __init__(self) -> None:
        self.fold = SummaryFold(keep_visits=False)  # the log has every visit; memory stays flat over a day
        self.decisions: deque[Decision] = deque(maxlen=MAX_DECISIONS)
        self.nacked = 0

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
    """Runs greetings: reads the link's events, answers each zone entered with a GREET, publishes every step as a record."""

    def __init__(self, link: Link, frames: LatestFrame | None, registry: Registry | None, catalogue: Catalogue,
                 perception: Perception | None, log: InteractionLog | None, settings: Settings | None = None,
                 speaker: Any = None, echo: Callable[[str], None] | None = print, bus: RecordBus | None = None,
                 venue: Any = None) -> None:
        self.link, self.frames, self.registry, self.catalogue = link, frames, registry, catalogue
        self.venue = venue  # a VenueBridge: returning(badge_id, log_hash) says who greeted this visitor today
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
        self._handoff: queue.SimpleQueue[R.Record] = queue.SimpleQueue()  # records made on other threads (speech)
        self._pending: Decision | None = None  # the GREET whose gesture_started starts speech
        self._last_status_ms = 0.0
        self._last_health_s = time.monotonic()
        self._reported_trouble: dict[str, tuple[int, int]] = {}
        self._visits_left = 0
        self._camera_reported = False
        self.deadline_ms = float(self.settings.greet_deadline_ms)  # lowered to fit the board's host timeout
        self.tracker: Any = None  # perception's VisitorTracker, fed every frame by _feed_tracker
        self.zone_distance_mm: float | None = None  # the last zone entered's distance
        if frames is not None and perception is not None:
            self._start_tracker()

    def _start_tracker(self) -> None:
        """Follow the faces in view from now on: badges, consent and emotion are known before zone entry."""
        p = self.perception
        self.tracker = p.per.VisitorTracker(self._consent_for_badge, detector=p.track_detector(), reader=p.badges,
                                            face_probs=p.face_probs, fov_deg=self.settings.camera_fov_deg,
                                            framing="none" if p.detector_kind == "haar" else "fer",
                                            follow=p.detector_kind != "haar",
                                            threshold=self.settings.emotion_threshold,
                                            min_votes=self.settings.badge_min_votes,
                                            emotion_window=self.settings.emotion_frames)
        self._tracker_stop = threading.Event()
        self._tracker_thread = threading.Thread(target=self._feed_tracker, name="seagr-tracker", daemon=True)
        self._tracker_thread.start()

    def _feed_tracker(self) -> None:
        """The frame loop: the newest frame into the tracker, until the source ends or close()."""
        seen = 0
        while not self._tracker_stop.is_set() and not self.frames.ended:
            seen, frame = self.frames.next(seen, 0.5)
            if frame is not None:
                self.tracker.update(frame)

    def close(self) -> None:
        """Stop feeding the tracker."""
        if self.tracker is not None:
            self._tracker_stop.set()
            self._tracker_thread.join(2.0)

    def _consent_for_badge(self, badge_id: str | None) -> bool:
        """Whether the wearer of this badge (None: a face without one) may have their face analysed."""
        attendee = self.registry.lookup(badge_id) if (self.registry is not None and badge_id) else None
        return consent_for(attendee, self.settings.face_policy)[0]

    def publish(self, record: R.Record) -> R.Record:
        """Put one record on the stream (the only way anything the orchestrator does is told)."""
        return self.bus.publish(record)

    # --- the loop -----------------------------------------------------------------------------

    def run(self, stop: threading.Event, until_visits: int | None = None, idle_after_s: float = 0.0) -> Summary:
        """Handle events until stop is set (or until_visits visitors have left, plus idle_after_s)."""
        done_at: float | None = None
        while not stop.is_set():
            ev = self.link.next_event(0.02)
            if ev is not None:
                self.handle(ev)
            self.take_handoffs()
            self._poll_status()
            self._check_camera()
            self._check_subscribers()
            if until_visits is not None and done_at is None and self._visits_left >= until_visits:
                done_at = time.monotonic() + idle_after_s
            if done_at is not None and time.monotonic() >= done_at:
                break
        if self.speaker is not None:
            self.speaker.wait(10.0)
        self.take_handoffs()
        self._check_subscribers(force=True)
        self.bus.flush(5.0)
        self.close()
        return self.summary

    def hand_in(self, record: R.Record) -> None:
        """A record made on another thread (an operator's key or command): the loop publishes it in order."""
        self._handoff.put(record)

    def take_handoffs(self) -> None:
        """Publish the records other threads handed in (the loop owns the stream)."""
        while True:
            try:
                rec = self._handoff.get_nowait()
            except queue.Empty:
                return
            self.publish(rec)

    def _check_subscribers(self, force: bool = False) -> None:
        """Every HEALTH_EVERY_S: a notice for each subscriber that dropped or failed records since the last one."""
        now = time.monotonic()
        if not force and now - self._last_health_s < HEALTH_EVERY_S:
            return
        self._last_health_s = now
        for h in self.bus.health():
            seen = (h["dropped"], h["failed"])
            if (h["dropped"] or h["failed"]) and self._reported_trouble.get(h["name"]) != seen:
                self._reported_trouble[h["name"]] = seen
                self.publish(R.Notice(source="records", message=(
                    f"subscriber {h['name']} is behind or failing: {h['dropped']} record(s) dropped, {h['failed']} failed"
                    + (f" (last: {h['last_error']})" if h["last_error"] else "") + "; greeting goes on")))

    def _fit_deadline(self) -> None:
        """Keep the GREET deadline at least HOST_TIMEOUT_MARGIN_MS inside the board's configured host timeout."""
        try:
            host_timeout_ms = self.link.config_get(P.ConfigKey.HOST_TIMEOUT_MS)
        except LinkError:
            return
        fitted = min(float(self.settings.greet_deadline_ms), float(host_timeout_ms - HOST_TIMEOUT_MARGIN_MS))
        fitted = max(fitted, float(MIN_DEADLINE_MS))
        self.deadline_ms = fitted
        self.publish(R.Deadline(greet_deadline_ms=fitted, host_timeout_ms=host_timeout_ms))

    def _check_camera(self) -> None:
        """Say once when the frame source has ended or failed: greetings go on without badges or faces."""
        if self.frames is None or not self.frames.ended or self._camera_reported:
            return
        self._camera_reported = True
        self.publish(R.Camera(state="ended", reason=self.frames.error or "the source ended"))

    def _poll_status(self) -> None:
        """Publish STATUS now and then for the timeline (distance and gate state)."""
        s = self.settings.status_poll_ms
        now = time.monotonic() * 1000.0
        if not s or not self.link.up or now - self._last_status_ms < s:
            return
        self._last_status_ms = now
        try:
            st = self.link.status()
        except LinkError:
            return
        gate = P.GateState(st.gate_state).name.lower() if st.gate_state in P.GateState._value2member_map_ else f"unknown_{st.gate_state}"
        self.publish(R.StatusSample(gate=gate, distance_mm=st.distance_mm, fw_ms=st.uptime_ms, greetings=st.greetings,
                                    fallbacks=st.fallbacks, sonar_timeouts=st.sonar_timeouts, sonar_stuck=st.sonar_stuck,
                                    step_backs=st.step_backs, rx_crc_errors=st.rx_crc_errors, duplicates=st.duplicates,
                                    flags=int(st.flags)))

    def handle(self, ev: LinkEvent) -> None:
        """One item of the link's event stream."""
        if ev.kind != "event":
            if ev.kind in ("down", "reset"):
                self._pending = None  # a board that rebooted or vanished will not start that gesture
            self.publish(R.LinkChange(state=ev.kind, reason=ev.reason,
                                      fw_version=(f"{ev.hello.fw_version >> 8}.{ev.hello.fw_version & 0xFF}"
                                                  if ev.hello else None)))
            if ev.kind in ("up", "reset"):
                self._fit_deadline()
            return
        e = ev.event
        assert e is not None
        try:
            kind = P.EventKind(e.event)
            kind_name = kind.name.lower()
        except ValueError:
            kind, kind_name = None, f"unknown_{e.event}"
        try:
            gate = P.GateState(e.gate_state).name.lower()
        except ValueError:
            gate = f"unknown_{e.gate_state}"
        detail: Any = e.detail
        if kind in (P.EventKind.GESTURE_STARTED, P.EventKind.GESTURE_DONE, P.EventKind.GESTURE_ABORTED):
            try:
                detail = P.Gesture(e.detail).name.lower()
            except ValueError:
                pass
        self.publish(R.BoardEvent(event=kind_name, detail=detail, gate=gate, distance_mm=e.distance_mm, fw_ms=e.time_ms))
        if kind == P.EventKind.ZONE_ENTERED:
            late_ms = _now_ms() - ev.host_ms
            self.publish(R.VisitStarted(visit=self.summary.visits, distance_mm=e.distance_mm, late_ms=round(late_ms, 1)))
            if late_ms > self.deadline_ms:
                self.publish(R.GreetRefused(error=f"zone entered {late_ms:.0f} ms ago: too late, the board greets on its own"))
            else:
                self.zone_distance_mm = e.distance_mm  # the sonar's distance: which face is the visitor's
                self.greet_visitor(ev.host_ms)
        elif kind == P.EventKind.GESTURE_STARTED and e.detail in P.GREET_GESTURES:
            self._speak_for(detail)
        elif kind == P.EventKind.ZONE_LEFT:
            self._visits_left += 1
            self._pending = None

    # --- one visitor --------------------------------------------------------------------------

    def greet_visitor(self, entered_ms: float, distance_mm: float | None = None) -> Decision:
        """Take the tracker's visitor (badge, then emotion with consent), decide, publish, then GREET, all before the deadline.

        distance_mm: the sonar's distance at zone entry (default: the last zone entered event's).
        """
        st = self.settings
        distance_mm = self.zone_distance_mm if distance_mm is None else distance_mm
        deadline = entered_ms + self.deadline_ms
        state = self._visitor_state(entered_ms, distance_mm, deadline - 60.0)
        badge_id, votes = (state.badge_id, state.votes) if state is not None else (None, 0)
        badge_ms = _now_ms() - entered_ms
        attendee = self.registry.lookup(badge_id) if (self.registry is not None and badge_id) else None
        bh = self.log.hash_badge(badge_id) if self.log is not None else None
        elsewhere = sorted({self.log.hash_badge(b) if self.log is not None else "?"
                            for b in ([*state.off_body, *state.others] if state else []) if b != badge_id})
        self.publish(R.BadgeRead(badge=bh, votes=votes, registered=attendee is not None, read_ms=round(badge_ms, 1),
                                 face_tracked_ms=round(state.age_s * 1000.0) if state is not None and state.box else None,
                                 not_on_visitor=elsewhere))
        consent, source = consent_for(attendee, st.face_policy)
        self.publish(R.ConsentDecided(policy=st.face_policy, consent=consent, source=source))
        faces, probs = 0, None
        if consent and state is not None and state.consent and state.emotion_frames:
            # the smoothed mean of the last emotion_frames analyses of this face
            faces, probs = min(state.emotion_frames, st.emotion_frames), state.probs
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
        try:
            rtt = self.link.greet(sel.culture.id, sel.gesture, aff.alpha_q15, aff.beta_q15, aff.tone)
            d.greet_ms, d.rtt_ms, d.outcome = _now_ms() - entered_ms - rtt, rtt, "greeted"
            self._pending = d
            self.publish(R.GreetSent(greet_ms=round(d.greet_ms, 1), rtt_ms=round(d.rtt_ms, 2), culture_id=sel.culture.id,
                                     gesture=sel.gesture_name, alpha_q15=aff.alpha_q15, beta_q15=aff.beta_q15,
                                     tone=aff.tone.name.lower()))
        except NackError as exc:
            d.outcome = f"nacked: {exc.reason.name.lower() if hasattr(exc.reason, 'name') else exc.reason}"
            self.summary.nacked += 1
            self.publish(R.GreetRefused(error=str(exc)))
        except LinkError as exc:
            d.outcome = "link_down"
            self.publish(R.GreetRefused(error=str(exc)))
        self.summary.decisions.append(d)
        return d

    def _visitor_state(self, entered_ms: float, distance_mm: float | None, deadline_ms: float) -> Any:
        """The tracker's visitor (the face fitting the sonar's distance) once its decision is ready.

        Ready at once when the face has been followed long enough: its badge is decided, or it has
        been in view track_settle_ms without any badge read on it (a badge read once and not yet
        confirmed is waited for), and (with consent) emotion_frames are smoothed.
        Otherwise (a face only just seen) this waits for more frames, for the badge until the badge
        window closes and for the emotion until deadline_ms. No recent frame (a camera that went
        away): the stale state, with no face, after at most NO_FRAMES_WAIT_MS; no camera at all: None.
        """
        if self.tracker is None:
            return None
        st = self.settings
        badge_deadline = entered_ms + min(st.badge_window_ms, self.deadline_ms * 0.6)
        while True:
            s = self.tracker.visitor(distance_mm)
            now = _now_ms()
            if not s.fresh and (self.frames.ended or now >= entered_ms + NO_FRAMES_WAIT_MS):
                return s  # no frames: decide without badge or face
            followed_ms = (s.age_s if s.box is not None else s.frames_s) * 1000.0
            badge_known = s.fresh and (s.badge_id is not None or
                                       (followed_ms >= st.track_settle_ms and not s.pending_votes))
            emotion_known = not s.consent or s.emotion_frames >= st.emotion_frames
            if (badge_known or now >= badge_deadline) and (emotion_known or now >= deadline_ms):
                return s
            if now >= deadline_ms:
                return s
            self.tracker.wait_update(min(0.1, max(0.0, (deadline_ms - now) / 1000.0)))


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
            """Hand the utterance (or why there was none) to the loop, which publishes it."""
            if isinstance(result, BaseException) or not hasattr(result, "voice"):
                rec = R.Speech(phrase_language=language, phrase=phrase, tone=tone_name, spoken=False, reason=str(result))
            else:
                rec = R.Speech(phrase_language=language, phrase=phrase, voice=result.voice, tone=tone_name, spoken=True,
                               audio_s=round(result.audio_s, 3), synth_ms=round(result.synth_ms, 1),
                               wav=str(result.wav_path) if result.wav_path else None)
            self._handoff.put(rec)
        self.speaker.say_async(phrase, language, tone, done)


def _now_ms() -> float:
    """The host's monotonic clock in ms (the link's clock)."""
    return time.monotonic() * 1000.0
