"""The pure decision for one visitor: consent under the operator's policy, coarse emotion, culture, gesture, phrase, alpha/beta/tone; no link, no camera, no clock."""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Sequence

from .affect import Affect, affect
from .culture import Catalogue, Selection

FACE_POLICIES = {  # which visitors' faces are analysed, and what each policy means
    "consent": "only attendees whose record agrees",
    "signage": "everyone (the operator has put up signage and takes responsibility)",
    "off": "never",
}
DEFAULT_EMOTION_THRESHOLD = 0.5  # a coarse category must gather this much probability, else "unknown"
_EMOTIONS = ("angry", "disgust", "fear", "happy", "sad", "surprise", "neutral")  # the FER2013 model's order
_CATEGORIES = {"relaxed": (3,), "neutral": (6, 5), "stressed": (0, 1, 2, 4)}  # DESIGN section 3, paper Eq. 4


@dataclass
class Decision:
    """Everything decided for one visitor (timings and outcome are filled in by the orchestrator)."""

    badge_hash: str | None
    registered: bool
    consent: bool
    emotion: str
    emotion_faces: int
    selection: Selection
    affect: Affect
    badge_ms: float = 0.0
    decide_ms: float = 0.0
    greet_ms: float | None = None  # zone entered -> GREET sent
    rtt_ms: float | None = None
    outcome: str = "pending"  # greeted, nacked: <reason>, link_down
    consent_source: str = ""


def consent_for(attendee: Any | None, policy: str) -> tuple[bool, str]:
    """Whether this visitor's face may be analysed under the policy, and why (for the log).

    An attendee whose record says no (face_analysis_consent False, not a blank None) is never analysed, under signage
    too: no emotion estimate, alpha = beta = 0.85, whatever the rest of the record allows.
    """
    if policy == "off":
        return False, "disabled"
    if policy not in FACE_POLICIES:
        raise ValueError(f"face-analysis policy {policy!r} is not one of {', '.join(FACE_POLICIES)}")
    said = None if attendee is None else attendee.face_analysis_consent
    if said is False:
        return False, "attendee record: no face analysis"
    if policy == "signage":
        return True, "operator signage"
    if attendee is None:
        return False, "no record: no consent"
    return (True, "attendee record") if said else (False, "attendee record: blank: no consent")


def coarse_emotion(probabilities: Sequence[float] | None, threshold: float = DEFAULT_EMOTION_THRESHOLD) -> str:
    """relaxed, neutral or stressed when that category gathers at least threshold of the 7 probabilities, else unknown."""
    if probabilities is None:
        return "unknown"
    probs = [float(p) for p in probabilities]
    if len(probs) != len(_EMOTIONS) or any(not 0.0 <= p <= 1.0 for p in probs):
        return "unknown"
    masses = {c: sum(probs[i] for i in idx) for c, idx in _CATEGORIES.items()}
    best = max(masses, key=masses.__getitem__)
    return best if masses[best] >= threshold else "unknown"


def decide(attendee: Any | None, policy: str, probabilities: Sequence[float] | None, catalogue: Catalogue,
           language: str | None, threshold: float = DEFAULT_EMOTION_THRESHOLD, faces: int = 0,
           badge_hash: str | None = None) -> Decision:
    """Phi(b) and the affect for one visitor: probabilities are ignored when the policy gives no consent."""
    consent, source = consent_for(attendee, policy)
    emotion = coarse_emotion(probabilities, threshold) if consent else "unknown"
    selection: Selection = catalogue.select(attendee, language)
    return Decision(badge_hash, attendee is not None, consent, emotion, faces if consent else 0, selection,
                    affect(emotion), consent_source=source)
