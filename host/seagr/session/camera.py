"""The newest camera image of a source, read on its own thread ("seagr-camera"); images stay in memory only."""
from __future__ import annotations

import threading
import time
from typing import Iterable

import numpy as np


class LatestImage:
    """Keeps the newest camera image of a source read on a thread; images stay in memory only."""

    def __init__(self, source: Iterable[np.ndarray], pace_fps: float = 0.0) -> None:
        self._source = source
        self._pace_s = 1.0 / pace_fps if pace_fps > 0 else 0.0
        self._cond = threading.Condition()
        self._image: np.ndarray | None = None
        self._count = 0
        self.ended = False
        self.error: str | None = None
        self._stop = False
        self._thread = threading.Thread(target=self._run, name="seagr-camera", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        """Read images until the source ends or stop()."""
        try:
            for image in self._source:
                with self._cond:
                    self._image, self._count = image, self._count + 1
                    self._cond.notify_all()
                if self._stop:
                    break
                if self._pace_s:
                    time.sleep(self._pace_s)
        except Exception as exc:  # a camera that fails mid-run: reported, the robot keeps its fallback
            self.error = f"{type(exc).__name__}: {exc}"
        with self._cond:
            self.ended = True
            self._cond.notify_all()

    def next(self, after: int, timeout_s: float) -> tuple[int, np.ndarray | None]:
        """The first image newer than number after, waiting up to timeout_s: (its number, image or None)."""
        deadline = time.monotonic() + timeout_s
        with self._cond:
            while self._count <= after and not self.ended:
                left = deadline - time.monotonic()
                if left <= 0:
                    return self._count, None
                self._cond.wait(left)
            if self._count <= after:
                return self._count, None
            return self._count, self._image

    def stop(self) -> None:
        """Stop reading."""
        self._stop = True
        close = getattr(self._source, "close", None)
        self._thread.join(1.0)
        if callable(close):
            close()
