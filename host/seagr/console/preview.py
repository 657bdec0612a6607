"""The console's image tap: the newest camera image blurred but for consenting tracked faces, boxes drawn, JPEG in memory only, and only while a browser watches."""
from __future__ import annotations

import asyncio
import threading
import time
from typing import Any, Callable

import numpy as np

PREVIEW_FPS = 8.0  # images encoded per second while somebody watches
JPEG_QUALITY = 70
MAX_WIDTH_PX = 640
SHED_PERIOD_S = 1.0  # while the tracker sheds the preview (a busy machine), at most one image a second
FRESH_S = 0.25  # tracker boxes older than this may miss a moved face: nothing is shown sharp
GREEN, RED, YELLOW, GREY = (80, 200, 60), (60, 60, 230), (0, 210, 240), (170, 170, 170)


def blur_region(img: np.ndarray, x0: int, y0: int, x1: int, y1: int) -> None:
    """Blur a rectangle in place beyond recognition: down to a few pixels, then smoothly back up."""
    import cv2
    h_px, w_px = img.shape[:2]
    x0, y0, x1, y1 = max(0, x0), max(0, y0), min(w_px, x1), min(h_px, y1)
    if x1 - x0 < 2 or y1 - y0 < 2:
        return
    roi = img[y0:y1, x0:x1]
    small = cv2.resize(roi, (max(1, (x1 - x0) // 24), max(1, (y1 - y0) // 24)), interpolation=cv2.INTER_AREA)
    img[y0:y1, x0:x1] = cv2.resize(small, (x1 - x0, y1 - y0), interpolation=cv2.INTER_LINEAR)


def render(image: np.ndarray, faces: list[tuple[Any, bool, str]] | None, badges: list[tuple[Any, bool]]) -> np.ndarray:
    """The preview picture: a blurred copy of image with only consenting tracked faces sharp, every box labelled; faces None shows nothing sharp."""
    import cv2
    scale = min(1.0, MAX_WIDTH_PX / image.shape[1])
    img = cv2.resize(image, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA) if scale < 1.0 else image.copy()
    sharp = img.copy()
    blur_region(img, 0, 0, img.shape[1], img.shape[0])  # a face the tracker missed is blurred too
    if faces is None:
        cv2.putText(img, "no recent face tracking: whole picture blurred", (10, 24), cv2.FONT_HERSHEY_SIMPLEX, 0.6,
                    RED, 2)
        return img
    for box, consent, _emotion in faces:
        if consent:
            x0, y0 = max(0, int(box.x * scale)), max(0, int(box.y * scale))
            x1, y1 = int((box.x + box.w) * scale), int((box.y + box.h) * scale)
            img[y0:y1, x0:x1] = sharp[y0:y1, x0:x1]
    for box, _on_body in badges:
        x, y, w, h = (int(v * scale) for v in (box.x, box.y, box.w, box.h))
        cv2.rectangle(img, (x, y), (x + w, y + h), YELLOW if _on_body else GREY, 2)
        cv2.putText(img, "badge" if _on_body else "badge, on nobody", (x, y + h + 14), cv2.FONT_HERSHEY_SIMPLEX, 0.45,
                    YELLOW if _on_body else GREY, 1)
    for box, consent, emotion in faces:
        x, y, w, h = (int(v * scale) for v in (box.x, box.y, box.w, box.h))
        colour = GREEN if consent else RED
        cv2.rectangle(img, (x, y), (x + w, y + h), colour, 2)
        label = emotion if consent else "no consent: blurred"
        cv2.putText(img, label, (x, max(12, y - 6)), cv2.FONT_HERSHEY_SIMPLEX, 0.5, colour, 2)
    return img


class ImageTap:
    """Encodes the newest camera image of a LatestImage at PREVIEW_FPS on its own thread while at least one viewer
    is registered ("seagr-console-preview"); nothing is kept but the last JPEG. Viewers wait on the session's loop."""

    def __init__(self, images: Any, tracker: Callable[[], Any], loop: asyncio.AbstractEventLoop | None = None,
                 fps: float = PREVIEW_FPS, clock: Callable[[], float] = time.monotonic,
                 on_fps: Callable[[float], None] | None = None) -> None:
        self.images, self._tracker, self.period_s, self._clock = images, tracker, 1.0 / fps, clock
        self._loop = loop  # the session's loop, woken after each JPEG (next_jpeg waits there)
        self._fresh: asyncio.Event | None = asyncio.Event() if loop is not None else None
        self._on_fps = on_fps or (lambda fps: None)  # told the encoded rate once a second (0 when nobody watches)
        self._lock = threading.Condition()
        self.viewers = 0
        self.jpeg: bytes | None = None
        self.seq = 0  # number of the last encoded image
        self.encoded = 0
        self.encode_s = 0.0  # time spent rendering and encoding (for the bench)
        self._thread: threading.Thread | None = None
        self._closed = False

    def attach(self) -> None:
        """A viewer starts watching: the encoder runs."""
        with self._lock:
            self.viewers += 1
            if self._thread is None and not self._closed:
                self._thread = threading.Thread(target=self._run, name="seagr-console-preview", daemon=True)
                self._thread.start()

    def detach(self) -> None:
        """A viewer went away: with none left the encoder stops and the last picture is dropped."""
        with self._lock:
            self.viewers = max(0, self.viewers - 1)

    def close(self) -> None:
        """Stop encoding for good."""
        with self._lock:
            self._closed = True
            self._lock.notify_all()
            thread = self._thread
        self._wake_viewers()
        if thread is not None:
            thread.join(2.0)

    def wait_newer(self, seq: int, timeout_s: float) -> tuple[int, bytes | None]:
        """The first JPEG newer than seq, waiting up to timeout_s: (its number, bytes or None)."""
        deadline = self._clock() + timeout_s
        with self._lock:
            while self.seq <= seq and not self._closed:
                left = deadline - self._clock()
                if left <= 0:
                    return self.seq, None
                self._lock.wait(left)
            return self.seq, (self.jpeg if self.seq > seq else None)

    async def next_jpeg(self, seq: int, timeout_s: float) -> tuple[int, bytes | None]:
        """wait_newer on the session's loop (no thread waits): the first JPEG newer than seq, or None after timeout_s."""
        assert self._fresh is not None, "made without the session's loop"
        deadline = self._clock() + timeout_s
        while True:
            with self._lock:
                if self.seq > seq:
                    return self.seq, self.jpeg
                if self._closed:
                    return self.seq, None
            left = deadline - self._clock()
            if left <= 0:
                return self.seq, None
            self._fresh.clear()
            try:
                await asyncio.wait_for(self._fresh.wait(), left)
            except asyncio.TimeoutError:
                pass

    def _wake_viewers(self) -> None:
        """A new JPEG (or the end): the loop's viewers look again."""
        if self._loop is not None and self._fresh is not None:
            try:
                self._loop.call_soon_threadsafe(self._fresh.set)
            except RuntimeError:  # the loop has ended
                pass

    def _faces(self, now_s: float) -> tuple[list | None, list]:
        """The tracker's faces and badges; None (blur everything) without a tracker or when its boxes are not fresh."""
        tracker = self._tracker()
        if tracker is None:
            return None, []
        faces, badges, age_s = tracker.faces_now(now_s)
        return (None, []) if age_s > FRESH_S else (faces, badges)

    def _shedding(self) -> bool:
        """Whether the tracker sheds the preview now (the machine is busy: badge votes come first)."""
        tracker = self._tracker()
        return tracker is not None and tracker.sheds("preview")

    def _run(self) -> None:
        """Encode at most PREVIEW_FPS images a second until nobody watches."""
        import cv2
        seen, last_s = 0, float("-inf")
        next_s = rate_s = self._clock()
        rate_n = self.encoded
        while True:
            with self._lock:
                if self._closed or self.viewers == 0:
                    self._thread, self.jpeg = None, None
                    self._lock.notify_all()
                    self._wake_viewers()
                    self._on_fps(0.0)
                    return
            if self._clock() - rate_s >= 1.0:
                self._on_fps((self.encoded - rate_n) / (self._clock() - rate_s))
                rate_s, rate_n = self._clock(), self.encoded
            seen, image = self.images.next(seen, 0.5)
            if image is None or (self._shedding() and self._clock() - last_s < SHED_PERIOD_S):
                continue
            last_s, t0 = self._clock(), time.perf_counter()
            faces, badges = self._faces(self._clock())
            ok, buf = cv2.imencode(".jpg", render(image, faces, badges), [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY])
            with self._lock:
                self.encode_s += time.perf_counter() - t0
                if ok:
                    self.jpeg, self.seq, self.encoded = buf.tobytes(), self.seq + 1, self.encoded + 1
                    self._lock.notify_all()
            self._wake_viewers()
            next_s = max(next_s + self.period_s, self._clock())
            time.sleep(max(0.0, next_s - self._clock()))
