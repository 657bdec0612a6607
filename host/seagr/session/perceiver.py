"""The perception models a session uses (seagr.perception), created once: badge reader, face detectors, emotion model."""
from __future__ import annotations

import threading
from typing import Any

import numpy as np


class Perception:
    """The perception pieces the orchestrator uses (seagr.perception), created once."""

    def __init__(self, detector: str = "blazeface", badge_pattern: str | None = None,
                 badge_formats: tuple[str, ...] | None = None) -> None:
        from .. import perception as per  # heavy: LiteRT, OpenCV, zxing-cpp
        self.per = per
        self.badges = per.BadgeReader(pattern=badge_pattern, formats=badge_formats or per.DEFAULT_FORMATS)
        if detector not in per.DETECTORS:
            raise ValueError(f"unknown face detector {detector!r}; choose one of {', '.join(per.DETECTORS)}")
        self.detector_kind = detector
        self.model = per.EmotionModel()
        self.model.predict(np.zeros((480, 640, 3), np.uint8), per.Box(270, 190, 100, 100, 1.0))  # warm: not the first visitor's
        self._model_lock = threading.Lock()  # one LiteRT interpreter, used by every tracker thread

    def track_detector(self) -> Any:
        """A detector of its own for one tracker thread (BlazeFace over the whole image and the centred
        crop the sonar looks at, in turn), warmed up so that the first real image is not the slow one."""
        if self.detector_kind == "blazeface":
            detector = self.per.track_detector()
        else:
            detector = self.per.FaceDetector(self.detector_kind)
        blank = np.zeros((480, 640, 3), np.uint8)
        detector.detect(blank)
        detector.detect(blank)
        return detector

    def face_probs(self, bgr: np.ndarray, box: Any) -> np.ndarray | None:
        """The 7 emotion probabilities of one face box (already framed as fer frames faces)."""
        with self._model_lock:
            return self.model.predict(bgr, box)

    def close(self) -> None:
        """Release the zxing-cpp and LiteRT objects now, not at interpreter exit (where nanobind reports them leaked)."""
        self.badges = self.detector = self.model = None
