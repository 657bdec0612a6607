"""Badges: QR, Aztec, DataMatrix and PDF417 (Code 128 / Code 39 on request) read with zxing-cpp, the payload's badge id, where a badge sits on its wearer, a vote over images."""
from __future__ import annotations

import math
import re
import time
from collections import Counter, deque
from dataclasses import dataclass
from typing import Callable
from urllib.parse import parse_qs, unquote, urlsplit

import cv2
import numpy as np
import zxingcpp

from .faces import Box

__all__ = ["Badge", "BadgeReader", "BadgeVote", "badge_id_from", "BADGE_FORMATS", "DEFAULT_FORMATS", "PLAIN_ID",
           "body_region", "off_body_reason", "on_body", "parse_formats", "FineCode", "MIN_PX_PER_MODULE", "too_fine_codes"]

# The symbologies a conference badge carries.
BADGE_FORMATS = {
    "QRCode": zxingcpp.BarcodeFormat.QRCode,
    "MicroQRCode": zxingcpp.BarcodeFormat.MicroQRCode,
    "Aztec": zxingcpp.BarcodeFormat.Aztec,
    "DataMatrix": zxingcpp.BarcodeFormat.DataMatrix,
    "PDF417": zxingcpp.BarcodeFormat.PDF417,
    "Code128": zxingcpp.BarcodeFormat.Code128,
    "Code39": zxingcpp.BarcodeFormat.Code39,
}
# Read unless told otherwise; the 1D codes (Code128, Code39) only on request (--badge-formats), since
# product labels and posters carry them too.
DEFAULT_FORMATS = ("QRCode", "MicroQRCode", "Aztec", "DataMatrix", "PDF417")
_LONG_FORMATS = ("PDF417", "Code128", "Code39")  # wide codes: their retries rectify elongated regions
# Where a badge sits on its wearer (body_region), in units of the face box's width w and height h,
# from the face box's horizontal centre and top edge: a lanyard or clip badge hangs on the chest,
# 1.5-3 face heights below the chin; a badge held up to the camera is beside or under the face.
BODY_HALF_WIDTH = 1.5    # the region spans the face centre +- 1.5 w (the shoulders)
BODY_TOP = 0.0           # from the top of the face (a badge held up beside the face)...
BODY_BOTTOM = 4.5        # ...to 4.5 h below it (the waist; 3.5 face heights below the chin)
BADGE_MIN_WIDTH = 0.1    # a worn code is 0.1-2.0 face widths wide (same distance as the face);
BADGE_MAX_WIDTH = 2.0    # much larger or smaller is nearer or farther than the wearer
from ..greeting.badge_grammar import PLAIN_ID  # the one badge-id grammar, shared with the registry

# URL query keys and vCard properties that carry a badge id, most specific first.
_URL_KEYS = ("badge_id", "badgeid", "badge", "attendee_id", "attendee", "uid", "id")
_VCARD_KEYS = ("X-BADGE-ID", "X-SEAGR-BADGE", "X-ATTENDEE-ID", "UID")
_NOTE_ID = re.compile(r"badge[ _-]?id\s*[:=]\s*([A-Za-z0-9][A-Za-z0-9._:-]{0,63})", re.IGNORECASE)
# Retries when the whole image yields nothing: small codes are read from upscaled tiles.
_UPSCALE_LIMIT_PX = 1600     # upscale the whole image 2x only up to this width
_TILE_GRID = 2               # then 2x2 overlapping tiles, each upscaled 2x
_MAX_REGIONS = 4             # code-like regions tried per image, largest first
_REGION_SIZES_PX = (300, 220, 380)  # each is rescaled so its longer side is these sizes
_SHARPEN_SIGMA_PX = 1.5      # unsharp mask: subtract a Gaussian of this sigma...
_SHARPEN_AMOUNT = 1.5        # ...with this weight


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


def parse_formats(text: str) -> tuple[str, ...]:
    """Badge formats from a comma-separated list (names as in BADGE_FORMATS, any case); ValueError naming a bad one."""
    by_lower = {name.lower(): name for name in BADGE_FORMATS}
    names = [t.strip() for t in text.split(",") if t.strip()]
    bad = [n for n in names if n.lower() not in by_lower]
    if bad or not names:
        raise ValueError(f"unknown badge format(s) {', '.join(bad) or '(none given)'}; choose from {', '.join(BADGE_FORMATS)}")
    return tuple(dict.fromkeys(by_lower[n.lower()] for n in names))


