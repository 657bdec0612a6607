"""The orchestrator on real frames (scikit-image photos with segno badges), the real perception, and links to the real firmware core (seagr-fwsim) or a scripted peer."""
from __future__ import annotations

import asyncio
import json
import time

import pytest
from fwpeer import FirmwarePeer
from orchestration import greet_once, run_orchestrator

from seagr import _protocol as P
from seagr.greeting.culture import Catalogue
from seagr.greeting.registry import Registry
from seagr.records.log import InteractionLog, read_log
from seagr.session.camera import LatestImage
from seagr.session.orchestrator import Orchestrator
from seagr.session.perceiver import Perception
from seagr.session.settings import Settings
from seagr.sim.scene import Scene, Visitor, Walk
from seagr.sim.simulator import Simulator, exists
from seagr.speech import Speaker

needs_fwsim = pytest.mark.skipif(not exists("native"), reason="build/native/seagr-fwsim is not built (make sim)")


@pytest.fixture(scope="module")
def perception():
    """The real perception stack, loaded once."""
    return Perception("blazeface")


class CountingPerception:
    """The real perception, counting face analyses (to prove consent is honoured)."""

    def __init__(self, real: Perception) -> None:
        self.real, self.per, self.face_calls = real, real.per, 0

    def __getattr__(self, name):
        return getattr(self.real, name)

    def face_probs(self, bgr, box):
        self.face_calls += 1
        return self.real.face_probs(bgr, box)


class SlowPerception(CountingPerception):
    """The real perception with every face analysis delayed by delay_s (a slow laptop)."""

    def __init__(self, real: Perception, delay_s: float) -> None:
        super().__init__(real)
        self.delay_s = delay_s

    def face_probs(self, bgr, box):
        time.sleep(self.delay_s)
        return super().face_probs(bgr, box)


def scene_of(visitor: Visitor, stand_ms: int = 3500) -> Scene:
    """One visitor walking in from 3 m to 1.4 m, standing, then leaving."""
    walks = [Walk(200, 1200, 3000, 1400, 0), Walk(1200, 1200 + stand_ms, 1400, 1400, 0),
             Walk(1200 + stand_ms, 1700 + stand_ms, 1400, 3800, 0)]
    return Scene([visitor], walks, end_ms=4500 + stand_ms)


def registry_for(tmp_path, scene: Scene) -> Registry:
    """The scene's registry written to a real CSV and loaded."""
    _, reg = scene.write(tmp_path)
    return Registry.load(reg)


@needs_fwsim
def test_visit_against_the_firmware_core(tmp_path, perception):
    visitor = Visitor("v", "astronaut", "SEAGR-0042", "Japan", "ja", "", True, "Aiko Secretname")
    scene = scene_of(visitor)
    scenario, _ = scene.write(tmp_path)
    registry = registry_for(tmp_path, scene)
    log = InteractionLog(tmp_path / "log.jsonl")
    speaker = Speaker(tmp_path / "speech")
    with Simulator("native", scenario=scenario) as sim:
        holder = {}

        def make(link):
            """The orchestrator, its camera showing the scene at the firmware's time."""
            holder["images"] = LatestImage(scene.camera(link.firmware_ms))
            return Orchestrator(link, holder["images"], registry, Catalogue.default(), perception, log, Settings(),
                                speaker=speaker, echo=lambda s: None)
        orch, status = run_orchestrator(sim.pty, make, until_left=1, idle_after_s=0.3,
                                        after=lambda link, orch: link.status())
    holder["images"].stop()
    log.close()
    summary = orch.summary
    assert summary.visits == 1 and summary.greeted == 1
    assert status.greetings == 1 and status.fallbacks == 0, "the GREET beat the firmware's host timeout"
    (d,) = summary.decisions
    assert d.registered and d.consent and d.emotion == "relaxed"  # the astronaut smiles
    assert d.selection.culture.key == "japan" and d.selection.gesture_name == "bow"
    assert d.affect.alpha_q15 == P.Q15_ONE and d.greet_ms < Settings().greet_deadline_ms
    records = read_log(tmp_path / "log.jsonl")
    kinds = [r["kind"] if r["kind"] != "event" else r["event"] for r in records]
    assert kinds.index("zone_entered") < kinds.index("badge") < kinds.index("consent") < kinds.index("emotion") \
        < kinds.index("decision") < kinds.index("greet") < kinds.index("gesture_started") < kinds.index("speech")
    started = next(r for r in records if r.get("event") == "gesture_started")
    assert started["detail"] == "bow"
    speech = next(r for r in records if r["kind"] == "speech")
    assert speech["spoken"] and speech["voice"] == "ja" and speech["t_ms"] >= started["t_ms"]
    assert list((tmp_path / "speech").glob("*.wav"))
    text = (tmp_path / "log.jsonl").read_text(encoding="utf-8")
    assert "SEAGR-0042" not in text and "Secretname" not in text, "no raw badge ids, no names"
    assert any(r["kind"] == "status" and r["distance_mm"] > 0 for r in records)


