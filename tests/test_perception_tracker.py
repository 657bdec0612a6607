"""The visitor tracker on real photos (scikit-image) with independently encoded badges (segno, libzint): badges belong to their wearer, the sonar picks the visitor, emotion only after consent."""
from __future__ import annotations

import asyncio
import json
import time

import cv2
import numpy as np
import pytest
from fwpeer import FirmwarePeer
from orchestration import run_orchestrator
from perception_support import astronaut_bgr, camera_bgr, code_modules, render_code, scene_640x480

from seagr.greeting.culture import Catalogue
from seagr.greeting.registry import Registry
from seagr.perception import Box, VisitorTracker, body_region, expected_face_px, on_body, track_detector
from seagr import records as R
from seagr.records.log import InteractionLog
from seagr.records.terminal import TerminalLines
from seagr.session.camera import LatestImage
from seagr.session.orchestrator import Orchestrator
from seagr.session.perceiver import Perception
from seagr.session.settings import Settings

CONSENTING, DECLINING = "SEAGR-0042", "SEAGR-0107"


def with_badge(frame: np.ndarray, text: str, centre: tuple[int, int], code_px: int, fmt: str = "QRCode") -> np.ndarray:
    """The frame with a badge (the code on its white quiet zone) pasted centred at centre."""
    card = render_code(code_modules(fmt, text), code_px)
    h, w = card.shape
    x0, y0 = centre[0] - w // 2, centre[1] - h // 2
    out = frame.copy()
    out[y0:y0 + h, x0:x0 + w] = card[:, :, None]
    return out


def counter_scene() -> np.ndarray:
    """A badge-less visitor (the astronaut, face about 63 px) and a consenting attendee's badge lying
    on the counter about 300 px from her face."""
    frame = scene_640x480(astronaut_bgr(), 0.6, 0, 20)
    return with_badge(frame, CONSENTING, (430, 330), 64)


def two_people() -> np.ndarray:
    """The astronaut (nearer, face about 73 px) with the consenting badge on her chest, and the
    cameraman (farther, face about 55 px) with the declining one on his."""
    frame = scene_640x480(astronaut_bgr(), 0.7, 0, 10)
    small = cv2.resize(camera_bgr(), None, fx=0.8, fy=0.8, interpolation=cv2.INTER_AREA)
    frame[100:480, 300:640] = small[:380, :340]
    frame = with_badge(frame, CONSENTING, (175, 250), 70)
    return with_badge(frame, DECLINING, (500, 350), 60)


def held_up() -> np.ndarray:
    """The astronaut holding her badge up beside her face."""
    frame = scene_640x480(astronaut_bgr(), 0.6, 100, 40)
    return with_badge(frame, CONSENTING, (312, 118), 58)


def feed(tracker: VisitorTracker, frame: np.ndarray, n: int = 15, t0: float = 100.0) -> float:
    """n frames at 15 fps of simulated time; the time after the last."""
    t = t0
    for _ in range(n):
        tracker.update(frame, now_s=t)
        t += 1 / 15
    return t - 1 / 15


@pytest.fixture(scope="module")
def perception():
    """The real perception stack, loaded once."""
    return Perception("blazeface")


def tracker_for(perception, consent: dict[str | None, bool]):
    """A tracker on the real detector, reader and model; consent from a table (face analyses counted)."""
    return VisitorTracker(lambda badge_id: consent.get(badge_id, False), detector=perception.track_detector(),
                          reader=perception.badges, face_probs=perception.face_probs)


def test_body_region_is_proportional_to_the_face():
    face = Box(100, 50, 40, 40)
    region = body_region(face)
    assert (region.x, region.y, region.w, region.h) == (60, 50, 120, 180)
    big = body_region(Box(100, 50, 80, 80))
    assert big.w == 2 * region.w and big.h == 2 * region.h
    assert on_body(Box(110, 150, 30, 30), face)          # on the chest
    assert on_body(Box(150, 55, 25, 25), face)           # held up beside the face
    assert not on_body(Box(250, 150, 30, 30), face)      # beside the person
    assert not on_body(Box(110, 240, 30, 30), face)      # below the waist: the counter
    assert not on_body(Box(100, 120, 100, 100), face)    # far too large: nearer the camera than the wearer


def test_a_badge_on_the_counter_gives_a_badgeless_visitor_nothing(perception):
    tracker = tracker_for(perception, {CONSENTING: True})
    t = feed(tracker, counter_scene())
    state = tracker.visitor(1580, now_s=t)
    assert state.box is not None and state.faces == 1
    assert state.badge_id is None and not state.consent and state.emotion == "unknown"
    assert state.off_body.get(CONSENTING, 0) >= 10, "the code was read, and kept off the visitor"
    assert tracker.face_analyses == 0, "no face analysis for a visitor without a badge"