def body_region(face: Box) -> Box:
    """The region where the badge of the person with this face box can be: see BODY_* above.

    x from cx - 1.5 w to cx + 1.5 w; y from the face's top to 4.5 h below it (the face, the neck, the
    chest and the belly of someone standing). Proportional to the face box, so it is the same part
    of the body at any distance.
    """
    cx = face.x + face.w / 2.0
    x0 = int(round(cx - BODY_HALF_WIDTH * face.w))
    y0 = int(round(face.y + BODY_TOP * face.h))
    return Box(x0, y0, int(round(2 * BODY_HALF_WIDTH * face.w)), int(round((BODY_BOTTOM - BODY_TOP) * face.h)), 1.0)


def on_body(badge: Box, face: Box) -> bool:
    """Whether a badge (its code's box) is worn by the person with this face: its centre lies in
    body_region(face) and its width is 0.1-2.0 face widths (a code on the counter nearer the camera,
    or on someone behind, is out of scale)."""
    region = body_region(face)
    bx, by = badge.centre
    inside = region.x <= bx <= region.x + region.w and region.y <= by <= region.y + region.h
    return inside and BADGE_MIN_WIDTH * face.w <= max(badge.w, badge.h) <= BADGE_MAX_WIDTH * face.w


def off_body_reason(badge: Box, faces: list[Box]) -> str:
    """Why a badge lies on nobody's body, with the numbers, measured against the nearest face in view."""
    if not faces:
        return "no face in view to wear it"
    bx, by = badge.centre
    face = min(faces, key=lambda f: math.hypot(bx - f.centre[0], by - (f.y + 2.5 * f.h)) / max(f.h, 1))
    width = max(badge.w, badge.h) / max(face.w, 1)
    across = abs(bx - face.centre[0]) / max(face.w, 1)
    down = (by - face.y) / max(face.h, 1)
    near = f"the nearest face ({face.h} px tall at x {face.centre[0]:.0f})"
    if width > BADGE_MAX_WIDTH:
        return (f"{width:.1f} face widths wide against {near}: a worn badge is {BADGE_MIN_WIDTH:g}-{BADGE_MAX_WIDTH:g}, "
                f"so it is nearer the camera than that face (on the counter?)")
    if width < BADGE_MIN_WIDTH:
        return (f"{width:.2f} face widths wide against {near}: a worn badge is {BADGE_MIN_WIDTH:g}-{BADGE_MAX_WIDTH:g}, "
                f"so it is farther than that face (a poster, someone behind?)")
    if across > BODY_HALF_WIDTH:
        return f"{across:.1f} face widths beside {near}: a worn badge is within {BODY_HALF_WIDTH:g} (the shoulders)"
    where = "above its top" if down < BODY_TOP else f"{down:.1f} face heights below its top"
    return f"{where} against {near}: a worn badge is {BODY_TOP:g}-{BODY_BOTTOM:g} face heights below it (to the waist)"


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
    """Reads every badge code in an image; when a whole-image pass finds none, retries within a time budget."""

    def __init__(self, pattern: str | None = None, formats: tuple[str, ...] = DEFAULT_FORMATS,
                 retries: bool = True, retry_budget_ms: float | None = None,
                 clock: Callable[[], float] = time.perf_counter) -> None:
        unknown = [f for f in formats if f not in BADGE_FORMATS]
        if unknown or not formats:
            raise ValueError(f"unknown badge formats {unknown}; choose from {', '.join(BADGE_FORMATS)}")
        if retry_budget_ms is not None and retry_budget_ms < 0:
            raise ValueError(f"retry_budget_ms must be >= 0, got {retry_budget_ms}")
        self.pattern = re.compile(pattern) if pattern is not None else None
        self.formats = tuple(formats)
        self._formats = zxingcpp.BarcodeFormats([BADGE_FORMATS[name] for name in formats])
        self.retries = retries
        self.retry_budget_ms = retry_budget_ms
        self.clock = clock  # what the budget is counted in (seconds): wall time, or a thread's CPU time (time.thread_time)
        self._long = any(f in _LONG_FORMATS for f in self.formats)
        self.retries_tried = 0  # retries the last read ran

    def read(self, image: np.ndarray, first_retry: int = 0) -> list[Badge]:
        """The distinct codes in a BGR or grayscale image (a pass over the whole image, then retries).

        Retries run only while nothing has been read, and stop starting new attempts once
        retry_budget_ms (if set) has passed: an image without any code costs the most.
        first_retry: start the retries at this one (modulo their number) and wrap around, so a
        caller with a small budget per image tries a different one on each image of a video;
        self.retries_tried says how many ran.
        """
        self.retries_tried = 0
        if not isinstance(image, np.ndarray) or image.dtype != np.uint8 or image.ndim not in (2, 3):
            raise TypeError("an image must be a uint8 grayscale or BGR numpy array")
        gray = image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
        found = self._decode(gray, 0, 0, 1.0)
        if found or not self.retries:
            return found
        deadline = None if self.retry_budget_ms is None else self.clock() + self.retry_budget_ms / 1e3
        attempts = list(self._retry_attempts(gray))
        k = first_retry % len(attempts) if attempts else 0
        for attempt in attempts[k:] + attempts[:k]:
            if deadline is not None and self.clock() > deadline:
                break
            self.retries_tried += 1
            found = attempt()
            if found:
                return found
        return []

    def _retry_attempts(self, gray: np.ndarray):
        """The retries, cheapest and likeliest first, each a callable returning what it read.

        With a wide format (PDF417, 1D) on: first the elongated regions rectified at three widths,
        then the largest two deconvolved for a camera's blur (_DEBLUR_ATTEMPTS). Then the regions
        that look like a code (dense, strong local contrast), each rescaled to a few sizes:
        zxing-cpp's module sampling is sensitive to scale, most of all under tilt. Then the whole
        image sharpened (blur), rescaled 1.5x, upscaled 2x and sharpened (small or distant codes),
        and upscaled overlapping tiles.
        """
        h_px, w_px = gray.shape
        if self._long:
            quads = long_code_quads(gray)[:_MAX_LONG_REGIONS]
            for quad in quads:
                for width_px in _LONG_WIDTHS_PX:
                    yield lambda quad=quad, width_px=width_px: self._decode_rectified(gray, quad, width_px)
            deblurred: dict = {}  # (region, sigma, noise ratio) -> its crop's origin and deconvolved pixels
            for k, quad in enumerate(quads[:_MAX_DEBLUR_REGIONS]):
                for sigma_px, noise_ratio, scale in _DEBLUR_ATTEMPTS:
                    yield lambda k=k, quad=quad, sigma_px=sigma_px, noise_ratio=noise_ratio, scale=scale: \
                        self._decode_deblurred(gray, quad, deblurred, (k, sigma_px, noise_ratio), scale)
        for x, y, w, h in code_regions(gray)[:_MAX_REGIONS]:
            margin = max(w, h) // 4
            x0, y0 = max(0, x - margin), max(0, y - margin)
            crop = gray[y0:min(h_px, y + h + margin), x0:min(w_px, x + w + margin)]
            for target_px in _REGION_SIZES_PX:
                yield lambda crop=crop, x0=x0, y0=y0, scale=target_px / max(w, h): self._decode(
                    cv2.resize(crop, None, fx=scale, fy=scale,
                               interpolation=cv2.INTER_CUBIC if scale > 1 else cv2.INTER_AREA),
                    x0, y0, scale)
        yield lambda: self._decode(_sharpened(gray, _SHARPEN_SIGMA_PX), 0, 0, 1.0)
        if w_px <= _UPSCALE_LIMIT_PX:
            yield lambda: self._decode(cv2.resize(gray, None, fx=1.5, fy=1.5, interpolation=cv2.INTER_CUBIC),
                                       0, 0, 1.5)
            yield lambda: self._decode(_upscaled_sharpened(gray), 0, 0, 2.0)
        yield lambda: self._decode_tiles(gray)

    def _decode_tiles(self, gray: np.ndarray) -> list[Badge]:
        """Overlapping tiles of the image, each upscaled 2x and sharpened: codes too small for the image."""
        h_px, w_px = gray.shape
        tile_w, tile_h = w_px * 2 // (_TILE_GRID + 1), h_px * 2 // (_TILE_GRID + 1)
        if tile_w < 8 or tile_h < 8:
            return []  # an image a few pixels across holds no code
        seen: dict[tuple[str, str], Badge] = {}
        for row in range(_TILE_GRID):
            for col in range(_TILE_GRID):
                x0 = col * (w_px - tile_w) // max(_TILE_GRID - 1, 1)
                y0 = row * (h_px - tile_h) // max(_TILE_GRID - 1, 1)
                tile = _upscaled_sharpened(gray[y0:y0 + tile_h, x0:x0 + tile_w])
                for badge in self._decode(tile, x0, y0, 2.0):
                    seen.setdefault((badge.format, badge.text), badge)
        return list(seen.values())

    def _decode_rectified(self, gray: np.ndarray, quad: np.ndarray, width_px: int, upright: bool = False) -> list[Badge]:
        """A wide code's region warped to a frontal rectangle width_px wide (undoing tilt and perspective),
        decoded plain and sharpened (upright: as _decode); boxes are the region's bounding box in the image."""
        (tl, tr, br, bl) = quad
        w_src = max(np.linalg.norm(tr - tl), np.linalg.norm(br - bl))
        h_src = max(np.linalg.norm(bl - tl), np.linalg.norm(br - tr))
        if w_src < 8 or h_src < 4:
            return []
        height_px = max(16, int(round(width_px * h_src / w_src)))
        margin = 0.08  # quiet zone kept around the code (fraction of the width)
        mx, my = margin * width_px, margin * width_px
        dst = np.float32([[mx, my], [mx + width_px, my], [mx + width_px, my + height_px], [mx, my + height_px]])
        matrix = cv2.getPerspectiveTransform(quad.astype(np.float32), dst)
        size = (int(width_px + 2 * mx), int(height_px + 2 * my))
        flat = cv2.warpPerspective(gray, matrix, size, flags=cv2.INTER_CUBIC, borderMode=cv2.BORDER_REPLICATE)
        found = (self._decode(flat, 0, 0, 1.0, upright)
                 or self._decode(_sharpened(flat, _SHARPEN_SIGMA_PX), 0, 0, 1.0, upright))
        if not found:
            return []
        xs, ys = quad[:, 0], quad[:, 1]
        box = Box(int(xs.min()), int(ys.min()), max(1, int(xs.max() - xs.min())), max(1, int(ys.max() - ys.min())), 1.0)
        return [Badge(b.text, b.format, b.badge_id, box) for b in found]

    def _decode_deblurred(self, gray: np.ndarray, quad: np.ndarray, cache: dict, key: tuple, scale: float) -> list[Badge]:
        """What a wide code's region reads after Wiener deconvolution for a Gaussian blur.

        The region (its bounding box and a margin; key: region index, sigma px, noise ratio) is
        decoded as it is (scale 0) or rectified to scale times its width. A PDF417's one-module bars, 1-1.5 px wide at 100-200 px, are smeared below
        zxing-cpp's threshold by a blur that sharpening does not undo. cache keeps each deconvolution
        for the region's other attempts. Badges hang upright (turned up to about 10 degrees), dark on
        light: these attempts skip zxing-cpp's rotated and inverted passes."""
        x, y, w, h = cv2.boundingRect(quad.astype(np.float32))
        if key not in cache:
            margin = max(8, h // 2)
            x0, y0 = max(0, x - margin), max(0, y - margin)
            crop = gray[y0:y + h + margin, x0:x + w + margin]
            too_small = crop.shape[0] < 16 or crop.shape[1] < 16
            cache[key] = (x0, y0, None if too_small else wiener_deblurred(crop, key[1], key[2]))
        x0, y0, restored = cache[key]
        if restored is None:
            return []
        if not scale:
            return self._decode(restored, x0, y0, 1.0, upright=True)
        width_px = int(round(scale * max(w, 16)))
        found = self._decode_rectified(restored, quad - np.float32([x0, y0]), width_px, upright=True)
        return [Badge(b.text, b.format, b.badge_id, Box(b.box.x + x0, b.box.y + y0, b.box.w, b.box.h, 1.0))
                for b in found]

    def _decode(self, gray: np.ndarray, x0: int, y0: int, scale: float, upright: bool = False) -> list[Badge]:
        """zxing-cpp over one image; boxes mapped back to the image (offset x0, y0, upscaled by scale).
        upright: the code is known to be dark on light and turned less than 45 degrees, so zxing-cpp
        skips its inverted and 90-degree passes (a quarter of the time of a deconvolution retry)."""
        badges: dict[tuple[str, str], Badge] = {}
        for result in zxingcpp.read_barcodes(gray, formats=self._formats, try_rotate=not upright,
                                             try_invert=not upright):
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


def code_regions(gray: np.ndarray) -> list[tuple[int, int, int, int]]:
    """Roughly square regions (x, y, w, h) dense in strong local contrast, as a 2D code is; largest first.

    A 5x5 morphological gradient above 100 grey levels marks module edges; where more than a third
    of a 15x15 neighbourhood is marked, and the blobs are at least 24 px and no more than twice as
    long as wide, is a candidate (printed text lines are long and thin and mostly fall out).
    """
    grad = cv2.morphologyEx(gray, cv2.MORPH_GRADIENT, np.ones((5, 5), np.uint8))
    density = cv2.boxFilter((grad > 100).astype(np.float32), -1, (15, 15))
    mask = cv2.morphologyEx((density > 0.35).astype(np.uint8), cv2.MORPH_CLOSE, np.ones((9, 9), np.uint8))
    count, _, stats, _ = cv2.connectedComponentsWithStats(mask)
    regions = []
    for x, y, w, h, area in stats[1:count]:
        if w >= 24 and h >= 24 and area >= 400 and max(w, h) <= 2 * min(w, h):
            regions.append((int(x), int(y), int(w), int(h)))
    return sorted(regions, key=lambda r: -r[2] * r[3])


_LONG_WIDTHS_PX = (420, 300, 600)  # a wide code's region is rectified to these widths
_MAX_LONG_REGIONS = 3  # elongated regions tried per image, largest first
_MAX_DEBLUR_REGIONS = 2  # of which the largest two are also deconvolved...
# ...for these (Gaussian sigma px, Wiener's noise-to-signal power ratio, rectified to this many times the
# region's width or 0: as it is): a defocus of 0.6-1.2 px, the likeliest first (measured on images from
# seeds other than the bench's). A ratio of 0.002 boosts faint detail up to 11x, 0.01 up to 5x (noisier images).
_DEBLUR_ATTEMPTS = ((1.0, 0.002, 2), (0.8, 0.002, 0), (0.8, 0.002, 3), (1.0, 0.01, 3), (1.2, 0.002, 2))
_WIENER_PAD_PX = 16  # mirrored border around a deconvolved crop (the FFT wraps around)


def long_code_quads(gray: np.ndarray) -> list[np.ndarray]:
    """The corners (tl, tr, br, bl; float32 4x2) of elongated regions dense in strong contrast, as a
    PDF417 or a 1D barcode is, largest first. The region's minimum-area rectangle gives its in-plane
    turn; its convex hull, reduced to four corners where it is a clear quadrilateral, its perspective.
    """
    grad = cv2.morphologyEx(gray, cv2.MORPH_GRADIENT, np.ones((3, 3), np.uint8))
    density = cv2.boxFilter((grad > 70).astype(np.float32), -1, (9, 9))
    mask = cv2.morphologyEx((density > 0.3).astype(np.uint8), cv2.MORPH_CLOSE, np.ones((7, 7), np.uint8))
    contours, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    quads = []
    for contour in contours:
        (cx, cy), (w, h), _ = rect = cv2.minAreaRect(contour)
        long_side, short_side = max(w, h), min(w, h)
        if long_side < 40 or short_side < 8 or long_side < 1.3 * short_side or cv2.contourArea(contour) < 400:
            continue
        hull = cv2.convexHull(contour)
        approx = cv2.approxPolyDP(hull, 0.04 * cv2.arcLength(hull, True), True)
        corners = approx.reshape(-1, 2).astype(np.float32) if len(approx) == 4 else cv2.boxPoints(rect)
        quads.append((long_side * short_side, _ordered(corners)))
    return [q for _, q in sorted(quads, key=lambda t: -t[0])]


# PDF417 is read from about this many pixels per module (make bench, docs/PERCEPTION.md "PDF417, stated per module").
MIN_PX_PER_MODULE = 1.5
_START_BAR_MODULES = 8  # PDF417's start pattern (81111113) opens with a bar 8 modules wide (the stop pattern's: 7)


@dataclass(frozen=True)
class FineCode:
    """A barcode-like region that did not decode, and its module size as measured from its start bar."""

    box: Box
    width_px: int  # the region's long side
    px_per_module: float

    def as_dict(self) -> dict:
        """JSON-ready values, with what reading needs."""
        return {"width_px": self.width_px, "px_per_module": round(self.px_per_module, 2),
                "needs_px_per_module": MIN_PX_PER_MODULE,
                "box": {k: v for k, v in self.box.as_dict().items() if k != "score"}}

    def message(self) -> str:
        """One line for a person."""
        return (f"a barcode-like region of {self.width_px} px, about {self.px_per_module:.1f} px per module; needs >= "
                f"{MIN_PX_PER_MODULE:g} to be read (bring the badge nearer or print its code larger)")


def too_fine_codes(image: np.ndarray, read: list[Badge], limit: float = MIN_PX_PER_MODULE) -> list[FineCode]:
    """The elongated code-like regions (long_code_quads) that no code in `read` covers, whose modules measure
    under limit px: a PDF417 too fine for the image to hold. Measured only where a start (or stop) bar spans the
    middle half of the region's rows at its edge: the widest solid bar there, over 8 modules; nothing is said of a
    region where no such bar is found."""
    gray = image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
    out = []
    for quad in long_code_quads(gray)[:_MAX_DEBLUR_REGIONS]:
        x0, y0 = quad.min(axis=0)
        x1, y1 = quad.max(axis=0)
        if any(x0 <= b.box.centre[0] <= x1 and y0 <= b.box.centre[1] <= y1 for b in read):
            continue
        upright = np.float32([[x0, y0], [x1, y0], [x1, y1], [x0, y1]])  # where the corners found are off (small codes)
        measured = _start_bar_px(gray, quad) or _start_bar_px(gray, upright)
        if measured is None:
            continue
        width_px, bar_px = measured
        ppm = bar_px / _START_BAR_MODULES
        if ppm < limit:
            out.append(FineCode(Box(int(x0), int(y0), int(x1 - x0), int(y1 - y0), 1.0), width_px, ppm))
    return out


def _start_bar_px(gray: np.ndarray, quad: np.ndarray) -> tuple[int, float] | None:
    """(the region's width, its edge bar's width) in px, rectified; None when no bar spans its middle rows at an edge."""
    tl, tr, br, bl = quad
    w = int(round(max(np.linalg.norm(tr - tl), np.linalg.norm(br - bl))))
    h = int(round(max(np.linalg.norm(bl - tl), np.linalg.norm(br - tr))))
    pad = max(4, w // 20)  # the quiet zone beside the bar, so that the bar's edge is seen
    m = cv2.getPerspectiveTransform(quad, np.float32([[pad, 0], [w + pad, 0], [w + pad, h], [pad, h]]))
    crop = cv2.warpPerspective(gray, m, (w + 2 * pad, h), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    rows = crop[h // 4:max(h // 4 + 1, 3 * h // 4)].astype(np.float32)
    lo, hi = np.percentile(rows, 5), np.percentile(rows, 95)
    if hi - lo < 40:
        return None
    dark = rows < lo + 0.3 * (hi - lo)  # solid bars only: finer stripes blur to grey
    quiet = rows[:, :pad].mean() > lo + 0.6 * (hi - lo) and rows[:, -pad:].mean() > lo + 0.6 * (hi - lo)
    if not quiet:  # a code has a light quiet zone on both sides
        return None
    bars = []
    for side in (dark, dark[:, ::-1]):
        starts, widths, widest_inside = [], [], []
        for row in side:
            runs = _runs(row)
            if not runs:
                continue
            starts.append(runs[0][0])
            widths.append(runs[0][1])
            widest_inside.append(max((n for _, n in runs[1:]), default=0))
        if len(widths) < 0.6 * len(rows):
            continue
        start, width = np.median(starts), float(np.median(widths))
        steady = np.mean(np.abs(np.asarray(widths) - width) <= 1.0)
        # The start bar (8 modules) is the symbol's widest: a codeword's bars are at most 6 modules wide.
        if steady >= 0.6 and start <= pad + 0.05 * w and width >= 4 and np.median(widest_inside) <= width:
            bars.append(width)
    return (w, max(bars)) if bars else None


def _runs(row: np.ndarray) -> list[tuple[int, int]]:
    """The (start, length) of each run of True in a row."""
    edges = np.flatnonzero(np.diff(np.concatenate(([0], row.astype(np.int8), [0]))))
    return [(int(a), int(b - a)) for a, b in zip(edges[::2], edges[1::2])]


def _ordered(corners: np.ndarray) -> np.ndarray:
    """Four corners ordered tl, tr, br, bl (a badge's code is turned less than 45 degrees in plane)."""
    total, diff = corners.sum(axis=1), corners[:, 1] - corners[:, 0]
    return np.float32([corners[np.argmin(total)], corners[np.argmin(diff)],
                       corners[np.argmax(total)], corners[np.argmax(diff)]])


def wiener_deblurred(gray: np.ndarray, sigma_px: float, noise_ratio: float = 0.002) -> np.ndarray:
    """The image Wiener-deconvolved for a Gaussian blur of sigma_px: detail the blur attenuated
    (to a few per cent at a PDF417 module's frequency) is restored, noise amplified by at most
    1 / (2 sqrt(noise_ratio)) (the noise-to-signal power ratio assumed)."""
    pad = _WIENER_PAD_PX
    h_px, w_px = gray.shape
    dft_h, dft_w = cv2.getOptimalDFTSize(h_px + 2 * pad), cv2.getOptimalDFTSize(w_px + 2 * pad)
    img = cv2.copyMakeBorder(gray, pad, dft_h - h_px - pad, pad, dft_w - w_px - pad, cv2.BORDER_REFLECT)
    spectrum = cv2.dft(img.astype(np.float32), flags=cv2.DFT_COMPLEX_OUTPUT)
    fy, fx = np.fft.fftfreq(dft_h).astype(np.float32), np.fft.fftfreq(dft_w).astype(np.float32)
    k = np.float32(-2.0 * np.pi ** 2 * sigma_px ** 2)
    otf = np.exp(k * fy * fy)[:, None] * np.exp(k * fx * fx)[None, :]  # a Gaussian's transform is separable
    spectrum *= (otf / (otf * otf + np.float32(noise_ratio)))[:, :, None]
    restored = cv2.idft(spectrum, flags=cv2.DFT_SCALE | cv2.DFT_REAL_OUTPUT)
    return np.clip(restored[pad:pad + h_px, pad:pad + w_px], 0, 255).astype(np.uint8)


def _sharpened(gray: np.ndarray, sigma_px: float) -> np.ndarray:
    """An unsharp-masked copy: undoes some of a camera's defocus and motion blur."""
    blurred = cv2.GaussianBlur(gray, (0, 0), sigma_px)
    return cv2.addWeighted(gray, 1.0 + _SHARPEN_AMOUNT, blurred, -_SHARPEN_AMOUNT, 0)


def _upscaled_sharpened(gray: np.ndarray) -> np.ndarray:
    """Upscaled 2x (bicubic), then sharpened at the doubled scale."""
    up = cv2.resize(gray, None, fx=2, fy=2, interpolation=cv2.INTER_CUBIC)
    return _sharpened(up, 2.0 * _SHARPEN_SIGMA_PX)


class BadgeVote:
    """A vote over the last `window` images: each image gives one vote to each distinct badge id it saw."""

    def __init__(self, window: int = 15) -> None:
        if window < 1:
            raise ValueError(f"window must be at least 1 image, got {window}")
        self.window = window
        self._images: deque[frozenset[str]] = deque(maxlen=window)

    def add(self, badges: list[Badge]) -> None:
        """Record one image's badges (an empty list is an image that saw none)."""
        self._images.append(frozenset(b.badge_id for b in badges if b.badge_id))

    @property
    def votes(self) -> Counter:
        """How many of the recorded images saw each badge id."""
        return Counter(bid for ids in self._images for bid in ids)

    def winner(self, min_votes: int = 2) -> str | None:
        """The id seen in the most images, if it has at least min_votes and no other id ties it."""
        ranked = self.votes.most_common(2)
        if not ranked or ranked[0][1] < min_votes:
            return None
        if len(ranked) == 2 and ranked[1][1] == ranked[0][1]:
            return None
        return ranked[0][0]

    def reset(self) -> None:
        """Forget every image: a new visitor."""
        self._images.clear()
