"""Gesture replies seen by the camera: a bow, from the visitor's head pitch over time in BlazeFace's keypoints.

Head pitch from the face's six keypoints (faces.KEYPOINTS): the pitch index is the nose tip's distance from the
line through the eyes divided by the mouth's distance from it,

    pitch_index = d(nose, eye line) / d(mouth, eye line)

It does not change with the face's size, place or roll in the image and little with a turn of the head, and it rises
as the head pitches down: the nose tip stands out of the face, so it moves towards the mouth in the image. Measured
(issue 21): about +0.0084 per degree of head-down pitch; one image's noise has a standard deviation of about 0.023
(about 3 degrees). BowWatcher compares the reply window's images with a baseline taken before it (the visitor
listening to the robot's greeting):

  * baseline: the median pitch index of the images in the BASELINE_S before the window opens (at least
    BASELINE_IMAGES of them; with fewer there is no baseline and no bow is ever reported);
  * a bow: the pitch index, median-filtered over 3 images (one stray keypoint does not count), stays at least
    BOW_RISE above the baseline (0.10: about 12 degrees, 4 standard deviations of one image's noise) for at least
    BOW_MIN_S (0.4 s; a nod is down and back within about 0.3 s). Images in which the face was not found (a deep bow
    turns it away from the detector) are bridged for up to MAX_GAP_S between images above the threshold.
  * confidence: min(1, rise / (1.5 * BOW_RISE)) for the run's median rise: 0.67 at the threshold, 1.0 from
    about 18 degrees.

What it was measured on (docs/PERCEPTION.md, "Gesture replies"): scikit-image's real photos with their faces turned
by a geometric warp, through the real BlazeFace tracker; a synthetic approximation, not a measurement on people.
Someone looking down at a phone for 0.4 s in the window is taken for a bow: only head pitch is seen.
"""
from __future__ import annotations

import math
from collections.abc import Sequence
from statistics import median

__all__ = ["BOW_RISE", "BOW_MIN_S", "BASELINE_S", "BASELINE_IMAGES", "MAX_GAP_S", "BowWatcher", "pitch_index"]

BOW_RISE = 0.10          # pitch index above the baseline that counts as bowed (about 12 degrees at 0.0084 / degree)
BOW_MIN_S = 0.4          # held at least this long (first to last image above the threshold)
BASELINE_S = 1.5         # the baseline's images: those this long before the window opens
BASELINE_IMAGES = 3      # fewer baseline images than this: no baseline, no bow
MAX_GAP_S = 0.5          # a face not found for up to this long between bowed images is still bowing
_FULL_CONFIDENCE = 1.5   # a rise of 1.5 x BOW_RISE (about 18 degrees) has confidence 1
_MEDIAN_OF = 3           # the pitch index is median-filtered over this many images
_MIN_MOUTH_PX = 2.0      # a face whose mouth lies this close to the eye line gives no pitch index

Keypoints = Sequence[Sequence[float]]


def pitch_index(keypoints: Keypoints) -> float | None:
    """(nose - eye line) / (mouth - eye line) for BlazeFace's keypoints (faces.KEYPOINTS' order); None when the
    keypoints are too few or the mouth lies on the eye line."""
    if keypoints is None or len(keypoints) < 4:
        return None
    (rx, ry), (lx, ly), (nx, ny), (mx, my) = (tuple(map(float, k[:2])) for k in keypoints[:4])
    ex, ey = lx - rx, ly - ry
    eye_px = math.hypot(ex, ey)
    if not eye_px:
        return None

    def below(px: float, py: float) -> float:
        """The point's signed distance from the eye line (positive on the mouth's side of a face the right way up)."""
        return (ex * (py - ry) - ey * (px - rx)) / eye_px

    mouth = below(mx, my)
    if abs(mouth) < _MIN_MOUTH_PX or not all(map(math.isfinite, (nx, ny, mouth))):
        return None
    return below(nx, ny) / mouth


class BowWatcher:
    """Watches one visitor's keypoints for a bow in a reply window that opens at window_start_s (see the module).

    add(t_s, keypoints) for every image the visitor's face was found in, in time order (the images before the window
    give the baseline: tracker.keypoints_since(track_id, window_start_s - BASELINE_S) has them; an image at or before
    the last one added is ignored, so the same list may be given again as it grows); result() is ("bow", confidence)
    once a bow has been seen, else None. window_start_s is on the tracker's clock (time.monotonic by default).
    """

    def __init__(self, window_start_s: float, rise: float = BOW_RISE, min_duration_s: float = BOW_MIN_S,
                 baseline_s: float = BASELINE_S, max_gap_s: float = MAX_GAP_S) -> None:
        if not (rise > 0 and min_duration_s >= 0 and baseline_s > 0 and max_gap_s >= 0):
            raise ValueError("rise and baseline_s must be positive, min_duration_s and max_gap_s not negative")
        self.window_start_s = window_start_s
        self.rise = rise
        self.min_duration_s = min_duration_s
        self.baseline_s = baseline_s
        self.max_gap_s = max_gap_s
        self._baseline: list[float] = []
        self._recent: list[float] = []   # the last _MEDIAN_OF raw pitch indices of the window
        self._run: list[tuple[float, float]] = []  # (t_s, rise) of the current run above the threshold
        self._last_s: float | None = None  # the last image of the window with a pitch index
        self._added_s = -math.inf  # the last image added
        self._found: tuple[str, float] | None = None

    @property
    def baseline(self) -> float | None:
        """The baseline pitch index (median of the images before the window), None while there are too few."""
        return median(self._baseline) if len(self._baseline) >= BASELINE_IMAGES else None

    def add(self, t_s: float, keypoints: Keypoints | None) -> None:
        """One image's keypoints of the visitor's face at t_s (None: not found, ignored)."""
        if t_s <= self._added_s:
            return
        self._added_s = t_s
        index = pitch_index(keypoints) if keypoints is not None else None
        if index is None or self._found is not None:
            return
        if t_s < self.window_start_s:
            if t_s >= self.window_start_s - self.baseline_s:
                self._baseline.append(index)
            return
        base = self.baseline
        if base is None:
            return
        if self._last_s is not None and t_s - self._last_s > self.max_gap_s:
            self._run.clear()
            self._recent.clear()
        self._last_s = t_s
        self._recent = (self._recent + [index])[-_MEDIAN_OF:]
        rise = median(self._recent) - base
        if rise < self.rise:
            self._run.clear()
            return
        self._run.append((t_s, rise))
        if self._run[-1][0] - self._run[0][0] >= self.min_duration_s:
            confidence = min(1.0, median(r for _, r in self._run) / (_FULL_CONFIDENCE * self.rise))
            self._found = ("bow", round(confidence, 3))

    def result(self) -> tuple[str, float] | None:
        """("bow", confidence in 0..1) once a bow was seen in the window, else None."""
        return self._found
