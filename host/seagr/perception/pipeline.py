"""One image through the face pipeline: detect, pick the visitor, emotion per face, honouring consent."""
from __future__ import annotations

import numpy as np

from .emotion import DEFAULT_THRESHOLD, EMOTIONS, EmotionModel, coarse
from .faces import BlazeFace, HaarFaces, fer_framing, pick_visitor

__all__ = ["analyze_image"]


def analyze_image(image: np.ndarray, detector: BlazeFace | HaarFaces, model: EmotionModel,
                  consent: bool, threshold: float = DEFAULT_THRESHOLD, visitor_only: bool = False) -> dict:
    """Faces, their emotions and the visitor in one BGR image.

    Without consent nothing is analysed (no detection, no model) and the category is unknown.
    Returns {"consent", "faces": [{"box", "probs" (label -> p, or None), "category"}], "visitor"
    (an index into faces, or None), "category" (the visitor's, unknown without one)}.
    visitor_only: run the emotion model on the visitor's face alone (the others get probs None).
    BlazeFace boxes are framed as fer frames faces (faces.fer_framing) for the model; Haar boxes, fer's own, as they are.
    """
    if not consent:
        return {"consent": False, "faces": [], "visitor": None, "category": "unknown"}
    boxes = detector.detect(image)
    visitor_box = pick_visitor(boxes, image.shape)
    faces = []
    visitor = None
    for i, box in enumerate(boxes):
        is_visitor = box is visitor_box
        framed = box if isinstance(detector, HaarFaces) else fer_framing(box)
        probs = model.predict(image, framed) if (is_visitor or not visitor_only) else None
        faces.append({
            "box": box.as_dict(),
            "probs": None if probs is None else {e: round(float(p), 6) for e, p in zip(EMOTIONS, probs)},
            "category": coarse(probs, threshold),
        })
        if is_visitor:
            visitor = i
    category = faces[visitor]["category"] if visitor is not None else "unknown"
    return {"consent": True, "faces": faces, "visitor": visitor, "category": category}