def test_two_people_each_get_their_own_badge_and_the_sonar_picks_the_visitor(perception):
    tracker = tracker_for(perception, {CONSENTING: True, DECLINING: False})
    frame = two_people()
    t = feed(tracker, frame)
    assert len(tracker.tracks) == 2
    by_size = sorted(tracker.tracks, key=lambda tr: -tr.box.h)
    assert [tr.badge_id for tr in by_size] == [CONSENTING, DECLINING]
    near_mm = 554.26 * 0.18 / by_size[0].box.h * 1000
    far_mm = 554.26 * 0.18 / by_size[1].box.h * 1000
    near, far = tracker.visitor(near_mm, now_s=t), tracker.visitor(far_mm, now_s=t)
    assert near.badge_id == CONSENTING and near.consent and near.emotion_images > 0
    assert near.emotion == "relaxed", "the astronaut smiles"
    assert near.others == (DECLINING,)
    assert far.badge_id == DECLINING and not far.consent and far.emotion == "unknown" and far.probs is None
    assert far.box.centre[0] > near.box.centre[0]
    assert tracker.visitor(5000, now_s=t).box is None, "nobody in view is 5 m away"


def test_a_badge_held_up_beside_the_face_counts(perception):
    tracker = tracker_for(perception, {CONSENTING: True})
    t = feed(tracker, held_up())
    state = tracker.visitor(None, now_s=t)
    assert state.badge_id == CONSENTING and state.consent and state.emotion_images > 0
    assert not state.off_body


def test_emotion_starts_only_once_the_badge_gives_consent(perception):
    asked = []

    def consent(badge_id):
        asked.append(badge_id)
        return badge_id == CONSENTING

    tracker = VisitorTracker(consent, detector=perception.track_detector(), reader=perception.badges,
                             face_probs=perception.face_probs)
    plain = scene_640x480(astronaut_bgr(), 0.6, 100, 40)
    t = feed(tracker, plain, n=8)
    assert tracker.face_analyses == 0 and asked == [None]
    feed(tracker, held_up(), n=1, t0=t + 1 / 15)
    assert tracker.face_analyses == 0, "one frame is not yet a vote"
    t = feed(tracker, held_up(), n=6, t0=t + 2 / 15)
    assert asked == [None, CONSENTING]
    assert tracker.face_analyses == 6, "analysed from the second frame with the badge (its second vote) on"
    assert tracker.visitor(None, now_s=t).emotion_images == tracker.face_analyses


def test_tracks_are_dropped_when_the_face_is_gone(perception):
    tracker = tracker_for(perception, {})
    t = feed(tracker, held_up(), n=3)
    assert len(tracker.tracks) == 1
    empty = np.full((480, 640, 3), 128, np.uint8)
    feed(tracker, empty, n=2, t0=t + 1.0)
    assert tracker.tracks == [] and tracker.visitor(None, now_s=t + 1.2).box is None


def test_distance_picks_between_two_real_faces():
    from seagr.perception import FaceDetector, pick_by_distance
    frame = two_people()
    faces = FaceDetector("blazeface", model="far", num_threads=1).detect(frame)
    assert len(faces) == 2
    near, far = sorted(faces, key=lambda b: -b.h)
    for box in (near, far):
        d_m = 554.26 * 0.18 / box.h
        assert abs(expected_face_px(d_m, 640) - box.h) < 1
        assert pick_by_distance(faces, frame.shape, d_m * 1000) is box
    # Faces of the same size tie on size and the more central one wins.
    left, right = Box(100, 200, 60, 60), Box(330, 200, 60, 60)
    assert pick_by_distance([left, right], (480, 640, 3), 1660) is right
    assert pick_by_distance([left, right], (480, 640, 3), None) is right


# ---- the orchestrator decides from the tracker at zone entry

def registry(tmp_path) -> Registry:
    """The two badges: the consenting one Japanese, the declining one German."""
    path = tmp_path / "attendees.csv"
    path.write_text("badge_id,name,nationality,preferred_language,greeting_preference,face_analysis_consent\n"
                    f"{CONSENTING},A,Japan,ja,,yes\n{DECLINING},B,DEU,de,,no\n", encoding="utf-8")
    return Registry.load(path)


def still(frame: np.ndarray):
    """A camera showing one frame, 15 frames a second."""
    while True:
        yield frame
        time.sleep(1 / 15)