def still_frames(scene: Scene, t_ms: int):
    """A camera showing the scene frozen at t_ms, 15 frames a second."""
    frame = scene.render(t_ms)
    while True:
        yield frame
        time.sleep(1 / 15)


def running(frames: LatestImage) -> LatestImage:
    """The frames once the camera delivers (a booth's camera runs before anyone walks up)."""
    assert frames.next(0, 10.0)[1] is not None
    return frames


@pytest.mark.parametrize("consent,policy,expect_faces", [(False, "consent", False), (True, "off", False),
                                                         (False, "signage", False), (True, "signage", True),
                                                         (True, "consent", True)])
def test_consent_and_policy_decide_whether_faces_are_analysed(tmp_path, perception, consent, policy, expect_faces):
    visitor = Visitor("v", "astronaut", "B-7", "DEU", "de", "", consent)
    scene = scene_of(visitor)
    registry = registry_for(tmp_path, scene)
    counting = CountingPerception(perception)
    frames = running(LatestImage(still_frames(scene, 2000)))
    peer = FirmwarePeer()
    log = InteractionLog(None)
    try:
        d = greet_once(peer.path, lambda link: Orchestrator(link, frames, registry, Catalogue.default(), counting, log,
                                                            Settings(face_policy=policy), echo=lambda s: None))
    finally:
        frames.stop()
        peer.unplug()
    assert d.registered and d.selection.culture.key == "germany" and d.selection.phrase == "Guten Tag"
    # Under signage a face is analysed until its badge is read; a record that says no discards that analysis.
    assert (counting.face_calls > 0) == (expect_faces or policy == "signage")
    assert d.consent == expect_faces
    if expect_faces:
        assert d.emotion == "relaxed" and d.affect.alpha == 1.0
    else:
        assert d.emotion == "unknown" and d.affect.alpha == 0.85 and d.emotion_faces == 0
    assert peer.greets_run and peer.greets_run[0].culture_id == 4
    assert peer.greets_run[0].alpha_q15 == d.affect.alpha_q15


def test_preference_and_unregistered_and_no_camera(tmp_path, perception):
    visitor = Visitor("v", "astronaut", "B-8", "Thailand", "en", "none", True)
    scene = scene_of(visitor)
    registry = registry_for(tmp_path, scene)
    peer = FirmwarePeer()
    log = InteractionLog(None)
    frames = running(LatestImage(still_frames(scene, 2000)))
    try:
        d = greet_once(peer.path, lambda link: Orchestrator(link, frames, registry, Catalogue.default(), perception,
                                                            log, Settings(), echo=lambda s: None))
        assert d.selection.culture.key == "thailand" and d.selection.gesture == P.Gesture.STILL, log.records
        assert d.selection.phrase == "Sawasdee" and peer.greets_run[-1].gesture == P.Gesture.STILL
        empty = Registry({}, None)
        d2 = greet_once(peer.path, lambda link: Orchestrator(link, frames, empty, Catalogue.default(), perception,
                                                             log, Settings(), echo=lambda s: None))
        assert not d2.registered and d2.badge_hash is not None and d2.selection.culture.id == 0
        assert d2.emotion == "unknown", "an unregistered visitor has not consented"
        t0 = time.monotonic()
        d3 = greet_once(peer.path, lambda link: Orchestrator(link, None, registry, Catalogue.default(), None,
                                                             log, Settings(), echo=lambda s: None))
        assert d3.badge_hash is None and d3.selection.culture.id == 0 and d3.outcome == "greeted"
        assert time.monotonic() - t0 < 1.0
    finally:
        frames.stop()
        peer.unplug()
    assert all("B-8" not in json.dumps(r) for r in log.records)


def test_greet_is_sent_by_the_deadline_even_when_perception_is_slow(tmp_path, perception):
    visitor = Visitor("v", "astronaut", "B-9", "France", "fr", "", True)
    scene = scene_of(visitor)
    registry = registry_for(tmp_path, scene)

    frames = running(LatestImage(still_frames(scene, 2000)))
    peer = FirmwarePeer()
    settings = Settings(emotion_images=20)
    try:
        d = greet_once(peer.path, lambda link: Orchestrator(link, frames, registry, Catalogue.default(),
                                                            SlowPerception(perception, 0.25), InteractionLog(None),
                                                            settings, echo=lambda s: None))
    finally:
        frames.stop()
        peer.unplug()
    assert d.outcome == "greeted" and d.greet_ms < settings.greet_deadline_ms + 100
    assert 1 <= d.emotion_faces < 20


