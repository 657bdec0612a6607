"""What an attendee asked for at registration: the registry's language, greeting and face-analysis values, parsed and explained."""
from __future__ import annotations

import re
from typing import Any

from .. import _protocol as P
from .culture import parse_gesture
from .yes_no import yes_no

# The greetings an attendee may ask for (greeting_preference; blank: the culture's own gesture). An explicit one
# overrides the culture's gesture for any nationality, registered or neutral; "none" is the spoken greeting with
# no gesture (GREET's STILL). culture.parse_gesture also takes its other spellings (still, no_gestures, default).
PREFERENCES = {"bow": P.Gesture.BOW, "namaste": P.Gesture.NAMASTE, "wai": P.Gesture.WAI,
               "handshake": P.Gesture.HANDSHAKE, "nod": P.Gesture.NOD, "verbal": P.Gesture.VERBAL,
               "none": P.Gesture.STILL}
_LANGUAGE = re.compile(r"^[A-Za-z]{2,3}([-_][A-Za-z0-9]{2,8})*$")


def preference_name(gesture: P.Gesture | None) -> str | None:
    """The registry's word for a greeting preference ("none" for STILL); None for blank."""
    if gesture is None:
        return None
    return "none" if gesture == P.Gesture.STILL else gesture.name.lower()


def text_of(value: Any) -> str | None:
    """A field as stripped text: None for a non-text JSON value, '' for null."""
    if value is None:
        return ""
    if isinstance(value, str):
        return value.strip()
    return None


def parse_language(raw: Any) -> tuple[str | None, str | None]:
    """A preferred_language value: a language tag, or blank."""
    text = text_of(raw)
    if text is None:
        return None, f"{raw!r} is not text"
    if not text:
        return None, None
    if not _LANGUAGE.match(text):
        return None, f"{text!r} is not a language code like en, ja or pt-BR"
    return text.replace("_", "-"), None


def parse_preference(raw: Any) -> tuple[P.Gesture | None, str | None]:
    """A greeting_preference value: one of PREFERENCES (or another spelling culture.parse_gesture takes), or blank."""
    text = text_of(raw)
    if text is None:
        return None, f"{raw!r} is not text"
    try:
        return parse_gesture(text), None
    except ValueError:
        return None, f"unknown gesture {text!r} (one of {', '.join(PREFERENCES)}; blank: the culture's own)"


def parse_consent(raw: Any) -> tuple[bool | None, str | None]:
    """A face_analysis_consent value: True or False for yes or no in the venue's languages (greeting/yes_no.py),
    None for blank (no answer: no consent under the consent policy; an explicit no also holds under signage)."""
    if raw is None or (isinstance(raw, str) and not raw.strip()):
        return None, None
    consent = yes_no(raw)
    if consent is None:
        return None, f"{raw!r} is not yes or no in a language SEAGR knows (a note lists the words accepted)"
    return consent, None