async def watched(orch, frames: int = 25, at_least_s: float = 1.2) -> None:
    """Until the tracker has analysed `frames` frames and at least at_least_s have passed (people
    approaching for about a second; counted in frames too, so a loaded machine gets as many)."""
    t0 = time.monotonic()
    while orch.tracker.images < frames or time.monotonic() - t0 < at_least_s:
        assert time.monotonic() - t0 < 30.0, "the tracker is not being fed"
        await asyncio.sleep(0.05)


def decide(perception, tmp_path, frame, distances_mm):
    """An orchestrator watching frame for about a second (people approaching), then a zone entered per distance."""
    frames = LatestImage(still(frame))
    peer = FirmwarePeer()
    log = InteractionLog(None)
    reg = registry(tmp_path)

    async def visitors(link, orch):
        """People approach for a second, then one zone entered per distance."""
        await watched(orch)
        return [await orch.greet_visitor(time.monotonic() * 1000.0, d) for d in distances_mm]
    try:
        _, decisions = run_orchestrator(peer.path, lambda link: Orchestrator(link, frames, reg, Catalogue.default(),
                                                                             perception, log, Settings(),
                                                                             echo=lambda s: None), after=visitors)
    finally:
        frames.stop()
        peer.unplug()
    return decisions, list(log.records)


def test_orchestrator_counter_badge_gives_the_neutral_greeting(perception, tmp_path):
    (d,), records = decide(perception, tmp_path, counter_scene(), [1580])
    assert d.badge_hash is None and not d.consent and d.emotion == "unknown" and d.emotion_faces == 0
    assert d.selection.culture.id == 0 and d.outcome == "greeted"
    badge = next(r for r in records if r["kind"] == "badge")
    assert len(badge["not_on_visitor"]) == 1, "the counter badge is logged as not on the visitor"
    why = badge["not_on_visitor_why"][badge["not_on_visitor"][0]]
    assert "face widths beside the nearest face" in why and "within 1.5" in why, why
    lines = TerminalLines(lambda s: None).lines(R.BadgeRead(**{k: badge[k] for k in ("badge", "votes", "not_on_visitor",
                                                                                    "not_on_visitor_why")}))
    assert any(why in line for line in lines), lines
    assert CONSENTING not in json.dumps(records)
    assert d.greet_ms < 100, "decided before the visitor stopped"


def test_a_badge_whose_wearer_does_not_fit_the_sonars_distance_says_why(perception, tmp_path):
    """At 5 m a face is about 20 px tall at --camera-fov 60: neither face (73, 55 px) is the visitor, and the
    record says so with the numbers and how to calibrate the field of view."""
    (d,), records = decide(perception, tmp_path, two_people(), [5000])
    assert d.badge_hash is None and d.selection.culture.id == 0
    badge = next(r for r in records if r["kind"] == "badge")
    assert len(badge["not_on_visitor"]) == 2, badge
    for why in badge["not_on_visitor_why"].values():
        assert "a face at the sonar's 5000 mm is about 20 px tall at --camera-fov 60" in why, why
        assert "x off" in why and "scan --calibrate-fov" in why, why


def test_orchestrator_two_people_each_greeted_by_their_own_badge(perception, tmp_path):
    frame = two_people()
    faces = sorted(perception.track_detector().detect(frame), key=lambda b: -b.h)
    near_mm, far_mm = (554.26 * 0.18 / b.h * 1000 for b in faces)
    (near, far), _ = decide(perception, tmp_path, frame, [near_mm, far_mm])
    assert near.selection.culture.key == "japan" and near.consent and near.emotion == "relaxed"
    assert far.selection.culture.key == "germany" and not far.consent and far.emotion == "unknown"
    assert near.greet_ms < 100 and far.greet_ms < 100