def test_a_camera_that_ends_is_reported_once_and_greeting_goes_on(tmp_path):
    def broken():
        yield from ()
        raise OSError("camera unplugged")

    frames = LatestImage(broken())
    peer = FirmwarePeer()
    said = []
    log = InteractionLog(None)

    async def greet(link, orch):
        """A visitor once the camera's end has been said."""
        return await orch.greet_visitor(time.monotonic() * 1000.0)
    try:
        _, d = run_orchestrator(peer.path, lambda link: Orchestrator(link, frames, None, Catalogue.default(), None, log,
                                                                     Settings(status_poll_ms=0), echo=said.append),
                                until=lambda orch: any(r["kind"] == "camera" for r in log.records), after=greet)
    finally:
        peer.unplug()
    cams = [r for r in log.records if r["kind"] == "camera"]
    assert len(cams) == 1 and "camera unplugged" in cams[0]["reason"]
    assert d.outcome == "greeted" and d.selection.culture.id == 0


@needs_fwsim
def test_a_host_too_slow_gets_the_firmware_fallback_and_speaks_the_neutral_phrase(tmp_path):
    class TooSlow(Orchestrator):
        async def greet_visitor(self, entered_ms, distance_mm=None):
            await asyncio.sleep(1.8)  # past the firmware's 1500 ms host timeout
            return None

    scenario = tmp_path / "walk.txt"
    scenario.write_text("0 distance 3900\n100 walk 1400 800\n5000 quit\n", encoding="utf-8")
    log = InteractionLog(tmp_path / "log.jsonl")
    with Simulator("native", scenario=scenario) as sim:
        orch, st = run_orchestrator(sim.pty, lambda link: TooSlow(link, None, None, Catalogue.default(), None, log,
                                                                  Settings(venue_language="de"),
                                                                  speaker=Speaker(tmp_path / "speech"),
                                                                  echo=lambda s: None),
                                    until=lambda orch: orch.summary.fallbacks == 1 and orch.summary.spoken == 1,
                                    after=lambda link, orch: link.status())
    log.close()
    summary = orch.summary
    assert st.fallbacks == 1 and summary.fallbacks == 1
    records = read_log(tmp_path / "log.jsonl")
    started = next(r for r in records if r.get("event") == "gesture_started")
    assert started["detail"] == "nod"
    speech = next(r for r in records if r["kind"] == "speech")
    assert speech["spoken"] and speech["phrase_language"] == "de" and speech["t_ms"] >= started["t_ms"]


@needs_fwsim
def test_deadline_fits_a_shorter_host_timeout_configured_on_the_board(tmp_path, perception):
    visitor = Visitor("v", "astronaut", "B-10", "India", "hi", "", True)
    scene = scene_of(visitor)
    registry = registry_for(tmp_path, scene)

    scenario = tmp_path / "walk.txt"
    scenario.write_text("0 distance 3900\n300 walk 1400 600\n6000 quit\n", encoding="utf-8")
    frames = running(LatestImage(still_frames(scene, 2000)))
    log = InteractionLog(None)
    async def shorter(link, orch):
        """The operator shortens the board's host timeout; the orchestrator fits its deadline to it."""
        assert await link.config_set(P.ConfigKey.HOST_TIMEOUT_MS, 0, 700) == 700
        await orch.fit_deadline()
    with Simulator("native", scenario=scenario) as sim:
        orch, st = run_orchestrator(sim.pty, lambda link: Orchestrator(link, frames, registry, Catalogue.default(),
                                                                       SlowPerception(perception, 0.1), log,
                                                                       Settings(emotion_images=20), echo=lambda s: None),
                                    before=shorter, until=lambda orch: orch.summary.greeted == 1,
                                    after=lambda link, orch: link.status())
    frames.stop()
    summary = orch.summary
    assert orch.deadline_ms == 300
    assert summary.greeted == 1 and st.fallbacks == 0 and st.greetings == 1
    (d,) = summary.decisions
    assert d.greet_ms < 300 + 100 and d.selection.culture.key == "india"


def test_a_zone_entered_handled_too_late_sends_no_greet():
    from seagr.board.link import LinkEvent
    peer = FirmwarePeer()
    log = InteractionLog(None)

    async def late_then_fresh(link, orch):
        """A zone entered that waited 1.6 s in a queue, then a fresh one."""
        stale = P.Event(P.EventKind.ZONE_ENTERED, 0, P.GateState.ENGAGED, 2000, 100)
        orch.handle(LinkEvent("event", time.monotonic() * 1000.0 - 1600.0, board_event=stale))
        fresh = P.Event(P.EventKind.ZONE_ENTERED, 0, P.GateState.ENGAGED, 2000, 5000)
        orch.handle(LinkEvent("event", time.monotonic() * 1000.0, board_event=fresh))
        await orch.greeting
    try:
        run_orchestrator(peer.path, lambda link: Orchestrator(link, None, None, Catalogue.default(), None, log,
                                                              Settings(), echo=lambda s: None), after=late_then_fresh)
    finally:
        peer.unplug()
    greets = [r for r in log.records if r["kind"] == "greet"]
    assert not greets[0]["sent"] and "too late" in greets[0]["error"]
    assert greets[1]["sent"] and len(peer.greets_run) == 1
