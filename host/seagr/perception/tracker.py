"""VisitorTracker: faces followed over images while people approach, each with its own badge vote, consent and emotion.

Fed every camera image (update), it keeps one Track per face in view. Per image:
  1. faces: each live track is followed by the short-range BlazeFace model in a crop around its
     last box (faces.follow_face, about a third of a whole-image search); the detector (BlazeFaceFar
     by default, alternating: the whole image on one search, a centred crop where faces down to
     about 18 px are found on the next) searches for newcomers every _SEARCH_EVERY-th image, and at
     once when a track was not found in its crop; a track outlives the images it is not found in.
     Both models run on TRACK_THREADS threads (fer's own pipeline uses OpenCV's threads too).
     Faces go to tracks by greedy matching on overlap and size (a face that moved less than its own
     width and kept its size within a factor 1.5 is the same person);
  2. badges: one zxing-cpp pass over the whole image (cheap), then retries (upscaled, rectified)
     only inside the body region of tracks whose badge is not yet decided, within retry_budget_ms
     per image; each code is given to the track on whose body it lies (badges.on_body; nearest
     face when several), a code on nobody's body is counted as "not on the visitor";
  3. consent: when a track's badge vote has a winner, consent(badge_id) says whether its face may
     be analysed (the operator's policy and the attendee's record); consent(None) answers for a
     face without a badge (True only under a signage policy);
  4. emotion: only for tracks with consent, fer's model on the face framed as fer frames it
     (fer's own Haar box, faces.HaarFraming, looked up near the face every 5th analysis, every 9th
     while the emotion is clear, on every analysis while it is borderline, and kept relative to
     the tracked box in between; faces.fer_framing's fixed mapping until found), smoothed per
     track; a track's smoothing starts when its consent is given and is cleared whenever its
     badge (and so its consent) changes.
A busy machine (the smoothed wall time of update() above BUSY_MS) sheds work in SHED_ORDER: the console's
preview (sheds("preview") is its signal), the far-face crop while a face is followed, the emotion refresh of a
face already smoothed; never the badge votes, whose retries are budgeted in this thread's CPU time.
A track not seen for lost_after_s is dropped. visitor(distance_mm) is the decision at zone entry:
the track whose face size fits the sonar's distance (faces.pick_by_distance), with its badge,
consent, emotion and age. keypoints_since(track_id, since_s) gives a track's face keypoints on each image it was
found in (the last KEYPOINTS_KEPT), for the gesture replies (perception/replies.py). Images are never kept: only
boxes, keypoints, badge ids and probabilities.
"""
from __future__ import annotations

import math
import threading
import time
from collections import Counter, deque
from dataclasses import dataclass, field
from typing import Callable

import cv2
import numpy as np

from .badges import Badge, BadgeReader, BadgeVote, body_region, off_body_reason, on_body
from .emotion import DEFAULT_THRESHOLD, EmotionModel, EmotionSmoother, category_masses
from .faces import (
    DEFAULT_FOV_DEG,
    BlazeFace,
    BlazeFaceFar,
    Box,
    FaceDetector,
    HaarFraming,
    apply_relative,
    fer_framing,
    follow_face,
    expected_face_px,
    pick_by_distance,
    relative_to,
    size_misfit,
)

__all__ = ["BUSY_MS", "KEYPOINTS_KEPT", "SHED_ORDER", "TRACK_THREADS", "Track", "VisitorState", "VisitorTracker",
           "track_detector"]

TRACK_THREADS = 2        # LiteRT threads of the tracker's two BlazeFace models (the image's work is theirs, mostly)

