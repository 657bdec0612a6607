"""Image sources: a camera, a video file or a folder of images, each an iterable of BGR images."""
from __future__ import annotations

import logging
import threading
from collections.abc import Callable, Iterator
from pathlib import Path

import cv2
import numpy as np

from .. import MAX_IMAGE_PIXELS
from .image_file import image_file_problem

__all__ = ["SourceError", "ImageSource", "CameraSource", "ReopeningSource", "VideoSource", "ImageFolderSource",
           "ReplayingSource", "open_source", "read_image", "read_images", "AT_END", "IMAGE_SUFFIXES", "REOPEN_BACKOFF_S"]

log = logging.getLogger(__name__)

# A camera that stops delivering (unplugged, driver reset) is reopened after these waits, the last repeated.
REOPEN_BACKOFF_S = (0.5, 1.0, 2.0, 4.0, 8.0)
# What a file source (a video, an image, a folder) does when its images run out (run --video-end).
AT_END = ("hold", "loop", "end")  # hold its last image, play it again from the start, or end (session/settings.py)
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".webp", ".pgm", ".ppm", ".pnm")


class SourceError(Exception):
    """A camera, video file, image or folder that cannot be opened or read."""


def source_problem(images: list, camera: str | None, seconds: float | None) -> str | None:
    """What is wrong with a command's choice of input (IMAGE files or --camera N, and --seconds), None when fine."""
    if not images and camera is None:
        return "give IMAGE files or --camera N"
    if images and camera is not None:
        return "give IMAGE files or --camera N, not both"
    if seconds is not None and seconds <= 0:
        return f"--seconds must be positive, got {seconds}"
    return None


def read_image(path: str | Path) -> np.ndarray:
    """An image file as a BGR uint8 image; SourceError (naming the file) when it cannot be read or its header says
    it is too large to decode (image_file.image_file_problem)."""
    p = Path(path)
    if (problem := image_file_problem(p)) is not None:
        raise SourceError(problem)
    data = np.fromfile(str(p), dtype=np.uint8)
    try:
        image = cv2.imdecode(data, cv2.IMREAD_COLOR) if data.size else None
    except cv2.error as exc:  # OpenCV's own header check (OPENCV_IO_MAX_IMAGE_PIXELS, set in seagr/__init__.py)
        if "CV_IO_MAX_IMAGE" not in str(exc):
            raise
        raise SourceError(f"{p}: larger than OpenCV is let decode; images are read up to "
                          f"{MAX_IMAGE_PIXELS / 1e6:.0f} Mpx (scale it down first)") from None
    if image is None:
        raise SourceError(f"{p}: not an image OpenCV can decode")
    return image


def read_images(paths, on_error) -> Iterator[tuple[str, np.ndarray]]:
    """(path, BGR image) for each readable image file; each unreadable one goes to on_error(SourceError)."""
    for path in paths:
        try:
            image = read_image(path)
        except SourceError as exc:
            on_error(exc)
            continue
        yield str(path), image


class ImageSource:
    """An iterable of BGR uint8 images that must be closed (also a context manager)."""

    description = "images"

    def __iter__(self) -> Iterator[np.ndarray]:
        raise NotImplementedError

    def close(self) -> None:
        """Release the camera or file."""

    def __enter__(self) -> ImageSource:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class _CaptureSource(ImageSource):
    """Images from an OpenCV VideoCapture, which does not raise when it fails, so this checks."""

    def __init__(self, capture: cv2.VideoCapture, description: str) -> None:
        self._capture = capture
        self.description = description

    def __iter__(self) -> Iterator[np.ndarray]:
        while self._capture is not None:
            ok, image = self._capture.read()
            if not ok or image is None:
                return
            if image.ndim == 2:
                image = cv2.cvtColor(image, cv2.COLOR_GRAY2BGR)
            yield image

    def read(self) -> np.ndarray | None:
        """The next image, or None at the end of the stream (or when the camera stops)."""
        return next(iter(self), None)

    def close(self) -> None:
        """Release the capture device or file."""
        if self._capture is not None:
            self._capture.release()
            self._capture = None


