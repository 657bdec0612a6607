"""The bow reply: BlazeFace's keypoints through the tracker, the pitch index, and BowWatcher on warped real photos (tests/bow_support.py)."""
from __future__ import annotations

import math

import pytest

from bow_support import BASELINE_S, movements, sequence, turned_photo, watch
from perception_support import astronaut_bgr, scene_640x480
from seagr.perception.faces import KEYPOINTS, BlazeFace, follow_face
from seagr.perception.replies import BOW_RISE, BowWatcher, pitch_index
from seagr.perception.tracker import VisitorTracker


@pytest.fixture(scope="module")
def tracker():
    """The real tracker (BlazeFace search and follower), no badges, no emotion model."""
    return VisitorTracker(face_probs=lambda image, box: None, badges=False)


def watched(tracker, frames):
    """BowWatcher's result for a sequence fed through the tracker, as the session feeds it."""
    watcher, seen = watch(tracker, frames)
    assert len(seen) > 0.9 * sum(t >= BASELINE_S - 1.5 for t, _ in frames)  # the face's keypoints on (nearly) every image
    return watcher


def test_blazeface_keypoints_lie_on_the_face_and_follow_a_crop():
    frame = scene_640x480(astronaut_bgr(), 0.7, 141, 20)
    face = BlazeFace(model="full").detect(frame)[0]
    assert len(face.keypoints) == len(KEYPOINTS) == 6
    (rx, ry), (lx, ly), (nx, ny), (mx, my), (erx, _), (elx, _) = face.keypoints
    assert rx < nx < lx and erx < rx and lx < elx  # right eye, nose, left eye, ears: left to right in the image
    assert max(ry, ly) < ny < my  # eyes above the nose tip above the mouth
    assert all(face.x <= x <= face.x + face.w for x in (rx, lx, nx, mx))
    followed = follow_face(BlazeFace(model="short"), frame, face)  # found in a crop, moved back into the image
    assert followed.keypoints is not None
    assert all(math.dist(a, b) < 0.1 * face.h for a, b in zip(face.keypoints[:4], followed.keypoints[:4]))
    assert face.as_dict().keys() == {"x", "y", "w", "h", "score"}  # JSON output unchanged


def test_pitch_index_ignores_size_place_and_roll():
    kps = ((100, 100), (140, 100), (120, 120), (120, 135), (85, 105), (155, 105))
    assert pitch_index(kps) == pytest.approx(20 / 35)
    scaled = tuple((3 * x + 17, 3 * y - 40) for x, y in kps)
    a = math.radians(25)
    rolled = tuple((x * math.cos(a) - y * math.sin(a), x * math.sin(a) + y * math.cos(a)) for x, y in kps)
    assert pitch_index(scaled) == pytest.approx(20 / 35) and pitch_index(rolled) == pytest.approx(20 / 35)
    assert pitch_index(((100, 100), (140, 100), (120, 120), (120, 100.5))) is None  # mouth on the eye line
    assert pitch_index(((100, 100), (140, 100))) is None


def test_the_watcher_needs_a_baseline_and_a_held_rise():
    level = ((100, 100), (140, 100), (120, 120), (120, 135))
    bowed = ((100, 100), (140, 100), (120, 120 + 35 * (BOW_RISE + 0.02)), (120, 135))
    w = BowWatcher(1.0)
    for i in range(10):
        w.add(1.0 + i / 15, bowed)
    assert w.result() is None and w.baseline is None  # no images before the window: nothing to compare with
    w = BowWatcher(1.0)
    for i in range(15):
        w.add(i / 15, level)
    for i in range(5):  # bowed for 0.27 s only: a nod
        w.add(1.0 + i / 15, bowed)
    assert w.result() is None
    for i in range(6, 20):
        w.add(1.0 + i / 15, level if i < 10 else bowed)
        assert w.result() is None or i >= 16  # 0.4 s from the first bowed image (i = 10)
    kind, confidence = w.result()
    assert kind == "bow" and 0.6 < confidence < 0.9
    again = BowWatcher(1.0)
    for _ in range(3):  # the same growing list given again and again, as a session polling the tracker gives it
        for i in range(15):
            again.add(i / 15, level)
        for i in range(3):
            again.add(1.0 + i / 15, bowed)
    assert again.result() is None  # three bowed images (0.13 s), however often they are given


def test_warped_photo_raises_the_pitch_index_through_the_detector():
    short = BlazeFace(model="short")
    full = BlazeFace(model="full")
    indices = []
    for deg in (0, 10, 20, 30):
        frame = scene_640x480(turned_photo(deg, 0), 0.7, 141, 20)
        indices.append(pitch_index(follow_face(short, frame, full.detect(frame)[0]).keypoints))
    assert indices == sorted(indices) and indices[-1] - indices[0] > 1.2 * BOW_RISE, indices  # 30 degrees: well over the threshold


@pytest.mark.parametrize("name", ["still", "turn 35 deg right and back", "nod 15 deg", "nod twice 15 deg",
                                  "bow 20 deg", "bow 30 deg"])
def test_bows_are_seen_and_still_turning_and_nodding_heads_are_not(tracker, name):
    movement = next(m for m in movements() if m.name == name)
    watcher = watched(tracker, sequence(movement, 0.7, seed=3))
    assert watcher.baseline is not None
    if movement.bow:
        assert watcher.result() is not None and watcher.result()[0] == "bow" and watcher.result()[1] >= 0.6
    else:
        assert watcher.result() is None