def test_greeting_goes_on_neutral_while_the_camera_is_away_and_uses_it_again_once_back(perception, tmp_path):
    from seagr.perception.sources import ReopeningSource
    video = tmp_path / "camera.avi"
    writer = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"MJPG"), 15, (640, 480))
    for _ in range(20):
        writer.write(held_up())
    writer.release()
    away = tmp_path / "unplugged.avi"
    messages: list[str] = []
    # A capture on a real file stands in for the camera: it "goes away" at the file's end while
    # the file is moved aside, and comes back when the file is restored.
    source = ReopeningSource(lambda: cv2.VideoCapture(str(video)), "camera test", backoff_s=(0.1, 0.2),
                             notify=messages.append)
    frames = LatestImage(source, pace_fps=15)
    peer = FirmwarePeer()

    async def away_and_back(link, orch):
        """Greeting while the camera is away, then once it is back."""
        video.rename(away)  # the open capture still plays the file; reopening it will fail
        t0 = time.monotonic()
        while not messages:  # the file has ended and reopening it fails
            assert time.monotonic() - t0 < 20.0
            await asyncio.sleep(0.05)
        await asyncio.sleep(1.0)  # the tracker's last frame is stale
        assert "no images" in messages[0]
        t0 = time.monotonic()
        gone = await orch.greet_visitor(time.monotonic() * 1000.0)
        assert time.monotonic() - t0 < 0.5, "no waiting for a camera that is away"
        assert gone.outcome == "greeted" and gone.badge_hash is None and gone.selection.culture.id == 0
        away.rename(video)
        t0 = time.monotonic()
        while orch.tracker.visitor(None).badge_id is None:
            assert time.monotonic() - t0 < 20.0, "the badge is read again once the camera is back"
            await asyncio.sleep(0.05)
        assert source.reopened >= 1 and any("reopened" in m for m in messages)
        back = await orch.greet_visitor(time.monotonic() * 1000.0)
        assert back.selection.culture.key == "japan" and back.consent
    try:
        run_orchestrator(peer.path, lambda link: Orchestrator(link, frames, registry(tmp_path), Catalogue.default(),
                                                              perception, InteractionLog(None), Settings(),
                                                              echo=lambda s: None), after=away_and_back)
    finally:
        frames.stop()
        peer.unplug()


def test_fers_own_framing_is_fers_box_to_the_pixel():
    from perception_support import expression_frames

    from seagr.perception import FaceDetector
    from seagr.perception.faces import HaarFraming, box_iou
    cascade = cv2.CascadeClassifier(cv2.data.haarcascades + "haarcascade_frontalface_default.xml")
    detector = FaceDetector("blazeface", model="far", num_threads=1)
    framing = HaarFraming()
    checked = exact = 0
    for _, frame in expression_frames():
        gray = cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY)
        # fer's own call (fer/fer.py find_faces): the whole frame, scaleFactor 1.1, minNeighbors 5, 50 px
        theirs = [Box(*(int(v) for v in r)) for r in np.asarray(
            cascade.detectMultiScale(gray, scaleFactor=1.1, minNeighbors=5, flags=cv2.CASCADE_SCALE_IMAGE,
                                     minSize=(50, 50))).reshape(-1, 4)]
        for b in detector.detect(frame):
            match = [t for t in theirs if box_iou(t, b) > 0.3]
            if not match:
                continue
            found = framing.frame(gray, b)
            checked += 1
            if found is None:
                continue  # BlazeFace's box too far off fer's for the windows searched: the tracker keeps fer_framing's
            assert box_iou(found, match[0]) > 0.8, (found, match[0])
            exact += (found.x, found.y, found.w, found.h) == (match[0].x, match[0].y, match[0].w, match[0].h)
            again = framing.frame(gray, b, predicted=found)
            assert again is not None and box_iou(again, found) > 0.9, "a prediction from an earlier lookup finds it too"
    assert checked >= 20
    assert exact >= 0.9 * checked, f"fer's box to the pixel on {exact} of {checked} faces"


def searches_counted(perception):
    """A tracker (badges off) whose real detector counts its searches: (tracker, detector, calls)."""
    calls = []
    detector = perception.track_detector()
    counted = type("Counted", (), {"detect": lambda self, f: calls.append(1) or detector.detect(f)})()
    return VisitorTracker(lambda badge_id: False, detector=counted, badges=False), counted, calls


def test_tracks_are_followed_in_their_crop_and_the_whole_frame_searched_every_sixth_frame(perception):
    tracker, counted, calls = searches_counted(perception)
    t = feed(tracker, scene_640x480(astronaut_bgr(), 0.6, 100, 40), n=13)
    assert len(tracker.tracks) == 1 and tracker.tracks[0].images == 13, "followed on every image"
    assert len(calls) == 3, "searched on frames 0, 6 and 12 only"
    both = two_people()
    for k in range(6):
        tracker.update(both, now_s=t + (k + 1) / 15)
    assert len(tracker.tracks) >= 2, "a newcomer is found within six frames"
    calls.clear()
    plain = VisitorTracker(lambda badge_id: False, detector=counted, badges=False, follow=False)
    feed(plain, both, n=5)
    assert len(calls) == 5 and len(plain.tracks) == 2


