"""Badges: QR, Aztec and DataMatrix codes read with zxing-cpp, the payload's badge id, a vote over frames."""
from __future__ import annotations

import re
from collections import Counter, deque
from dataclasses import dataclass
from urllib.parse import parse_qs, unquote, urlsplit

import cv2
import numpy as np
import zxingcpp

from .faces import Box

__all__ = ["Badge", "BadgeReader", "BadgeVote", "badge_id_from", "BADGE_FORMATS", "PLAIN_ID"]

# The symbologies a conference badge carries.
BADGE_FORMATS = {
    "QRCode": zxingcpp.BarcodeFormat.QRCode,
    "MicroQRCode": zxingcpp.BarcodeFormat.MicroQRCode,
    "Aztec": zxingcpp.BarcodeFormat.Aztec,
    "DataMatrix": zxingcpp.BarcodeFormat.DataMatrix,
}
# A plain badge id: letters, digits and . _ : - (1 to 64 characters, starting with a letter or digit).
PLAIN_ID = re.compile(r"[A-Za-z0-9][A-Za-z0-9._:-]{0,63}")
# URL query keys and vCard properties that carry a badge id, most specific first.
_URL_KEYS = ("badge_id", "badgeid", "badge", "attendee_id", "attendee", "uid", "id")
_VCARD_KEYS = ("X-BADGE-ID", "X-SEAGR-BADGE", "X-ATTENDEE-ID", "UID")
_NOTE_ID = re.compile(r"badge[ _-]?id\s*[:=]\s*([A-Za-z0-9][A-Za-z0-9._:-]{0,63})", re.IGNORECASE)
# Retries when the whole frame yields nothing: small codes are read from upscaled tiles.
_UPSCALE_LIMIT_PX = 1600     # upscale the whole frame 2x only up to this width
_TILE_GRID = 2               # then 2x2 overlapping tiles, each upscaled 2x


@dataclass(frozen=True)
class Badge:
    """One decoded code: its text, symbology, the badge id found in it (or None) and where it is."""

    text: str
    format: str
    badge_id: str | None
    box: Box

    def as_dict(self) -> dict:
        """The badge as plain JSON-ready values."""
        return {"text": self.text, "format": self.format, "badge_id": self.badge_id,
                "box": {k: v for k, v in self.box.as_dict().items() if k != "score"}}


def badge_id_from(text: str, pattern: str | re.Pattern | None = None) -> str | None:
    """The badge id in a code's payload, or None.

    With a pattern (a regular expression searched in the payload), the id is its group named
    "id", else its first group, else the whole match. Without one: a vCard's X-BADGE-ID, UID or a
    "badge id: ..." NOTE; a URL's badge/attendee/id query parameter, else its last path segment; or
    the whole payload when it is a plain id (PLAIN_ID).
    """
    if pattern is not None:
        rx = re.compile(pattern) if isinstance(pattern, str) else pattern
        m = rx.search(text)
        if m is None:
            return None
        if "id" in rx.groupindex:
            found = m.group("id")
        else:
            found = m.group(1) if rx.groups else m.group(0)
        return found or None
    t = text.strip()
    if t.upper().startswith("BEGIN:VCARD"):
        return _vcard_id(t)
    if re.match(r"[A-Za-z][A-Za-z0-9+.-]*://", t):
        return _url_id(t)
    return t if PLAIN_ID.fullmatch(t) else None


def _vcard_id(text: str) -> str | None:
    """The badge id in a vCard (folded lines joined; properties matched without their parameters)."""
    unfolded = re.sub(r"\r?\n[ \t]", "", text)
    props: dict[str, str] = {}
    for line in unfolded.splitlines():
        name, sep, value = line.partition(":")
        if sep:
            props.setdefault(name.split(";")[0].strip().upper(), value.strip())
    for key in _VCARD_KEYS:
        value = props.get(key, "")
        if value.lower().startswith("urn:uuid:"):
            value = value[len("urn:uuid:"):]
        if PLAIN_ID.fullmatch(value):
            return value
    m = _NOTE_ID.search(props.get("NOTE", ""))
    return m.group(1) if m else None


def _url_id(text: str) -> str | None:
    """The badge id in a URL: a known query parameter, else the last path segment."""
    parts = urlsplit(text)
    query = {k.lower(): v for k, v in parse_qs(parts.query).items()}
    for key in _URL_KEYS:
        for value in query.get(key, []):
            if PLAIN_ID.fullmatch(value):
                return value
    segments = [unquote(s) for s in parts.path.split("/") if s]
    if segments and PLAIN_ID.fullmatch(segments[-1]):
        return segments[-1]
    return None


