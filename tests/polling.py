"""wait_until: poll a condition until it holds or a timeout passes (the tests' one way to wait for a positive event)."""
from __future__ import annotations

import time
from typing import Callable


def wait_until(pred: Callable[[], bool], timeout_s: float) -> bool:
    """Poll pred every 10 ms until true or timeout_s; its last value."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if pred():
            return True
        time.sleep(0.01)
    return pred()