class ReopeningSource(ImageSource):
    """Images from a capture that is reopened, with backoff and a message, whenever it stops delivering.

    opener() returns a cv2.VideoCapture (or anything with isOpened/read/release). Iteration never
    ends on its own: while the capture is gone it waits REOPEN_BACKOFF_S between tries (yielding
    nothing, so a consumer sees no new images and greets without them), and says so through
    notify (default: a logging warning) once when it is lost and once when it is back. close()
    ends the iteration, also during a wait.
    """

    def __init__(self, opener: Callable[[], cv2.VideoCapture], description: str,
                 backoff_s: tuple[float, ...] = REOPEN_BACKOFF_S,
                 notify: Callable[[str], None] | None = None) -> None:
        self._opener = opener
        self.description = description
        self.backoff_s = backoff_s
        self.notify = notify or log.warning
        self._closed = threading.Event()
        self._capture = None
        self.reopened = 0  # how many times the capture came back
        capture = opener()
        if capture.isOpened():
            self._capture = capture
        else:
            capture.release()

    @property
    def is_open(self) -> bool:
        """Whether the capture is delivering (or at least open) now."""
        return self._capture is not None

    def __iter__(self) -> Iterator[np.ndarray]:
        tries = 0
        while not self._closed.is_set():
            if self._capture is None:
                wait_s = self.backoff_s[min(tries, len(self.backoff_s) - 1)]
                if self._closed.wait(wait_s):
                    return
                tries += 1
                capture = self._opener()
                if not capture.isOpened():
                    capture.release()
                    continue
                self._capture = capture
                self.reopened += 1
                self.notify(f"{self.description}: reopened after {tries} tr{'y' if tries == 1 else 'ies'}")
                tries = 0
            ok, image = self._capture.read()
            if ok and image is not None:
                yield cv2.cvtColor(image, cv2.COLOR_GRAY2BGR) if image.ndim == 2 else image
                continue
            self._capture.release()
            self._capture = None
            self.notify(f"{self.description}: no images (unplugged?); reopening every "
                        f"{self.backoff_s[0]:g}-{self.backoff_s[-1]:g} s; greeting goes on without the camera")

    def close(self) -> None:
        """Stop iterating and release the capture."""
        self._closed.set()
        if self._capture is not None:
            self._capture.release()
            self._capture = None


class CameraSource(ReopeningSource):
    """A camera by index, at the requested size (640x480 unless told otherwise), reopened if it goes away."""

    def __init__(self, index: int, width_px: int = 640, height_px: int = 480,
                 notify: Callable[[str], None] | None = None) -> None:
        def opener() -> cv2.VideoCapture:
            """The camera, asked for the image size."""
            capture = cv2.VideoCapture(index)
            if capture.isOpened():
                capture.set(cv2.CAP_PROP_FRAME_WIDTH, width_px)
                capture.set(cv2.CAP_PROP_FRAME_HEIGHT, height_px)
            return capture

        super().__init__(opener, f"camera {index}", notify=notify)
        if not self.is_open:
            raise SourceError(f"camera {index} could not be opened (is it connected, and free? "
                              f"on Linux, check /dev/video{index} and its permissions)")

    def read(self) -> np.ndarray | None:
        """The next image (waiting while the camera is reopened), or None once closed."""
        return next(iter(self), None)


class VideoSource(_CaptureSource):
    """The images of a video file."""

    def __init__(self, path: str | Path) -> None:
        p = Path(path)
        if not p.is_file():
            raise SourceError(f"{p}: no such video file")
        capture = cv2.VideoCapture(str(p))
        if not capture.isOpened():
            capture.release()
            raise SourceError(f"{p}: not a video OpenCV can open")
        super().__init__(capture, f"video {p}")


class ImageFolderSource(ImageSource):
    """The images of a folder in file-name order; unreadable ones (a header too large: found when it is opened)
    are skipped, logged and listed."""

    def __init__(self, folder: str | Path) -> None:
        self.folder = Path(folder)
        paths = sorted(p for p in self.folder.iterdir() if p.is_file() and p.suffix.lower() in IMAGE_SUFFIXES)
        if not paths:
            raise SourceError(f"{self.folder}: no images ({', '.join(IMAGE_SUFFIXES)}) in this folder")
        self.skipped: list[str] = []  # one message per unreadable image (the refused headers first, found here)
        self.paths = []
        for p in paths:
            if (problem := image_file_problem(p)) is None:
                self.paths.append(p)
            else:
                self.skipped.append(problem)
                log.warning("skipping %s", problem)
        if not self.paths:
            more = f" (and {len(self.skipped) - 1} more)" if len(self.skipped) > 1 else ""
            raise SourceError(f"{self.folder}: no image that may be read: {self.skipped[0]}{more}")
        self.description = f"folder {self.folder}"

    def __iter__(self) -> Iterator[np.ndarray]:
        for path in self.paths:
            try:
                yield read_image(path)
            except SourceError as exc:
                self.skipped.append(str(exc))
                log.warning("skipping %s", exc)