_MATCH_MAX_SHIFT = 1.0   # a face moved by at most this many face widths between images...
_MATCH_MAX_SCALE = 1.5   # ...and changed its size by at most this factor is the same track
_SEARCH_EVERY = 6        # the detector looks for newcomers every 6th image (0.4 s at 15 fps); tracks are followed on every image
_DECIDED_VOTES = 3       # a badge seen in this many images is settled: re-read only every _REREAD_EVERY images
_REREAD_EVERY = 5
_REFRAME_EVERY = 5       # fer's own (Haar) framing of a consenting face is looked up again every 5th analysis,
_REFRAME_CLEAR = 9       # only every 9th while its emotion is clear (the winning coarse category's share
_CLEAR_MARGIN = 0.3      # is this far from the threshold: a few pixels of framing hardly change it),
_BORDERLINE_MARGIN = 0.05  # and on every analysis while it is this close (where fer's exact crop decides)
_OFF_BODY_KEPT = 16      # badge ids seen on nobody's body, the most recent kept (memory stays flat)
_OFF_BODY_RECENT_S = 2.0  # and reported with a visitor when seen this recently
KEYPOINTS_KEPT = 150     # a track's face keypoints on its last 150 images (10 s at 15 fps): a reply window and its baseline
# A busy machine (docs/PERCEPTION.md, "A busy machine"): the tracker's smoothed wall time per image says how busy it
# is; above each of BUSY_MS it sheds one more kind of work, in SHED_ORDER. Badge votes are never shed, and the
# badge retries' budget is the thread's CPU time, so other processes taking the cores do not starve them.
SHED_ORDER = ("preview", "far_faces", "emotion_refresh")
BUSY_MS = (33.0, 50.0, 67.0)  # half, three quarters and all of a 15 fps camera's 67 ms between images
_BUSY_SMOOTHING = 0.25    # weight of the newest image's time in the smoothed one
_BUSY_REFRESH_EVERY = 4   # while emotion refresh is shed, a face whose emotion is smoothed is analysed every 4th image


def track_detector(num_threads: int = TRACK_THREADS) -> BlazeFaceFar:
    """The tracker's searcher: full-range BlazeFace over the whole image and the centred crop the sonar looks at, in turn."""
    return FaceDetector("blazeface", model="far", num_threads=num_threads, alternate=True)


def _continuation(b: Box, last: Box) -> float | None:
    """How far b is from last (shift in face widths + |ln size ratio|), or None when too far for the same face."""
    shift = math.hypot(b.centre[0] - last.centre[0], b.centre[1] - last.centre[1]) / max(last.w, 1)
    scale = max(b.h, 1) / max(last.h, 1)
    if shift <= _MATCH_MAX_SHIFT and 1 / _MATCH_MAX_SCALE <= scale <= _MATCH_MAX_SCALE:
        return shift + abs(math.log(scale))
    return None


def _same_face(a: Box, b: Box) -> bool:
    """Two boxes of one face: centres closer than half the larger box's width."""
    return math.hypot(a.centre[0] - b.centre[0], a.centre[1] - b.centre[1]) < 0.5 * max(a.w, b.w, 1)


@dataclass
class Track:
    """One face followed over images, with what is known about its wearer."""

    id: int
    box: Box
    first_s: float
    last_s: float
    images: int = 1
    vote: BadgeVote = field(default_factory=lambda: BadgeVote(15))
    badge_id: str | None = None
    consent: bool = False
    consent_asked: bool = False
    smoother: EmotionSmoother = field(default_factory=EmotionSmoother)
    emotion_images: int = 0  # images analysed since consent (the smoother keeps the last window)
    retry_cursor: int = 0  # the badge retry this track's body region starts with on the next image
    fer_rel: tuple[float, float, float] | None = None  # fer's Haar box relative to this face's box, when found
    margin: float = 0.0  # how far the last analysis's winning coarse share was from the threshold
    keypoints: deque = field(default_factory=lambda: deque(maxlen=KEYPOINTS_KEPT))  # (t_s, BlazeFace keypoints)

    def age_s(self, now_s: float) -> float:
        """How long this face has been followed."""
        return now_s - self.first_s


@dataclass(frozen=True)
class VisitorState:
    """The tracker's view of the visitor at one moment (what greet_visitor decides from)."""

    box: Box | None
    track_id: int | None
    age_s: float
    badge_id: str | None
    votes: int
    consent: bool
    emotion: str
    emotion_images: int
    probs: np.ndarray | None
    faces: int  # faces in view
    off_body: dict[str, int]  # badge id -> images it was seen on nobody's body (in the last 2 s)
    others: tuple[str, ...]  # badge ids worn by the other faces in view
    pending_votes: int  # votes of the leading badge id while none has won yet (a badge being read)
    images_s: float  # how long the tracker has been fed images without a gap
    fresh: bool  # whether the last image is recent (a camera that went away is not)
    why_not: dict[str, str] = field(default_factory=dict)  # badge id in off_body or others -> why it is not the visitor's


