"""Frame sources: a camera, a video file or a folder of images, each an iterable of BGR frames."""
from __future__ import annotations

import logging
from collections.abc import Iterator
from pathlib import Path

import cv2
import numpy as np

__all__ = ["SourceError", "FrameSource", "CameraSource", "VideoSource", "ImageFolderSource",
           "open_source", "read_image", "read_images", "IMAGE_SUFFIXES"]

log = logging.getLogger(__name__)

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".webp", ".pgm", ".ppm", ".pnm")


class SourceError(Exception):
    """A camera, video file, image or folder that cannot be opened or read."""


def read_image(path: str | Path) -> np.ndarray:
    """An image file as a BGR uint8 frame; SourceError (naming the file) when it cannot be read."""
    p = Path(path)
    if not p.exists():
        raise SourceError(f"{p}: no such file")
    if not p.is_file():
        raise SourceError(f"{p}: not a file")
    data = np.fromfile(str(p), dtype=np.uint8)
    frame = cv2.imdecode(data, cv2.IMREAD_COLOR) if data.size else None
    if frame is None:
        raise SourceError(f"{p}: not an image OpenCV can decode")
    return frame


def read_images(paths, on_error) -> Iterator[tuple[str, np.ndarray]]:
    """(path, BGR frame) for each readable image file; each unreadable one goes to on_error(SourceError)."""
    for path in paths:
        try:
            frame = read_image(path)
        except SourceError as exc:
            on_error(exc)
            continue
        yield str(path), frame


class FrameSource:
    """An iterable of BGR uint8 frames that must be closed (also a context manager)."""

    description = "frames"

    def __iter__(self) -> Iterator[np.ndarray]:
        raise NotImplementedError

    def close(self) -> None:
        """Release the camera or file."""

    def __enter__(self) -> FrameSource:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class _CaptureSource(FrameSource):
    """Frames from an OpenCV VideoCapture, which does not raise when it fails, so this checks."""

    def __init__(self, capture: cv2.VideoCapture, description: str) -> None:
        self._capture = capture
        self.description = description

    def __iter__(self) -> Iterator[np.ndarray]:
        while self._capture is not None:
            ok, frame = self._capture.read()
            if not ok or frame is None:
                return
            if frame.ndim == 2:
                frame = cv2.cvtColor(frame, cv2.COLOR_GRAY2BGR)
            yield frame

    def read(self) -> np.ndarray | None:
        """The next frame, or None at the end of the stream (or when the camera stops)."""
        return next(iter(self), None)

    def close(self) -> None:
        """Release the capture device or file."""
        if self._capture is not None:
            self._capture.release()
            self._capture = None


class CameraSource(_CaptureSource):
    """A camera by index, at the requested size (640x480 unless told otherwise)."""

    def __init__(self, index: int, width_px: int = 640, height_px: int = 480) -> None:
        capture = cv2.VideoCapture(index)
        if not capture.isOpened():
            capture.release()
            raise SourceError(f"camera {index} could not be opened (is it connected, and free? "
                              f"on Linux, check /dev/video{index} and its permissions)")
        capture.set(cv2.CAP_PROP_FRAME_WIDTH, width_px)
        capture.set(cv2.CAP_PROP_FRAME_HEIGHT, height_px)
        super().__init__(capture, f"camera {index}")


class VideoSource(_CaptureSource):
    """The frames of a video file."""

    def __init__(self, path: str | Path) -> None:
        p = Path(path)
        if not p.is_file():
            raise SourceError(f"{p}: no such video file")
        capture = cv2.VideoCapture(str(p))
        if not capture.isOpened():
            capture.release()
            raise SourceError(f"{p}: not a video OpenCV can open")
        super().__init__(capture, f"video {p}")


class ImageFolderSource(FrameSource):
    """The images of a folder in file-name order; unreadable ones are skipped, logged and listed."""

    def __init__(self, folder: str | Path) -> None:
        self.folder = Path(folder)
        self.paths = sorted(p for p in self.folder.iterdir()
                            if p.is_file() and p.suffix.lower() in IMAGE_SUFFIXES)
        if not self.paths:
            raise SourceError(f"{self.folder}: no images ({', '.join(IMAGE_SUFFIXES)}) in this folder")
        self.description = f"folder {self.folder}"
        self.skipped: list[str] = []  # one message per unreadable image

    def __iter__(self) -> Iterator[np.ndarray]:
        for path in self.paths:
            try:
                yield read_image(path)
            except SourceError as exc:
                self.skipped.append(str(exc))
                log.warning("skipping %s", exc)


class _SingleImageSource(FrameSource):
    """One image file as a one-frame source."""

    def __init__(self, path: Path) -> None:
        self._frame = read_image(path)
        self.description = f"image {path}"

    def __iter__(self) -> Iterator[np.ndarray]:
        yield self._frame


def open_source(spec: str | int) -> FrameSource:
    """A frame source: a camera index (int or digits), a video file, an image file or a folder of images."""
    if isinstance(spec, bool):
        raise SourceError(f"not a frame source: {spec!r}")
    if isinstance(spec, int):
        return CameraSource(spec)
    text = str(spec).strip()
    if not text:
        raise SourceError("empty frame source (give a camera index, a video file or a folder)")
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