class _SingleImageSource(ImageSource):
    """One image file as a one-image source."""

    def __init__(self, path: Path) -> None:
        self._image = read_image(path)
        self.description = f"image {path}"

    def __iter__(self) -> Iterator[np.ndarray]:
        yield self._image


class ReplayingSource(ImageSource):
    """A file source that does not end: at its end it holds its last image, or ("loop") plays again from the start.

    opener() opens the file source anew (each loop). A source that yields no image at all ends (there is
    nothing to hold); a file that cannot be opened again is held at its last image, with a logging warning.
    The consumer paces it (LatestImage's pace_fps): a held image is yielded as fast as it is asked for.
    """

    def __init__(self, opener: Callable[[], ImageSource], at_end: str) -> None:
        if at_end not in ("hold", "loop"):
            raise ValueError(f"at_end must be hold or loop, got {at_end!r}")
        self._opener, self.at_end = opener, at_end
        self._source: ImageSource | None = opener()
        self.description = self._source.description
        self.passes = 0  # how many times the file was played to its end
        self._closed = threading.Event()

    def __iter__(self) -> Iterator[np.ndarray]:
        last = None
        while not self._closed.is_set() and self._source is not None:
            played = False
            for image in self._source:
                played, last = True, image
                yield image
                if self._closed.is_set():
                    return
            self.passes += 1
            if last is None:
                return
            if self.at_end == "hold" or not played:
                break
            self._source.close()
            try:
                self._source = self._opener()
            except SourceError as exc:
                log.warning("%s; holding its last image", exc)
                self._source = None
        while last is not None and not self._closed.is_set():
            yield last.copy()  # a copy: nobody downstream can draw on the held image

    def close(self) -> None:
        """Stop iterating and release the file."""
        self._closed.set()
        if self._source is not None:
            self._source.close()


def timed_images(source: ImageSource, seconds: float | None = None,
                 pace_fps: float = 0.0) -> Iterator[tuple[float, np.ndarray]]:
    """(seconds since the start, image) from a source, until it ends or `seconds` have passed;
    pace_fps > 0 plays a file no faster than that (a camera paces itself)."""
    import time
    t0 = time.monotonic()
    for i, image in enumerate(source):
        if pace_fps > 0:
            time.sleep(max(0.0, t0 + i / pace_fps - time.monotonic()))
        t_s = time.monotonic() - t0
        if seconds is not None and t_s > seconds:
            return
        yield t_s, image


def open_source(spec: str | int, at_end: str = "end") -> ImageSource:
    """An image source: a camera index (int or digits), a video file, an image file or a folder of images.

    at_end (AT_END): what a file source does when its images run out; a camera is reopened whatever it is.
    """
    if at_end not in AT_END:
        raise SourceError(f"at_end must be one of {', '.join(AT_END)}, got {at_end!r}")
    if at_end != "end":
        first = open_source(spec)
        if isinstance(first, ReopeningSource):
            return first
        if isinstance(first, _SingleImageSource):
            at_end = "hold"  # one image looped is that image held (and not read from its file again and again)
        opened = [first]  # the first pass uses the source opened here; each loop opens the file again
        return ReplayingSource(lambda: opened.pop() if opened else open_source(spec), at_end)
    if isinstance(spec, bool):
        raise SourceError(f"not an image source: {spec!r}")
    if isinstance(spec, int):
        return CameraSource(spec)
    text = str(spec).strip()
    if not text:
        raise SourceError("empty image source (give a camera index, a video file or a folder)")
    if text.isdigit() and not Path(text).exists():
        return CameraSource(int(text))
    path = Path(text)
    if path.is_dir():
        return ImageFolderSource(path)
    if not path.exists():
        raise SourceError(f"{path}: no such camera, video file or folder")
    if path.suffix.lower() in IMAGE_SUFFIXES:
        return _SingleImageSource(path)
    return VideoSource(path)