class VisitorTracker:
    """Faces, badges, consent and emotion tracked over every image; see the module docstring."""

    def __init__(self, consent: Callable[[str | None], bool] | None = None, detector=None,
                 reader: BadgeReader | None = None, model: EmotionModel | None = None,
                 face_probs: Callable[[np.ndarray, Box], np.ndarray | None] | None = None,
                 framing: str = "fer", badges: bool = True, follow: bool = True,
                 fov_deg: float = DEFAULT_FOV_DEG, retry_budget_ms: float = 4.0, min_votes: int = 2,
                 emotion_window: int = 8, threshold: float = DEFAULT_THRESHOLD, lost_after_s: float = 0.7,
                 clock: Callable[[], float] = time.monotonic, shed: bool = True) -> None:
        self.consent_for = consent or (lambda badge_id: False)
        self.detector = detector if detector is not None else track_detector()
        self._follower = BlazeFace(model="short", num_threads=TRACK_THREADS) if follow else None  # False: the detector on every image
        self.reader = reader if reader is not None else BadgeReader()
        self._region_reader = BadgeReader(pattern=self.reader.pattern, formats=self.reader.formats,
                                          retries=True, retry_budget_ms=retry_budget_ms, clock=time.thread_time)
        self._whole_reader = BadgeReader(pattern=self.reader.pattern, formats=self.reader.formats, retries=False)
        if face_probs is None:
            face_probs = (model if model is not None else EmotionModel()).predict
        if framing not in ("fer", "none"):
            raise ValueError(f"framing must be 'fer' or 'none', got {framing!r}")
        self.face_probs = face_probs  # (image, box framed for the model) -> probabilities
        self.framing = framing
        self.badges = badges  # False: faces and emotion only (a signage policy's consent(None), benches)
        self._haar_framing = HaarFraming() if framing == "fer" else None
        self.fov_deg = fov_deg
        self.retry_budget_ms = retry_budget_ms
        self.min_votes = min_votes
        self.emotion_window = emotion_window
        self.threshold = threshold
        self.lost_after_s = lost_after_s
        self.clock = clock
        self.tracks: list[Track] = []
        self.off_body: dict[str, tuple[int, float, str]] = {}  # badge id -> (images, last seen, why) on nobody's body
        self.images = 0
        self._next_id = 1
        self._shape: tuple[int, ...] = (480, 640, 3)
        self._fed_since_s: float | None = None
        self._last_image_s: float | None = None
        self._lock = threading.Lock()  # the tracks, read by the session's loop while this thread analyses
        self.face_analyses = 0  # emotion model runs, all tracks (for tests and the bench)
        self.badge_boxes: list[tuple[Box, bool]] = []  # the last image's codes: (box, on somebody's body), for the preview
        self.shed = shed  # False: never shed work however busy (benches measuring all of it)
        self.update_ms = 0.0  # the smoothed wall time of update(): how busy the machine is (BUSY_MS)
        self.shed_counts: Counter[str] = Counter()  # work shed because of it, by SHED_ORDER's names
        self._warm_up()

    def _warm_up(self) -> None:
        """Run the follower and fer's framing once, so that the first visitor is not the slow one (the emotion
        model is not run here: face_probs runs only on a consenting face; perceiver.Perception warms it)."""
        blank = np.zeros((480, 640, 3), np.uint8)
        if self._follower is not None:
            self._follower.detect(blank[:200, :200])
        if self._haar_framing is not None:
            self._haar_framing.frame(blank[:, :, 0], Box(270, 190, 100, 100, 1.0))

    @property
    def load_level(self) -> int:
        """How many of SHED_ORDER's kinds of work are being shed now (0: none)."""
        return sum(self.update_ms > limit for limit in BUSY_MS) if self.shed else 0

    def sheds(self, work: str) -> bool:
        """Whether this kind of work (one of SHED_ORDER: "preview" is the console's) is being shed now."""
        return SHED_ORDER.index(work) < self.load_level

    # --- feeding ------------------------------------------------------------------------------

    def update(self, image: np.ndarray, now_s: float | None = None) -> None:
        """Analyse one image: faces to tracks, badges to the bodies they are on, consent, emotion."""
        now_s = self.clock() if now_s is None else now_s
        started = time.perf_counter()
        boxes = self._faces(image, now_s)
        with self._lock:
            if self._last_image_s is None or now_s - self._last_image_s > self.lost_after_s:
                self._fed_since_s = now_s
            self._last_image_s = now_s
            self._shape = image.shape
            self.images += 1
            self._match(boxes, now_s)
            tracks = list(self.tracks)
        badges = self._read_badges(image, tracks) if self.badges else []
        with self._lock:
            self._assign(badges, tracks)
            self.badge_boxes = [(b.box, any(on_body(b.box, t.box) for t in tracks)) for b in badges]
            for t in tracks:
                self._settle_consent(t)
        for t in tracks:
            if t.consent and t.last_s == now_s:
                if t.smoother.count >= self.emotion_window and t.images % _BUSY_REFRESH_EVERY and \
                        self.sheds("emotion_refresh"):
                    self.shed_counts["emotion_refresh"] += 1
                    continue
                probs = self.face_probs(image, self._framed(image, t))
                self.face_analyses += 1
                if probs is not None:  # a face the model skipped keeps its last margin
                    t.margin = abs(max(category_masses(probs).values()) - self.threshold)
                with self._lock:
                    if t.consent:
                        t.smoother.add(probs)
                        t.emotion_images += probs is not None
        took_ms = (time.perf_counter() - started) * 1e3
        self.update_ms += _BUSY_SMOOTHING * (took_ms - self.update_ms)

    def _faces(self, image: np.ndarray, now_s: float) -> list[Box]:
        """This image's faces: each live track followed in its crop, plus the detector's search when due
        (every _SEARCH_EVERY-th image, or now when a track was not found); a face found twice counts once."""
        with self._lock:
            live = [t.box for t in self.tracks if now_s - t.last_s <= self.lost_after_s]
        if self._follower is None:
            return self.detector.detect(image)
        boxes: list[Box] = []
        lost = False
        for last in live:
            found = follow_face(self._follower, image, last)
            if found is None or any(_same_face(found, b) for b in boxes) or _continuation(found, last) is None:
                lost = True  # not found, or found as another track's face or too far off to be matched
            else:
                boxes.append(found)
        if lost or not live or self.images % _SEARCH_EVERY == 0:
            # While a face is followed, a busy tracker sheds the far-face crop (newcomers far away wait).
            shed_far = bool(live) and isinstance(self.detector, BlazeFaceFar) and self.sheds("far_faces")
            if shed_far and self.detector.crop_turn_next():
                self.shed_counts["far_faces"] += 1
            for b in self.detector.detect(image, far=False) if shed_far else self.detector.detect(image):
                if not any(_same_face(b, f) for f in boxes):
                    # A new (or found again) face takes the follower's box too: a track's boxes keep one
                    # model's shape (the full-range model frames faces slightly higher and larger).
                    boxes.append(follow_face(self._follower, image, b) or b)
        return boxes

    def _framed(self, image: np.ndarray, t: Track) -> Box:
        """The track's face box framed as fer frames faces for its model.

        framing "fer": fer's own Haar box (HaarFraming) is looked up for the track's first analysis
        and every _REFRAME_EVERY-th (every _REFRAME_CLEAR-th while the last analysis was clear, on
        every one while it was borderline), and kept relative to the tracked box in between; until
        one is found, fer_framing's fixed mapping. "none": the box as it is (a Haar detector's own).
        """
        if self._haar_framing is None:
            return t.box
        every = (_REFRAME_EVERY if t.fer_rel is None or _BORDERLINE_MARGIN <= t.margin < _CLEAR_MARGIN
                 else 1 if t.margin < _BORDERLINE_MARGIN else _REFRAME_CLEAR)
        if t.emotion_images % every == 0:
            gray = image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
            predicted = apply_relative(t.fer_rel, t.box) if t.fer_rel is not None else None
            haar = self._haar_framing.frame(gray, t.box, predicted)
            if haar is None and predicted is not None:
                haar = self._haar_framing.frame(gray, t.box)  # not where it was: the wider search
            if haar is not None:
                t.fer_rel = relative_to(haar, t.box)
        return apply_relative(t.fer_rel, t.box) if t.fer_rel is not None else fer_framing(t.box)

    def reset(self) -> None:
        """Forget every track (a scene cut, a camera reopened)."""
        with self._lock:
            self.tracks.clear()
            self.off_body.clear()
            self._fed_since_s = self._last_image_s = None

    def _match(self, boxes: list[Box], now_s: float) -> None:
        """Give each detected face to the nearest live track it plausibly continues, or a new track."""
        self.tracks = [t for t in self.tracks if now_s - t.last_s <= self.lost_after_s]
        pairs = []
        for bi, b in enumerate(boxes):
            for ti, t in enumerate(self.tracks):
                cost = _continuation(b, t.box)
                if cost is not None:
                    pairs.append((cost, bi, ti))
        used_b, used_t = set(), set()
        for _, bi, ti in sorted(pairs):
            if bi in used_b or ti in used_t:
                continue
            used_b.add(bi)
            used_t.add(ti)
            t = self.tracks[ti]
            t.box, t.last_s, t.images = boxes[bi], now_s, t.images + 1
            if t.box.keypoints is not None:
                t.keypoints.append((now_s, t.box.keypoints))
        for bi, b in enumerate(boxes):
            if bi not in used_b:
                self.tracks.append(Track(self._next_id, b, now_s, now_s,
                                         smoother=EmotionSmoother(self.emotion_window, self.threshold)))
                if b.keypoints is not None:
                    self.tracks[-1].keypoints.append((now_s, b.keypoints))
                self._next_id += 1

    def _read_badges(self, image: np.ndarray, tracks: list[Track]) -> list[Badge]:
        """The codes in this image: a whole-image pass, then budgeted retries on undecided tracks' bodies."""
        found = self._whole_reader.read(image)
        if not tracks:
            return found
        h_px, w_px = image.shape[:2]
        deadline = time.thread_time() + self.retry_budget_ms / 1e3  # this thread's CPU: others' load does not shrink it
        # Undecided tracks first, largest (nearest) first; a settled badge is re-read now and then.
        for t in sorted(tracks, key=lambda t: -t.box.h):
            if time.thread_time() > deadline:
                break
            if any(on_body(b.box, t.box) for b in found):
                continue
            settled = t.vote.votes.get(t.badge_id or "", 0) >= _DECIDED_VOTES
            if settled and t.images % _REREAD_EVERY:
                continue
            r = body_region(t.box)
            x0, y0 = max(0, r.x), max(0, r.y)
            x1, y1 = min(w_px, r.x + r.w), min(h_px, r.y + r.h)
            if x1 - x0 < 16 or y1 - y0 < 16:
                continue
            self._region_reader.retry_budget_ms = max(0.0, (deadline - time.thread_time()) * 1e3)
            region = self._region_reader.read(np.ascontiguousarray(image[y0:y1, x0:x1]), first_retry=t.retry_cursor)
            if not region:
                t.retry_cursor += self._region_reader.retries_tried  # the next image goes on where this one stopped
            for b in region:
                found.append(Badge(b.text, b.format, b.badge_id,
                                   Box(b.box.x + x0, b.box.y + y0, b.box.w, b.box.h, 1.0)))
        return found

    def _assign(self, badges: list[Badge], tracks: list[Track]) -> None:
        """Each badge to the wearer it lies on (the nearest such face); each track votes on this image's badges."""
        mine: dict[int, list[Badge]] = {t.id: [] for t in tracks}
        for b in badges:
            if not b.badge_id:
                continue
            wearers = [t for t in tracks if on_body(b.box, t.box)]
            if not wearers:
                count = self.off_body.pop(b.badge_id, (0, 0.0, ""))[0]
                why = off_body_reason(b.box, [t.box for t in tracks if t.last_s == self._last_image_s])
                self.off_body[b.badge_id] = (count + 1, self._last_image_s or 0.0, why)
                while len(self.off_body) > _OFF_BODY_KEPT:
                    self.off_body.pop(next(iter(self.off_body)))
                continue
            chest = lambda t: math.hypot(b.box.centre[0] - t.box.centre[0],  # noqa: E731
                                         b.box.centre[1] - (t.box.y + 2.5 * t.box.h)) / max(t.box.h, 1)
            mine[min(wearers, key=chest).id].append(b)
        for t in tracks:
            if t.last_s == self._last_image_s:
                t.vote.add(mine[t.id])

    def _settle_consent(self, t: Track) -> None:
        """The track's badge from its vote; consent asked again whenever the badge changes."""
        winner = t.vote.winner(self.min_votes)
        if winner == t.badge_id and t.consent_asked:
            return
        if winner is None and t.badge_id is not None:
            return  # keep a decided badge through images where it is hidden
        t.badge_id = winner
        t.consent = bool(self.consent_for(winner))
        t.consent_asked = True
        t.smoother.reset()  # emotion gathered only under the consent given for this badge
        t.emotion_images = 0

    # --- reading ------------------------------------------------------------------------------

    def keypoints_since(self, track_id: int | None, since_s: float) -> list[tuple[float, tuple[tuple[float, float], ...]]]:
        """A track's face keypoints (faces.KEYPOINTS' six (x, y) px) on each image since since_s, oldest first, as
        (image time, keypoints); [] for a track no longer followed (a face lost for lost_after_s gets a new id)."""
        with self._lock:
            t = next((t for t in self.tracks if t.id == track_id), None)
            return [] if t is None else [(s, k) for s, k in t.keypoints if s >= since_s]

    def faces_now(self, now_s: float | None = None) -> tuple[list[tuple[Box, bool, str]], list[tuple[Box, bool]], float]:
        """For the preview: live faces as (box, consent, coarse emotion), the last image's badges as (box, on a body), its age in s."""
        now_s = self.clock() if now_s is None else now_s
        with self._lock:
            faces = [(t.box, t.consent, t.smoother.category() if t.consent else "unknown")
                     for t in self.tracks if now_s - t.last_s <= self.lost_after_s]
            age_s = math.inf if self._last_image_s is None else now_s - self._last_image_s
            return faces, list(self.badge_boxes), age_s

    def visitor(self, distance_mm: float | None = None, now_s: float | None = None) -> VisitorState:
        """The visitor now: the live track whose face fits the sonar's distance (None: largest central)."""
        now_s = self.clock() if now_s is None else now_s
        with self._lock:
            fresh = self._last_image_s is not None and now_s - self._last_image_s <= self.lost_after_s
            live = [t for t in self.tracks if now_s - t.last_s <= self.lost_after_s] if fresh else []
            images_s = (now_s - self._fed_since_s) if (fresh and self._fed_since_s is not None) else 0.0
            box = pick_by_distance([t.box for t in live], self._shape, distance_mm, self.fov_deg)
            t = next((t for t in live if t.box is box), None)
            recent = {b: v for b, v in self.off_body.items() if now_s - v[1] <= _OFF_BODY_RECENT_S}
            off = {b: n for b, (n, _, _) in recent.items()}
            worn = [o for o in live if o is not t and o.badge_id]
            others = tuple(o.badge_id for o in worn)
            why_not = {b: why for b, (_, _, why) in recent.items()}
            why_not.update((o.badge_id, self._not_the_visitor(o.box, box, distance_mm)) for o in worn)
            if t is None:
                return VisitorState(None, None, 0.0, None, 0, False, "unknown", 0, None, len(live), off, others, 0,
                                    images_s, fresh, why_not)
            ranked = t.vote.votes.most_common(1)
            votes = t.vote.votes.get(t.badge_id, 0) if t.badge_id else 0
            pending = ranked[0][1] if (ranked and t.badge_id is None) else 0
            probs = t.smoother.probs if t.consent else None
            return VisitorState(t.box, t.id, t.age_s(now_s), t.badge_id, votes, t.consent,
                                t.smoother.category() if t.consent else "unknown",
                                t.emotion_images if t.consent else 0, probs, len(live), off, others, pending,
                                images_s, fresh, why_not)

    def _not_the_visitor(self, wearer: Box, visitor: Box | None, distance_mm: float | None) -> str:
        """Why the face wearing a badge is not the visitor the sonar sees, with the numbers (under the lock)."""
        if distance_mm is None or distance_mm <= 0:
            return f"worn by another face ({wearer.h} px tall); the visitor is the largest, most central one"
        width_px = self._shape[1]
        expected = expected_face_px(distance_mm / 1000.0, width_px, self.fov_deg)
        fit = f"a face at the sonar's {distance_mm:.0f} mm is about {expected:.0f} px tall at --camera-fov {self.fov_deg:g}"
        if visitor is not None:
            return (f"worn by another face ({wearer.h} px tall, x {wearer.centre[0]:.0f}); the visitor's face is "
                    f"{visitor.h} px tall (x {visitor.centre[0]:.0f}): {fit}")
        factor = math.exp(size_misfit(wearer, distance_mm / 1000.0, width_px, self.fov_deg))
        return (f"its wearer's face is {wearer.h} px tall, {factor:.1f}x off: {fit}, so no face in view is the visitor; "
                f"if the wearer was the visitor, measure the camera's field of view with seagr-host scan "
                f"--calibrate-fov 1.5 --camera N (someone 1.5 m away) and give run --camera-fov DEG")