class BadgeReader:
    """Reads every badge code in a frame; small or distant codes get upscaled retries."""

    def __init__(self, pattern: str | None = None, formats: tuple[str, ...] = tuple(BADGE_FORMATS),
                 retries: bool = True) -> None:
        unknown = [f for f in formats if f not in BADGE_FORMATS]
        if unknown or not formats:
            raise ValueError(f"unknown badge formats {unknown}; choose from {', '.join(BADGE_FORMATS)}")
        self.pattern = re.compile(pattern) if pattern is not None else None
        self.formats = tuple(formats)
        self._formats = zxingcpp.BarcodeFormats([BADGE_FORMATS[name] for name in formats])
        self.retries = retries

    def read(self, frame: np.ndarray) -> list[Badge]:
        """The distinct codes in a BGR or grayscale frame (first pass over the whole frame, then retries)."""
        if not isinstance(frame, np.ndarray) or frame.dtype != np.uint8 or frame.ndim not in (2, 3):
            raise TypeError("a frame must be a uint8 grayscale or BGR numpy array")
        gray = frame if frame.ndim == 2 else cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY)
        found = self._decode(gray, 0, 0, 1.0)
        if found or not self.retries:
            return found
        h_px, w_px = gray.shape
        if w_px <= _UPSCALE_LIMIT_PX:
            found = self._decode(cv2.resize(gray, None, fx=2, fy=2, interpolation=cv2.INTER_CUBIC), 0, 0, 2.0)
            if found:
                return found
        return self._decode_tiles(gray)

    def _decode_tiles(self, gray: np.ndarray) -> list[Badge]:
        """Overlapping tiles of the frame, each upscaled 2x: codes too small for the whole-frame pass."""
        h_px, w_px = gray.shape
        tile_w, tile_h = w_px * 2 // (_TILE_GRID + 1), h_px * 2 // (_TILE_GRID + 1)
        seen: dict[tuple[str, str], Badge] = {}
        for row in range(_TILE_GRID):
            for col in range(_TILE_GRID):
                x0 = col * (w_px - tile_w) // max(_TILE_GRID - 1, 1)
                y0 = row * (h_px - tile_h) // max(_TILE_GRID - 1, 1)
                tile = cv2.resize(gray[y0:y0 + tile_h, x0:x0 + tile_w], None, fx=2, fy=2,
                                  interpolation=cv2.INTER_CUBIC)
                for badge in self._decode(tile, x0, y0, 2.0):
                    seen.setdefault((badge.format, badge.text), badge)
        return list(seen.values())

    def _decode(self, gray: np.ndarray, x0: int, y0: int, scale: float) -> list[Badge]:
        """zxing-cpp over one image; boxes mapped back to the frame (offset x0, y0, upscaled by scale)."""
        badges: dict[tuple[str, str], Badge] = {}
        for result in zxingcpp.read_barcodes(gray, formats=self._formats):
            if not result.valid:
                continue
            fmt = result.format.name
            pos = result.position
            xs = [p.x for p in (pos.top_left, pos.top_right, pos.bottom_right, pos.bottom_left)]
            ys = [p.y for p in (pos.top_left, pos.top_right, pos.bottom_right, pos.bottom_left)]
            bx0, by0 = int(min(xs) / scale) + x0, int(min(ys) / scale) + y0
            bx1, by1 = int(round(max(xs) / scale)) + x0, int(round(max(ys) / scale)) + y0
            box = Box(bx0, by0, max(bx1 - bx0, 1), max(by1 - by0, 1), 1.0)
            badges.setdefault((fmt, result.text),
                              Badge(result.text, fmt, badge_id_from(result.text, self.pattern), box))
        return list(badges.values())


class BadgeVote:
    """A vote over the last `window` frames: each frame gives one vote to each distinct badge id it saw."""

    def __init__(self, window: int = 15) -> None:
        if window < 1:
            raise ValueError(f"window must be at least 1 frame, got {window}")
        self.window = window
        self._frames: deque[frozenset[str]] = deque(maxlen=window)

    def add(self, badges: list[Badge]) -> None:
        """Record one frame's badges (an empty list is a frame that saw none)."""
        self._frames.append(frozenset(b.badge_id for b in badges if b.badge_id))

    @property
    def votes(self) -> Counter:
        """How many of the recorded frames saw each badge id."""
        return Counter(bid for ids in self._frames for bid in ids)

    def winner(self, min_votes: int = 2) -> str | None:
        """The id seen in the most frames, if it has at least min_votes and no other id ties it."""
        ranked = self.votes.most_common(2)
        if not ranked or ranked[0][1] < min_votes:
            return None
        if len(ranked) == 2 and ranked[1][1] == ranked[0][1]:
            return None
        return ranked[0][0]

    def reset(self) -> None:
        """Forget every frame: a new visitor."""
        self._frames.clear()