def test_a_busy_tracker_sheds_its_work_in_order_and_still_reads_the_visitors_badge(perception):
    """docs/PERCEPTION.md, "A busy machine": above each of BUSY_MS one more kind of work is shed (preview, far-face
    crop, emotion refresh); the badge is read and voted on as on an idle machine."""
    from seagr.perception.tracker import BUSY_MS, SHED_ORDER
    tracker = tracker_for(perception, {CONSENTING: True})
    for level, ms in enumerate((0.0, *BUSY_MS)):
        tracker.update_ms = ms + 1.0
        assert [tracker.sheds(w) for w in SHED_ORDER] == [i < level for i in range(len(SHED_ORDER))], ms
    frame, t = held_up(), 100.0
    for _ in range(25):
        tracker.update_ms = 1000.0  # a machine so busy that everything that may be shed is
        tracker.update(frame, now_s=t)
        t += 1 / 15
    state = tracker.visitor(None, now_s=t - 1 / 15)
    assert state.badge_id == CONSENTING and state.consent and state.votes >= 15, state
    assert tracker.shed_counts["far_faces"] >= 1 and tracker.shed_counts["emotion_refresh"] >= 10, tracker.shed_counts
    assert tracker.emotion_window <= tracker.face_analyses <= 25 - tracker.shed_counts["emotion_refresh"], \
        "the emotion window is filled first; then a smoothed face is analysed every 4th image"
    idle = tracker_for(perception, {CONSENTING: True})
    feed(idle, frame, n=25)
    assert not idle.shed_counts and idle.face_analyses > tracker.face_analyses


@pytest.mark.parametrize("happy, lookups", [(0.52, 12), (0.7, 3), (0.95, 2)])
def test_fers_framing_is_looked_up_on_every_analysis_only_while_the_emotion_is_borderline(perception, happy, lookups):
    from seagr.perception.emotion import EMOTIONS
    probs = np.full(len(EMOTIONS), (1.0 - happy) / (len(EMOTIONS) - 1), np.float32)
    probs[EMOTIONS.index("happy")] = happy  # relaxed gathers `happy`: 0.02 from the threshold, 0.2, 0.45
    tracker = VisitorTracker(lambda badge_id: True, detector=perception.track_detector(), badges=False,
                             face_probs=lambda frame, box: probs, shed=False)  # every analysis, however busy
    looked = []
    real = tracker._haar_framing.frame
    tracker._haar_framing.frame = lambda *a: looked.append(1) or real(*a)
    feed(tracker, scene_640x480(astronaut_bgr(), 0.6, 100, 40), n=12)
    assert tracker.face_analyses == 12
    assert len(looked) == lookups, "every analysis while borderline, every 5th, every 9th while clear"


def test_a_face_lost_in_its_crop_makes_the_tracker_search_at_once(perception):
    tracker, _, calls = searches_counted(perception)
    t = feed(tracker, scene_640x480(astronaut_bgr(), 0.6, 0, 20), n=2)
    calls.clear()
    moved = scene_640x480(astronaut_bgr(), 0.6, 330, 20)  # she stepped aside by more than her crop
    tracker.update(moved, now_s=t + 1 / 15)
    assert len(calls) == 1, "the crop lost her: the detector searches on this frame, not at the next scheduled search"
    tracker.update(moved, now_s=t + 2 / 15)
    assert len(calls) == 2, "and on the next (the centred crop, then the whole frame): her old track is still live"
    assert any(tr.box.x > 330 and tr.last_s == t + 2 / 15 for tr in tracker.tracks)


def test_far_faces_are_found_in_the_centred_crop():
    from seagr.perception import FaceDetector
    far = FaceDetector("blazeface", model="far", num_threads=1)
    whole = FaceDetector("blazeface", model="full", num_threads=1)
    for scale in (0.3, 0.25):  # faces of about 28 and 24 px: 3.5 m and more with a 60 degree camera
        frame = scene_640x480(astronaut_bgr(), scale, int(320 - 224 * scale), int(240 - 113 * scale))
        assert whole.detect(frame) == []
        (face,) = far.detect(frame)
        assert abs(face.centre[0] - 320) < 10 and abs(face.centre[1] - 240) < 10 and 18 <= face.h <= 36
    # Alternating (as the tracker searches, on its threads): the whole frame, then the crop.
    alternating = track_detector(num_threads=1)
    frame = scene_640x480(astronaut_bgr(), 0.3, int(320 - 224 * 0.3), int(240 - 113 * 0.3))
    assert [len(alternating.detect(frame)) for _ in range(4)] == [0, 1, 0, 1]
